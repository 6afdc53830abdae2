"""Scripted events: turning a planned event into what is rendered, and where it is visible.

Every event is realised against the actual vehicle track, and its ground-truth interval is
measured from what the renderer draws: a habitat change spans the frames whose view shows both
habitats; a seabed object, ray or fish spans the frames where its outline projects into the
image; a plume spans the frames where its mean density over the image is at least 10 % of its
peak; an illumination shift spans the frames where it is at least 10 % of its full change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from dino_explorer.sim.world.camera import Camera, apply_h
from dino_explorer.sim.world.kinematics import Track
from dino_explorer.sim.world.scenario import EVENT_KINDS, HABITATS
from dino_explorer.sim.world.seabed import Boundary, SeabedObject
from dino_explorer.sim.world.timeline import PlannedEvent

VISIBLE_FRACTION = 0.1


def smoothstep(x: np.ndarray | float) -> np.ndarray:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def envelope(t: np.ndarray | float, t0: float, rise: float, hold: float, fall: float) -> np.ndarray:
    """0 -> 1 over ``rise`` s from ``t0``, 1 for ``hold`` s, back to 0 over ``fall`` s."""
    t = np.asarray(t, float)
    return smoothstep((t - t0) / rise) * (1.0 - smoothstep((t - t0 - rise - hold) / fall))


@dataclass(frozen=True)
class RealEvent:
    kind: str
    start_s: float
    end_s: float
    key_s: float | None = None  # fish_turn: time of the reversal
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def category(self) -> str:
        return EVENT_KINDS[self.kind]


@dataclass(frozen=True)
class Plume:
    t0: float
    ramp_in: float
    hold: float
    ramp_out: float
    density: float
    direction: float
    phase: float

    def amplitude(self, t: float) -> float:
        return float(self.density * envelope(t, self.t0, self.ramp_in, self.hold, self.ramp_out))

    def field(self, t: float, uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        """Density on normalised image coordinates ``uu, vv`` in [0, 1] (float32)."""
        a = self.amplitude(t)
        if a <= 0:
            return np.zeros(np.broadcast_shapes(uu.shape, vv.shape), np.float32)
        c, s = math.cos(self.direction), math.sin(self.direction)
        proj = (uu - 0.5) * c + (vv - 0.5) * s + 0.5  # 0..1 along the drift direction
        front = -0.5 + 2.0 * float(smoothstep((t - self.t0) / self.ramp_in))
        mask = smoothstep((front - proj) / 0.5 + 0.5)
        w = 0.15 * (t - self.t0)
        n = (
            np.sin(6.0 * uu + 2.3 * vv + w + self.phase)
            + np.sin(-3.1 * uu + 5.3 * vv - 0.7 * w + 2 * self.phase)
            + np.sin(4.2 * uu - 4.4 * vv + 1.3 * w)
        ) / 3.0
        return (a * mask * (0.8 + 0.2 * n)).astype(np.float32)


@dataclass(frozen=True)
class LightShift:
    t0: float
    ramp: float
    hold: float
    factor: float
    tint: float

    def profile(self, t: float) -> float:
        return float(envelope(t, self.t0, self.ramp, self.hold, self.ramp))

    def multiplier(self, t: float) -> np.ndarray:
        p = self.profile(t)
        g = 1.0 + (self.factor - 1.0) * p
        return np.array([g * (1 + 0.12 * self.tint * p), g, g * (1 - 0.12 * self.tint * p)], np.float32)


@dataclass
class Mover:
    """A ray or fish swimming on the plane ``height`` m above the seabed, frames i0..i0+len-1."""

    kind: str  # "ray" | "fish"
    i0: int
    pos: np.ndarray  # (n, 2) world x, y
    heading: np.ndarray  # (n,) rad, direction of the nose (0 = north, +pi/2 = east)
    size: float  # ray: span; fish: length
    height: float
    colour: tuple[float, float, float]
    fps: float

    def active(self, i: int) -> bool:
        return self.i0 <= i < self.i0 + len(self.heading)

    def tail(self, i: int) -> np.ndarray:
        """Ray only: world (x, y) of the tail's root and tip, (2, 2)."""
        k = i - self.i0
        h, (x, y) = self.heading[k], self.pos[k]
        d = np.array([[0.36], [1.0]]) * self.size
        return np.concatenate([x - d * math.cos(h), y - d * math.sin(h)], -1)

    def extent(self, i: int) -> np.ndarray:
        """All drawn world points at frame i (outline, plus the ray's tail)."""
        return np.concatenate([self.outline(i), self.tail(i)]) if self.kind == "ray" else self.outline(i)

    def outline(self, i: int) -> np.ndarray:
        """World (x, y) outline polygon at frame i, (P, 2)."""
        k = i - self.i0
        t = i / self.fps
        if self.kind == "ray":
            th = np.linspace(0, 2 * math.pi, 28, endpoint=False)
            a, b = 0.36 * self.size, 0.5 * self.size * (1 + 0.06 * math.sin(2 * math.pi * t / 1.6))
            lx = a * np.sign(np.cos(th)) * np.abs(np.cos(th)) ** 1.6  # rounded diamond
            ly = b * np.sign(np.sin(th)) * np.abs(np.sin(th)) ** 1.6
        else:
            L = self.size
            top = np.linspace(0.5, -0.5, 14)
            half = 0.15 * L * np.sqrt(np.clip(1 - (2 * top) ** 2, 0, 1)) + 0.02 * L
            wig = 0.05 * L * np.sin(2 * math.pi * 2.5 * t - 3 * top) * np.clip(0.3 - top, 0, None)
            lx = np.concatenate([top * L, [-0.68 * L, -0.6 * L, -0.68 * L], top[::-1] * L])
            ly = np.concatenate([half + wig, [0.16 * L + wig[-1], wig[-1], -0.16 * L + wig[-1]], (-half + wig)[::-1]])
        h = self.heading[k]
        c, s = math.cos(h), math.sin(h)
        return np.stack([self.pos[k, 0] + c * lx - s * ly, self.pos[k, 1] + s * lx + c * ly], -1)


