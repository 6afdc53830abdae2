"""The synthetic dive: scenario + seed -> track, events, seabed, frames and ground truth.

Building a :class:`World` plans everything up front (cheap): the event and maneuver schedule,
the vehicle track, the realised events with their measured visible spans, and the seabed map
(whose chunks are textured lazily). ``render(i)`` is then a pure function of ``i``: the seabed
chunk under the camera is warped with one ``cv2.warpPerspective`` from the camera pose,
animals are drawn on it, and the optics of :mod:`dino_explorer.sim.world.optics` are applied.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dino_explorer.companion.errors import UserError
from dino_explorer.sim.world.camera import Camera, apply_h
from dino_explorer.sim.world.events import Geometry, Mover, RealEvent, Realiser
from dino_explorer.sim.world.kinematics import Kinematics, Maneuver, Pose, Track
from dino_explorer.sim.world.optics import Optics
from dino_explorer.sim.world.scenario import HABITATS, Scenario, load_scenario
from dino_explorer.sim.world.seabed import SeabedMap
from dino_explorer.sim.world.timeline import PlannedEvent, schedule_events, schedule_maneuvers, with_sign

log = logging.getLogger(__name__)

MAX_LOOK_RAD = math.radians(72.0)  # steepest allowed ray angle from nadir (keeps the horizon out)


class World:
    def __init__(
        self,
        seed: int = 0,
        minutes: float = 1.5,
        scenario: Scenario | None = None,
        width: int = 640,
        height: int = 360,
        fps: float = 30.0,
    ) -> None:
        _check_args(seed, minutes, width, height, fps)
        self.scenario = scn = scenario if scenario is not None else load_scenario(None)
        self.seed, self.width, self.height, self.fps = int(seed), int(width), int(height), float(fps)
        self.n_frames = max(1, int(round(minutes * 60.0 * fps)))
        self.duration_s = self.n_frames / self.fps
        self.cam = Camera(width, height, math.radians(scn.camera.hfov_deg), math.radians(scn.camera.tilt_deg))
        look = self.cam.tilt_rad + math.atan(math.hypot(1.0, height / width) * math.tan(self.cam.hfov_rad / 2))
        if look > MAX_LOOK_RAD:
            raise UserError(
                f"{scn.source}: camera.tilt_deg + the corner field of view reach {math.degrees(look):.0f} deg "
                f"from nadir (max {math.degrees(MAX_LOOK_RAD):.0f}); lower camera.tilt_deg or camera.hfov_deg"
            )
        ss = np.random.SeedSequence([self.seed, 0xD1E0])
        r_kin, r_ev, r_man, r_hab, r_sign = (np.random.default_rng(s) for s in ss.spawn(5))
        self._kin = Kinematics(scn, self.n_frames, self.fps, r_kin)
        sh = scn.dive.start_habitat
        self.first_habitat = int(r_hab.integers(len(HABITATS))) if sh == "random" else HABITATS.index(sh)
        nominal = Geometry.build(self.cam, self._kin.track([]), scn.dive.seabed_depth_m)
        planned = schedule_events(r_ev, scn, self.duration_s, lambda k, p: _estimate(nominal, scn, k, p))
        maneuvers = schedule_maneuvers(r_man, scn, self.duration_s, [(p.start_s, p.est_end_s) for p in planned])
        self._build(planned, maneuvers, r_sign)

    # --- planning ---------------------------------------------------------------------------
    def _build(self, planned: list[PlannedEvent], maneuvers: list[Maneuver], r_sign: np.random.Generator) -> None:
        scn = self.scenario
        coin = r_sign.random(len(maneuvers) + 1)
        # each pass that finds a conflict drops >= 1 maneuver, so this converges
        for _ in range(len(maneuvers) + 1):
            maneuvers = self._lateral_signs(maneuvers, coin)
            track = self._kin.track(maneuvers)
            geo = Geometry.build(self.cam, track, scn.dive.seabed_depth_m)
            real = Realiser(geo, self.first_habitat, self.fps, scn.dive.cruise_speed_mps)
            events: list[RealEvent] = []
            last_end = scn.dive.calm_s - scn.events.min_gap_s
            for p in planned:
                ev = real.realise(p, last_end + scn.events.min_gap_s, self.duration_s - scn.dive.tail_s)
                if ev is None:
                    log.debug("dropped planned %s at %.1f s (overlap or outside the dive)", p.kind, p.start_s)
                    continue
                events.append(ev)
                last_end = ev.end_s
            gap = scn.events.maneuver_gap_s
            keep = [
                m for m in maneuvers if all(m.end_s + gap <= e.start_s or m.start_s >= e.end_s + gap for e in events)
            ]
            if len(keep) == len(maneuvers):
                break
            coin = np.array([c for c, m in zip(coin, maneuvers) if m in keep] + [coin[-1]])
            maneuvers = keep
        self.track: Track = track
        self.geo = geo
        self.events: list[RealEvent] = events
        self.maneuvers: list[Maneuver] = maneuvers
        self.movers: list[Mover] = real.movers
        self.plumes, self.lights = real.plumes, real.lights
        fp = geo.footprint()
        xc = 0.5 * (fp[..., 0].min(-1) + fp[..., 0].max(-1))
        self._x_centre = xc
        margin = float(np.abs(fp[..., 0] - xc[:, None]).max()) + 0.3
        nominal_w = float(np.ptp(fp[0, :, 1]))
        self.ppm = float(np.clip(0.6 * self.width / max(nominal_w, 0.5), 16.0, 160.0))
        self.seabed = SeabedMap(
            self.seed,
            self.ppm,
            self.first_habitat,
            real.boundaries,
            real.objects,
            (float(fp[..., 1].min()) - 0.5, float(fp[..., 1].max()) + 0.5),
            core_m=max(4.0, 2.0 * margin),
            margin_m=margin,
        )
        self.optics = Optics(self.cam, scn.optics, scn.dive.seabed_depth_m, scn.dive.altitude_m, self.seed)
        self._r_cw = self.cam.rot_cw(geo.r_nb)

    def _lateral_signs(self, maneuvers: list[Maneuver], coin: np.ndarray) -> list[Maneuver]:
        """Sway and drift go towards the track centre line when more than 0.3 m off it."""
        out = list(maneuvers)
        for k, m in enumerate(out):
            if m.kind not in ("sway", "drift"):
                continue
            y = self._kin.lateral_position(out[:k])
            y0 = float(y[min(len(y) - 1, int(m.start_s * self.fps))])
            sign = -math.copysign(1.0, y0) if abs(y0) > 0.3 else (1.0 if coin[k] < 0.5 else -1.0)
            out[k] = with_sign(m, sign)
        return out

    # --- public API ---------------------------------------------------------------------------
    def pose(self, i: int) -> Pose:
        return self.track.pose(self._index(i))

    def render(self, i: int) -> np.ndarray:
        """Frame ``i`` as an (H, W, 3) RGB uint8 array."""
        i = self._index(i)
        xc = float(self._x_centre[i])
        c = self.seabed.chunk_index(xc)
        if (xc * self.seabed.ppm) % self.seabed.core_rows > 0.5 * self.seabed.core_rows:
            self.seabed.prefetch(c + 1)  # the vehicle moves north: texture the next chunk early
        m = self.seabed.world_to_chunk(c) @ self.geo.h_iw[i]
        albedo = cv2.warpPerspective(
            self.seabed.chunk(c),
            m,
            (self.width, self.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT,
        )
        for mv in self.movers:
            if mv.active(i):
                _draw_mover(albedo, mv, i, self.geo)
        t = float(self.track.t[i])
        return self.optics.apply(
            albedo,
            self._r_cw[i],
            self.track.position[i],
            t,
            i,
            [p for p in self.plumes if p.amplitude(t) > 0],
            [ls for ls in self.lights if ls.profile(t) > 0],
        )

    def annotations(self) -> dict[str, Any]:
        return {
            "phase1": [
                {
                    "reviewer": "sim",
                    "start_s": round(float(e.start_s), 3),
                    "end_s": round(float(e.end_s), 3),
                    "category": e.category,
                }
                for e in self.events
            ],
            "phase2": [],
            "maneuvers": [
                {"start_s": round(m.start_s, 3), "end_s": round(m.end_s, 3), "kind": m.kind} for m in self.maneuvers
            ],
            "video": {
                "duration_s": self.duration_s,
                "fps": self.fps,
                "width": self.width,
                "height": self.height,
                "seed": self.seed,
            },
        }

    def event_details(self) -> list[dict[str, Any]]:
        """Per-event detail (kind, category, span, key time, parameters) as JSON-ready dicts."""
        out = []
        for e in self.events:
            d: dict[str, Any] = {
                "kind": e.kind,
                "category": e.category,
                "start_s": round(float(e.start_s), 3),
                "end_s": round(float(e.end_s), 3),
                "key_s": None if e.key_s is None else round(float(e.key_s), 3),
            }
            d.update(
                {k: (round(float(v), 4) if isinstance(v, (float, np.floating)) else v) for k, v in e.detail.items()}
            )
            out.append(d)
        return out

    def write(self, out_dir: Path, progress: bool = True) -> dict[str, Path]:
        from dino_explorer.sim.world.writer import write_world

        return write_world(self, Path(out_dir), progress)

    def close(self) -> None:
        """Join the seabed prefetch worker (rendering still works; a later prefetch restarts it)."""
        self.seabed.close()

    def _index(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range [0, {self.n_frames})")
        return i


def _draw_mover(img: np.ndarray, mv: Mover, i: int, geo: Geometry) -> None:
    pts = apply_h(geo.plane_h(i, mv.height), mv.outline(i))
    poly = [np.round(pts * 16).astype(np.int32)]
    col = tuple(float(c) * 255.0 for c in mv.colour)
    cv2.fillPoly(img, poly, col, cv2.LINE_AA, 4)
    if mv.kind == "ray":
        tp = apply_h(geo.plane_h(i, mv.height), mv.tail(i))
        width = max(1, int(round(abs(tp[0, 0] - tp[1, 0] + 1j * (tp[0, 1] - tp[1, 1])) * 0.03)))
        cv2.polylines(img, [np.round(tp * 16).astype(np.int32)], False, col, width, cv2.LINE_AA, 4)
    else:  # darker back and an eye
        back = np.round(pts[: len(pts) // 2 - 1] * 0.75 * 16 + pts[: len(pts) // 2 - 1].mean(0) * 0.25 * 16)
        cv2.polylines(img, [back.astype(np.int32)], False, tuple(c * 0.45 for c in col), 2, cv2.LINE_AA, 4)
        eye = pts[2] * 0.8 + pts[-3] * 0.2
        cv2.circle(
            img,
            (int(eye[0] * 16), int(eye[1] * 16)),
            max(16, int(np.ptp(pts[:, 0]) * 0.4)),
            (10, 10, 10),
            -1,
            cv2.LINE_AA,
            4,
        )


def _estimate(nominal: Geometry, scn: Scenario, kind: str, p: dict[str, Any]) -> float:
    """Planned duration of an event from the nominal footprint (the realised span is measured)."""
    fp = nominal.footprint()[0]
    length = float(np.ptp(fp[:, 0]))
    width = float(np.ptp(fp[:, 1]))
    u = scn.dive.cruise_speed_mps
    if kind == "habitat":
        return (length + 0.5) / u + 1.0
    if kind == "object":
        return (length + 1.25 * p["size_m"]) / u + 1.0
    if kind == "animal":
        return (width + 2.0 * p["span_m"]) / p["speed_mps"] + 1.0
    if kind == "fish_turn":
        return (width + 2.5 * p["length_m"]) / p["speed_mps"] + p["turn_s"] + 1.0
    if kind == "plume":
        return p["ramp_in_s"] + p["hold_s"] + p["ramp_out_s"]
    return 2 * p["ramp_s"] + p["hold_s"]


def _check_args(seed: int, minutes: float, width: int, height: int, fps: float) -> None:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UserError(f"seed must be an integer >= 0, got {seed!r}")
    if not (isinstance(minutes, (int, float)) and 0 < minutes <= 240):
        raise UserError(f"minutes must be in (0, 240], got {minutes!r}")
    for name, v in (("width", width), ("height", height)):
        if not (isinstance(v, (int, np.integer)) and 32 <= v <= 4096 and v % 2 == 0):
            raise UserError(f"{name} must be an even integer in [32, 4096] (H.264 yuv420p), got {v!r}")
    if not (isinstance(fps, (int, float)) and 1.0 <= fps <= 120.0):
        raise UserError(f"fps must be in [1, 120], got {fps!r}")
