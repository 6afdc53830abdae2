"""MAVProxy module for the DINO-Explorer daemon: triggers, surprise, clips, missed captures.

Load it in a MAVProxy session (the project installed in MAVProxy's Python)::

    module load dino_explorer.ground.mavproxy_dino

MAVProxy imports ``MAVProxy.modules.mavproxy_<name>`` or, failing that, ``<name>`` as a full
dotted path, and calls its ``init(mpstate)``. MAVProxy's own console prints STATUSTEXT of the
autopilot component only, so without this module no trigger is ever shown. The module prints

    DINO trigger #3 t=12.345s utc=2026-12-15T17:00:01.234Z S=3.51 thr=2.2 image=3 clip=http://...

for each trigger (once per image index, when its CAMERA_IMAGE_CAPTURED arrives, with the score
and threshold of its STATUSTEXT), the daemon's other STATUSTEXTs as ``DINO: <text>``, and keeps
SURPRISE / SURP_THR / BSR in the console's status area. Commands:

- ``dino status``: surprise, threshold, BSR, triggers, missing indices, when last heard;
- ``dino clips``: the clips announced so far (``file_url`` of each CAMERA_IMAGE_CAPTURED);
- ``dino get N``: download clip N over HTTP into ``clipdir`` (retried while the daemon has
  not written it yet: a clip is complete only after the window after its trigger);
- ``dino request N``: MAV_CMD_REQUEST_MESSAGE(CAMERA_IMAGE_CAPTURED, param2 = N) to the daemon;
- ``dino set NAME VALUE``: ``compid`` (the daemon's component, 192), ``camcompid`` (its camera
  component, 105 = the daemon's default; 0 = none), ``autorequest`` (ask for missing indices by itself, bounded),
  ``clipdir``.

Missing indices (a gap in image_index, a trigger STATUSTEXT without its capture, or
CAMERA_CAPTURE_STATUS's image_count, asked for every ``status_s``) are requested automatically,
each at most 5 times, 8 at a time, from the first index heard on (older ones with ``dino
request N``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from MAVProxy.modules.lib import mp_module, mp_settings
from pymavlink import mavutil

from dino_explorer.ground.clip_fetch import ClipFetcher
from dino_explorer.ground.dino_console import DinoState, text_of
from dino_explorer.ground.gaps import IndexTracker

mavlink = mavutil.mavlink
NAMES = ("SURPRISE", "SURP_THR", "BSR")
USAGE = "usage: dino <status|clips|get N|request N|set NAME VALUE>"


class DinoModule(mp_module.MPModule):
    def __init__(self, mpstate: Any) -> None:
        super().__init__(mpstate, "dino", "DINO-Explorer triggers, surprise and clips")
        self.dino_settings = mp_settings.MPSettings(
            [
                ("compid", int, 192),
                ("camcompid", int, 105),
                ("autorequest", bool, True),
                ("clipdir", str, "dino_clips"),
                ("status_s", float, 5.0),
            ]
        )
        self.state = DinoState(IndexTracker())
        self.sysid: int | None = None  # the daemon's system, from its first message
        self.fetcher: ClipFetcher | None = None  # started by the first ``dino get``
        self._reported = 0  # fetch results printed so far
        self._next_status = 0.0
        self.add_command(
            "dino", self.cmd_dino, "DINO-Explorer daemon", ["<status|clips|get|request>", "set (DINOSETTING)"]
        )
        self.add_completion_function("(DINOSETTING)", self.dino_settings.completion)

    # ------------------------------------------------------------------ output
    def say_line(self, text: str) -> None:
        self.console.writeln(text)

    # ------------------------------------------------------------------ MAVLink in
    def _ours(self, m: Any, components: tuple[int, ...]) -> bool:
        if m.get_srcComponent() not in components:
            return False
        if self.sysid is None:
            self.sysid = m.get_srcSystem()
        return m.get_srcSystem() == self.sysid

    def mavlink_packet(self, m: Any) -> None:
        mtype = m.get_type()
        now = time.monotonic()
        comp, cam = self.dino_settings.compid, self.dino_settings.camcompid
        if mtype == "STATUSTEXT" and self._ours(m, (comp,)):
            text = text_of(m.text)
            if self.state.on_text(text, now) is None and not text.startswith("DINO trigger #"):
                self.say_line(f"DINO: {text}")
        elif mtype == "CAMERA_IMAGE_CAPTURED" and self._ours(m, (comp, cam)):
            line = self.state.on_capture(m, now)
            if line is not None:
                self.say_line(line)
        elif mtype == "NAMED_VALUE_FLOAT" and self._ours(m, (comp,)):
            name = text_of(m.name)
            if name in NAMES:
                self.state.on_value(name, float(m.value), now)
                self._show_status()
        elif mtype == "CAMERA_CAPTURE_STATUS" and self._ours(m, (comp, cam)):
            self.state.on_capture_count(int(m.image_count))
        elif (
            mtype == "COMMAND_ACK"
            and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
            and self._ours(m, (comp, cam))
            and m.result != mavlink.MAV_RESULT_ACCEPTED
        ):
            self.say_line(
                f"DINO: request refused by {m.get_srcSystem()}/{m.get_srcComponent()} "
                f"(result {m.result}): no such trigger"
            )

    def _show_status(self) -> None:
        s = self.state

        def f(v: float | None) -> str:
            return "-" if v is None else f"{v:.3g}"

        self.console.set_status("DINO", f"DINO S={f(s.surprise)}/{f(s.threshold)}", row=4)

    # ------------------------------------------------------------------ periodic
    def idle_task(self) -> None:
        now = time.monotonic()
        self.state.settle(now)
        if self.sysid is not None and self.dino_settings.autorequest:
            for index in self.state.due(now):
                self.say_line(f"DINO: trigger #{index} missing, requesting it")
                self._request(mavlink.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, index)
            if now >= self._next_status:
                self._next_status = now + max(0.5, self.dino_settings.status_s)
                self._request(mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS, 0)
        if self.fetcher is not None:
            results = list(self.fetcher.results)
            for r in results[self._reported :]:
                if r.path is not None:
                    self.say_line(f"DINO clip #{r.index} saved: {r.path} ({r.path.stat().st_size} bytes)")
                else:
                    self.say_line(f"DINO clip #{r.index} not downloaded from {r.url}: {r.error}")
            self._reported = len(results)

    def _request(self, msg_id: int, param2: int) -> None:
        self.master.mav.command_long_send(
            self.sysid or 0,
            self.dino_settings.compid,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            0,
            float(msg_id),
            float(param2),
            0,
            0,
            0,
            0,
            0,
        )

    # ------------------------------------------------------------------ commands
    def cmd_dino(self, args: list[str]) -> None:
        if not args:
            self.say_line(USAGE)
            return
        verb, rest = args[0], args[1:]
        if verb == "status":
            self.say_line(self.state.status_line(time.monotonic()))
        elif verb == "clips":
            lines = self.state.clip_lines()
            for line in lines or ["DINO: no clips announced yet"]:
                self.say_line(line)
        elif verb in ("get", "request"):
            index = self._index_arg(rest)
            if index is None:
                return
            if verb == "get":
                self._get(index)
            elif self.sysid is None:
                self.say_line("DINO: the daemon has not been heard yet")
            else:
                self.state.requested.add(index)
                self._request(mavlink.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, index)
                self.say_line(f"DINO: requested trigger #{index} from {self.sysid}/{self.dino_settings.compid}")
        elif verb == "set":
            self.dino_settings.command(rest)
        else:
            self.say_line(USAGE)

    def _index_arg(self, rest: list[str]) -> int | None:
        try:
            value = float(rest[0]) if len(rest) == 1 else math.nan
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value == int(value) and 0 <= value < 2**31):
            self.say_line(f"DINO: need one image index (an integer >= 0), got {' '.join(rest) or 'none'}")
            return None
        return int(value)

    def _get(self, index: int) -> None:
        cap = self.state.captures.get(index)
        if cap is None or not cap.file_url:
            self.say_line(f"DINO: no clip known for trigger #{index} (see dino clips; dino request {index})")
            return
        if not cap.file_url.startswith(("http://", "https://")):
            self.say_line(f"DINO: clip #{index} has no HTTP URL ({cap.file_url!r})")
            return
        clipdir = Path(self.dino_settings.clipdir)
        if self.fetcher is None or self.fetcher.dir != clipdir:  # first get, or clipdir changed
            if self.fetcher is not None:
                self.idle_task()  # report what the old one finished
                self.fetcher.stop(2.0)
            try:
                self.fetcher = ClipFetcher(clipdir, max_tries=30, retry_s=1.0)
            except OSError as exc:
                self.say_line(f"DINO: clipdir {clipdir} cannot be created ({exc.strerror})")
                self.fetcher = None
                return
            self._reported = 0
            self.fetcher.start()
        self.fetcher.submit(index, cap.file_url)
        self.say_line(f"DINO: downloading clip #{index} from {cap.file_url}")

    def unload(self) -> None:
        if self.fetcher is not None:
            self.fetcher.stop(2.0)


def init(mpstate: Any) -> DinoModule:
    """MAVProxy's module entry point."""
    return DinoModule(mpstate)