@dataclass
class Geometry:
    """Camera views of the seabed along the track (per-frame homographies)."""

    cam: Camera
    track: Track
    seabed_z: float
    h_wi: np.ndarray  # (N, 3, 3) seabed world -> image
    h_iw: np.ndarray  # (N, 3, 3) image -> seabed world
    r_nb: np.ndarray

    @classmethod
    def build(cls, cam: Camera, track: Track, seabed_z: float) -> Geometry:
        from dino_explorer.sim.world.camera import rot_nb

        r = rot_nb(track.yaw, track.pitch, track.roll)
        h = cam.plane_to_image(r, track.position, seabed_z)
        return cls(cam, track, seabed_z, h, np.linalg.inv(h), r)

    def image_grid(self, nu: int = 12, nv: int = 8) -> np.ndarray:
        us, vs = np.meshgrid(np.linspace(0, self.cam.width - 1, nu), np.linspace(0, self.cam.height - 1, nv))
        return np.stack([us.ravel(), vs.ravel()], -1)

    def footprint(self) -> np.ndarray:
        """World (x, y) of the image corners per frame, (N, 4, 2)."""
        w, h = self.cam.width - 1, self.cam.height - 1
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
        return apply_h(self.h_iw, np.broadcast_to(corners, (len(self.h_iw), 4, 2)))

    def plane_h(self, i: int, height: float) -> np.ndarray:
        return self.cam.plane_to_image(self.r_nb[i : i + 1], self.track.position[i : i + 1], self.seabed_z - height)[0]

    def in_image(self, pts: np.ndarray, margin: float = 1.5) -> np.ndarray:
        """Points inside the image, widened by ``margin`` px (anti-aliased edges reach that far)."""
        return (
            (pts[..., 0] >= -margin)
            & (pts[..., 0] <= self.cam.width - 1 + margin)
            & (pts[..., 1] >= -margin)
            & (pts[..., 1] <= self.cam.height - 1 + margin)
        )


