"""MAVLink routing between an autopilot's links, as ArduPilot's ``MAVLink_routing`` does it.

Every message that arrives on one link is forwarded, byte for byte, to every other link, except
a message addressed to one system/component: that goes only to the links where that component
has been seen (to all others while it is unknown), and a message addressed to the autopilot
itself is not forwarded at all. :func:`targets_of` reads the address out of a message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

BROADCAST = 0


def targets_of(msg: Any) -> tuple[int, int]:
    """``(target_system, target_component)``; ``(0, 0)`` for a message without a target."""
    fields = getattr(msg, "_fieldnames", ())
    tsys = int(getattr(msg, "target_system", 0)) if "target_system" in fields else BROADCAST
    tcomp = int(getattr(msg, "target_component", 0)) if "target_component" in fields else BROADCAST
    return tsys, tcomp


@dataclass
class Link:
    """One autopilot port: ``role`` is ``"gcs"`` or ``"companion"``; ``conn`` a pymavlink link."""

    name: str
    role: str
    conn: Any
    rx: int = 0
    tx: int = 0
    forwarded: int = 0
    last_rx_s: float | None = None
    seen: set[tuple[int, int]] = field(default_factory=set)

    def write(self, buf: bytes) -> None:
        self.conn.write(buf)
        self.tx += 1


@dataclass(frozen=True)
class Decision:
    local: bool  # the autopilot itself should handle it
    forward_to: tuple[Link, ...]


class Router:
    def __init__(self, links: list[Link], sysid: int, compid: int) -> None:
        self.links = links
        self.sysid, self.compid = sysid, compid

    def learn(self, link: Link, msg: Any) -> None:
        link.seen.add((msg.get_srcSystem(), msg.get_srcComponent()))

    def decide(self, came_from: Link, msg: Any) -> Decision:
        tsys, tcomp = targets_of(msg)
        others = [lk for lk in self.links if lk is not came_from]
        if tsys == BROADCAST:
            return Decision(True, tuple(others))
        for_us_sys = tsys == self.sysid
        if for_us_sys and tcomp in (BROADCAST, self.compid):
            # addressed to the autopilot; a component broadcast within our system goes on too
            fwd = tuple(others) if tcomp == BROADCAST else ()
            return Decision(True, fwd)
        known = [lk for lk in others if any(s == tsys and (tcomp == BROADCAST or c == tcomp) for s, c in lk.seen)]
        return Decision(False, tuple(known or others))