def densify(poly: np.ndarray, k: int = 8) -> np.ndarray:
    """Closed polygon (..., P, 2) -> k points per edge (..., P*k, 2)."""
    nxt = np.roll(poly, -1, axis=-2)
    t = (np.arange(k) / k)[:, None, None]
    pts = poly[..., None, :, :] * (1 - t) + nxt[..., None, :, :] * t
    return pts.reshape(poly.shape[:-2] + (-1, 2))


def _span(mask: np.ndarray, fps: float, offset: int = 0) -> tuple[float, float] | None:
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    return (offset + idx[0]) / fps, (offset + idx[-1]) / fps


FISH_COLOURS = ((0.92, 0.75, 0.22), (0.78, 0.80, 0.84), (0.90, 0.40, 0.20))  # over dark ground


class Realiser:
    """Realises planned events in time order against one track."""

    def __init__(self, geo: Geometry, first_habitat: int, fps: float, cruise: float) -> None:
        self.geo, self.fps, self.cruise = geo, fps, cruise
        self.habitat = first_habitat
        self.boundaries: list[Boundary] = []
        self.objects: list[SeabedObject] = []
        self.movers: list[Mover] = []
        self.plumes: list[Plume] = []
        self.lights: list[LightShift] = []
        self.n = len(geo.track.t)
        fp = geo.footprint()
        self.fp = fp
        self.fp_xmax = fp[..., 0].max(-1)
        mid = apply_h(
            geo.h_iw,
            np.broadcast_to(
                np.array([[0.0, (geo.cam.height - 1) / 2], [geo.cam.width - 1.0, (geo.cam.height - 1) / 2]]),
                (self.n, 2, 2),
            ),
        )
        self.mid = mid  # (N, 2, 2): world points of the left / right end of the middle image row

    def realise(self, ev: PlannedEvent, earliest_s: float, latest_s: float) -> RealEvent | None:
        """Realise one event; keep it only if its visible span lies within [earliest_s, latest_s]."""
        i0 = min(self.n - 1, int(round(ev.start_s * self.fps)))
        real, payload = getattr(self, "_" + ev.kind)(ev, i0, ev.params)
        if real is None or real.start_s < earliest_s or real.end_s > latest_s:
            return None
        if isinstance(payload, Boundary):
            self.boundaries.append(payload)
            self.habitat = payload.habitat
        elif isinstance(payload, SeabedObject):
            self.objects.append(payload)
        elif isinstance(payload, Mover):
            self.movers.append(payload)
        elif isinstance(payload, Plume):
            self.plumes.append(payload)
        else:
            self.lights.append(payload)
        return real

    def _window(self, i0: int) -> tuple[int, int]:
        """Frames searched for a seabed feature placed ahead of the view at frame i0: the vehicle
        moves on at >= ~0.2 m/s, so it cannot be seen 60 s before or 180 s after."""
        return max(0, i0 - int(60 * self.fps)), min(self.n, i0 + int(180 * self.fps))

    def _habitat(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        others = [h for h in range(len(HABITATS)) if h != self.habitat]
        new = others[min(len(others) - 1, int(p["pick"] * len(others)))]
        amp = 0.2
        b = Boundary(float(self.fp_xmax[i0]) + amp + 0.02, new, amp, p["wavelength"], p["phase"])
        lo, hi = self._window(i0)
        # a boundary crossing the view crosses the image border: sample the border densely
        w, h = self.geo.cam.width - 1.0, self.geo.cam.height - 1.0
        border = densify(np.array([[0, 0], [w, 0], [w, h], [0, h]]), max(8, self.geo.cam.width // 4))
        probe = np.concatenate([border, self.geo.image_grid(16, 9)])
        pts = apply_h(self.geo.h_iw[lo:hi], np.broadcast_to(probe, (hi - lo,) + probe.shape))
        north = pts[..., 0] >= b.x + b.offset(pts[..., 1])
        span = _span(north.any(-1) & ~north.all(-1), self.fps, lo)
        if span is None:
            return None, None
        return RealEvent("habitat", *span, detail={"from": HABITATS[self.habitat], "to": HABITATS[new], "x_m": b.x}), b

    def _object(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        size = p["size_m"]
        probe = SeabedObject(p["shape"], 0.0, 0.0, size, p["angle"])
        x = float(self.fp_xmax[i0]) + probe.reach + 0.02
        y = float(self.mid[i0, :, 1].mean()) + p["lateral_m"]
        obj = SeabedObject(p["shape"], x, y, size, p["angle"])
        lo, hi = self._window(i0)
        pts = apply_h(self.geo.h_wi[lo:hi], np.broadcast_to(densify(obj.outline(48)), (hi - lo, 48 * 8, 2)))
        span = _span(self.geo.in_image(pts).any(-1), self.fps, lo)
        if span is None:
            return None, None
        return RealEvent("object", *span, detail={"shape": obj.kind, "size_m": size, "x_m": x, "y_m": y}), obj

    def _swimmer(
        self,
        kind: str,
        i0: int,
        size: float,
        speed: float,
        side: float,
        forward: float,
        turn: tuple[float, float, float] | None,
    ) -> Mover:
        """Enter from ``side`` (+1 east) across the track; optionally reverse (turn_at, turn_s, spin).

        It starts outside the whole footprint (so it never pops into view) and is cut after the
        last frame in which it is visible (so it never pops out).
        """
        yc = float(self.mid[i0, :, 1].mean())
        half_w = float(np.abs(self.fp[i0, :, 1] - yc).max())
        x0 = float(self.mid[i0, :, 0].mean()) + forward
        y0 = yc + side * (half_w + 1.05 * size)
        n_max = min(self.n - i0, int(90 * self.fps))
        dt = 1.0 / self.fps
        head0 = -side * math.pi / 2  # swimming towards the centre line
        heading = np.full(n_max, head0)
        if turn is not None:
            turn_at, turn_s, spin = turn
            t_turn = abs(y0 - (yc + turn_at)) / speed
            heading = head0 + spin * math.pi * smoothstep((np.arange(n_max) * dt - t_turn) / turn_s)
        vx = np.full(n_max, self.cruise)
        vy = speed * np.sin(heading)
        pos = np.stack([x0 + np.cumsum(vx) * dt - vx[0] * dt, y0 + np.cumsum(vy) * dt - vy[0] * dt], -1)
        # contrast with the ground: dark animals over bright sand/gravel, pale ones over shells/reef
        dark = HABITATS[self.habitat] in ("sand", "gravel")
        colour = (0.17, 0.15, 0.14) if dark else (0.80, 0.76, 0.68)
        # it can only be seen while it is within the footprint's half width (+ its own size)
        near = np.flatnonzero(np.abs(pos[:, 1] - yc) <= half_w + 1.2 * size)
        n_eff = int(near[-1]) + 1 if len(near) else 0
        mv = Mover(kind, i0, pos[:n_eff], heading[:n_eff], size, 0.3 if kind == "ray" else 0.5, colour, self.fps)
        vis = self._mover_visibility(mv)
        last = len(vis) - 1 - int(np.argmax(vis[::-1])) if vis.any() else -1
        mv.pos, mv.heading = pos[: last + 1], heading[: last + 1]
        return mv

    def _mover_visibility(self, mv: Mover) -> np.ndarray:
        """Per mover frame: is any drawn part of it inside the image?"""
        n = len(mv.heading)
        if n == 0:
            return np.zeros(0, bool)
        idx = np.arange(mv.i0, mv.i0 + n)
        geo = self.geo
        h = geo.cam.plane_to_image(geo.r_nb[idx], geo.track.position[idx], geo.seabed_z - mv.height)
        ext = np.stack([mv.extent(int(i)) for i in idx])
        body = ext[:, :-2] if mv.kind == "ray" else ext
        pts = apply_h(h, densify(body))
        vis = geo.in_image(pts).any(-1)
        if mv.kind == "ray":
            t = np.linspace(0.0, 1.0, 32)[None, :, None]
            seg = ext[:, -2:-1] * (1 - t) + ext[:, -1:] * t
            tail = apply_h(h, seg)
            m = 1.5 + 0.03 * np.hypot(*(tail[:, 0] - tail[:, -1]).T)
            vis |= (
                (tail[..., 0] >= -m[:, None])
                & (tail[..., 0] <= geo.cam.width - 1 + m[:, None])
                & (tail[..., 1] >= -m[:, None])
                & (tail[..., 1] <= geo.cam.height - 1 + m[:, None])
            ).any(-1)
        c = ((geo.cam.width - 1) / 2.0, (geo.cam.height - 1) / 2.0)
        q = apply_h(h, body)
        around = (
            (q[..., 0].min(-1) < c[0])
            & (q[..., 0].max(-1) > c[0])
            & (q[..., 1].min(-1) < c[1])
            & (q[..., 1].max(-1) > c[1])
        )
        for k in np.flatnonzero(~vis & around):  # covering the whole image without an edge inside it
            vis[k] = cv2.pointPolygonTest(q[k].astype(np.float32), c, False) >= 0
        return vis

    def _visible(self, mv: Mover) -> tuple[float, float] | None:
        vis = np.zeros(self.n, bool)
        vis[mv.i0 : mv.i0 + len(mv.heading)] = self._mover_visibility(mv)
        return _span(vis, self.fps)

    def _animal(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        mv = self._swimmer("ray", i0, p["span_m"], p["speed_mps"], p["side"], p["forward_m"], None)
        span = self._visible(mv)
        if span is None:
            return None, None
        return RealEvent("animal", *span, detail={"animal": "ray", "span_m": mv.size}), mv

    def _fish_turn(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        mv = self._swimmer(
            "fish", i0, p["length_m"], p["speed_mps"], p["side"], p["forward_m"], (p["turn_at"], p["turn_s"], p["spin"])
        )
        if HABITATS[self.habitat] not in ("sand", "gravel"):
            mv.colour = FISH_COLOURS[min(2, int(p["hue"] * 3))]
        span = self._visible(mv)
        if span is None or len(mv.heading) < 2:
            return None, None
        dh = np.abs(np.diff(mv.heading))
        if dh.max() <= 0:  # cut before it turned: not a behaviour event
            return None, None
        key = (mv.i0 + int(np.argmax(dh))) / self.fps
        return RealEvent("fish_turn", *span, key_s=key, detail={"length_m": mv.size}), mv

    def _plume(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        pl = Plume(ev.start_s, p["ramp_in_s"], p["hold_s"], p["ramp_out_s"], p["density"], p["direction"], p["phase"])
        uu, vv = np.meshgrid(np.linspace(0, 1, 16), np.linspace(0, 1, 9))
        t = self.geo.track.t
        lo, hi = i0, min(self.n, i0 + int((pl.ramp_in + pl.hold + pl.ramp_out) * self.fps) + 2)
        vis = np.zeros(self.n, bool)
        for i in range(lo, hi):
            vis[i] = pl.field(float(t[i]), uu, vv).mean() >= VISIBLE_FRACTION * pl.density
        span = _span(vis, self.fps)
        if span is None:
            return None, None
        return RealEvent(
            "plume", *span, detail={"density": pl.density, "ramp_in_s": pl.ramp_in, "ramp_out_s": pl.ramp_out}
        ), pl

    def _light(self, ev: PlannedEvent, i0: int, p: dict[str, Any]) -> tuple[RealEvent | None, Any]:
        ls = LightShift(ev.start_s, p["ramp_s"], p["hold_s"], p["factor"], p["tint"])
        prof = envelope(self.geo.track.t, ls.t0, ls.ramp, ls.hold, ls.ramp)
        span = _span(prof >= VISIBLE_FRACTION, self.fps)
        if span is None:
            return None, None
        return RealEvent("light", *span, detail={"factor": ls.factor, "ramp_s": ls.ramp}), ls
