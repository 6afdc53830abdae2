"""The seabed: a large procedurally textured map, generated lazily in overlapping chunks.

The map lives on a global pixel grid, row ``R = x * ppm`` (north), column ``Q = y * ppm``
(east). Habitats are bands along the transect separated by wavy boundaries
``x = x_b + amp sin(2π y / λ + φ)``; seabed objects are drawn into the texture. A chunk covers a
core of ``core_rows`` rows plus a margin on both sides, wide enough for any camera footprint
whose centre lies in the core, so each frame is one ``warpPerspective`` from one chunk. Chunks
are seamless (see :mod:`dino_explorer.sim.world.noise`): the same world point has the same texel in every
chunk that holds it.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from dino_explorer.sim.world.noise import fbm, octave, white
from dino_explorer.sim.world.scenario import HABITATS

ALIGN = 256  # chunk origins are multiples of this (the largest noise spacing)
SHADOW_OFFSET_M, SHADOW_BLUR_M = 0.08, 0.05
SHADOW_REACH_M = math.hypot(SHADOW_OFFSET_M, SHADOW_OFFSET_M) + 3 * SHADOW_BLUR_M


@dataclass(frozen=True)
class Boundary:
    """Habitat boundary: north of ``x + amp sin(2π y / wavelength + phase)`` is ``habitat``."""

    x: float
    habitat: int
    amp: float = 0.2
    wavelength: float = 3.0
    phase: float = 0.0

    def offset(self, y: np.ndarray) -> np.ndarray:
        return self.amp * np.sin(2 * math.pi * y / self.wavelength + self.phase)


@dataclass(frozen=True)
class SeabedObject:
    kind: str  # "tyre" | "crate"
    x: float
    y: float
    size: float
    angle: float

    @property
    def radius(self) -> float:
        return 0.5 * self.size * (1.0 if self.kind == "tyre" else math.hypot(1.0, 0.7))

    @property
    def reach(self) -> float:
        """Radius of everything drawn for the object, its soft shadow included."""
        return self.radius + SHADOW_REACH_M

    def outline(self, n: int = 24) -> np.ndarray:
        """World (x, y) points on a circle enclosing the object and its shadow, (n, 2)."""
        a = np.linspace(0, 2 * math.pi, n, endpoint=False)
        return np.stack([self.x + self.reach * np.cos(a), self.y + self.reach * np.sin(a)], -1)


def _smooth(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _spacing(metres: float, ppm: float) -> int:
    s = 2 ** round(math.log2(max(metres * ppm, 2.0)))
    return int(min(max(s, 2), ALIGN))


class SeabedMap:
    def __init__(
        self,
        seed: int,
        ppm: float,
        first_habitat: int,
        boundaries: list[Boundary],
        objects: list[SeabedObject],
        y_range: tuple[float, float],
        core_m: float,
        margin_m: float,
        cache: int = 3,
    ) -> None:
        self.seed, self.ppm = seed, ppm
        self.first_habitat = first_habitat
        self.boundaries = sorted(boundaries, key=lambda b: b.x)
        self.objects = objects
        self.core_rows = max(ALIGN, int(math.ceil(core_m * ppm / ALIGN)) * ALIGN)
        self.margin_rows = int(math.ceil(margin_m * ppm / ALIGN)) * ALIGN
        self.q0 = int(math.floor(y_range[0] * ppm / ALIGN)) * ALIGN
        self.q1 = int(math.ceil(y_range[1] * ppm / ALIGN)) * ALIGN
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_size = cache
        self._pending: dict[int, Future[np.ndarray]] = {}
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self._sp = {
            name: _spacing(m, ppm) for name, m in (("large", 1.0), ("mid", 0.25), ("small", 0.06), ("fine", 0.025))
        }

    # --- geometry -------------------------------------------------------------------------
    def chunk_index(self, x_centre: float) -> int:
        return int(math.floor(x_centre * self.ppm / self.core_rows))

    def chunk_origin(self, c: int) -> tuple[int, int]:
        """Global (row, col) of the chunk's texel (0, 0)."""
        return c * self.core_rows - self.margin_rows, self.q0

    def world_to_chunk(self, c: int) -> np.ndarray:
        """3x3 matrix mapping world (x, y, 1) to chunk pixel (col, row, 1)."""
        r0, q0 = self.chunk_origin(c)
        return np.array([[0.0, self.ppm, -q0], [self.ppm, 0.0, -r0], [0.0, 0.0, 1.0]])

    def habitat_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        lab = np.full(np.broadcast_shapes(np.shape(x), np.shape(y)), self.first_habitat, np.int8)
        for b in self.boundaries:
            lab = np.where(x >= b.x + b.offset(y), np.int8(b.habitat), lab)
        return lab

    # --- texture --------------------------------------------------------------------------
    def chunk(self, c: int) -> np.ndarray:
        """Chunk ``c`` as an RGB uint8 albedo image (cached; waits for a prefetch in flight)."""
        with self._lock:
            img = self._cache.get(c)
            fut = self._pending.pop(c, None)
        if img is not None:
            with self._lock:
                self._cache.move_to_end(c)
            return img
        img = fut.result() if fut is not None else self._make_chunk(c)
        with self._lock:
            self._cache[c] = img
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return img

    def prefetch(self, c: int) -> None:
        """Start texturing chunk ``c`` on a worker thread (numpy/cv2 release the GIL), so that a
        sequential reader does not stall when it reaches it. The result is identical."""
        with self._lock:
            if c in self._cache or c in self._pending:
                return
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="seabed")
            self._pending[c] = self._pool.submit(self._make_chunk, c)

    def close(self) -> None:
        """Finish and join the prefetch worker (if any)."""
        with self._lock:
            pool, self._pool = self._pool, None
            self._pending.clear()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def _make_chunk(self, c: int) -> np.ndarray:
        r0, q0 = self.chunk_origin(c)
        nr, nq = self.core_rows + 2 * self.margin_rows, self.q1 - self.q0
        xs = (r0 + np.arange(nr, dtype=np.float64)) / self.ppm
        ys = (q0 + np.arange(nq, dtype=np.float64)) / self.ppm
        lab = self.habitat_at(xs[:, None], ys[None, :])
        present = [h for h in range(len(HABITATS)) if self._segment_in(h, xs[0], xs[-1])]
        sp, s = self._sp, self.seed
        n = {
            "large": fbm(r0, q0, nr, nq, (sp["large"], sp["mid"]), s * 7 + 1),
            "mid": fbm(r0, q0, nr, nq, (sp["mid"], sp["small"]), s * 7 + 2),
            "small": octave(r0, q0, nr, nq, sp["small"], s * 7 + 3),
            "fine": octave(r0, q0, nr, nq, sp["fine"], s * 7 + 4),
            "grain": white(r0, q0, nr, nq, s * 7 + 5),
        }
        out = np.zeros((nr, nq, 3), np.float32)
        for h in present:
            tex = _TEXTURES[HABITATS[h]](n, xs[:, None].astype(np.float32), ys[None, :].astype(np.float32))
            mask = lab == h
            out[mask] = tex[mask]
        for obj in self.objects:
            self._draw_object(out, obj, r0, q0)
        return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)

    def _segment_in(self, h: int, x_lo: float, x_hi: float) -> bool:
        edges = [(-math.inf, self.first_habitat)] + [(b.x, b.habitat) for b in self.boundaries]
        for k, (x_start, hab) in enumerate(edges):
            x_end = edges[k + 1][0] if k + 1 < len(edges) else math.inf
            amp = 0.5
            if hab == h and x_start - amp <= x_hi and x_end + amp >= x_lo:
                return True
        return False

    def _draw_object(self, out: np.ndarray, obj: SeabedObject, r0: int, q0: int) -> None:
        ppm = self.ppm
        rad = obj.reach * 1.1 * ppm
        cr, cq = obj.x * ppm - r0, obj.y * ppm - q0
        rlo, rhi = int(max(0, cr - rad)), int(min(out.shape[0], cr + rad + 1))
        qlo, qhi = int(max(0, cq - rad)), int(min(out.shape[1], cq + rad + 1))
        if rlo >= rhi or qlo >= qhi:
            return
        patch = out[rlo:rhi, qlo:qhi]
        shape = (rhi - rlo, qhi - qlo)
        centre = ((cq - qlo) * 16, (cr - rlo) * 16)
        body = np.zeros(shape, np.uint8)
        half = 0.5 * obj.size * ppm
        if obj.kind == "tyre":
            cv2.circle(body, (round(centre[0]), round(centre[1])), round(half * 16), 255, -1, cv2.LINE_AA, 4)
            cv2.circle(body, (round(centre[0]), round(centre[1])), round(0.55 * half * 16), 0, -1, cv2.LINE_AA, 4)
        else:
            box = cv2.boxPoints(((centre[0] / 16, centre[1] / 16), (2 * half, 1.4 * half), math.degrees(obj.angle)))
            cv2.fillPoly(body, [np.round(box * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        m = body.astype(np.float32) / 255.0
        shift = max(1, int(SHADOW_OFFSET_M * ppm))
        shadow = cv2.GaussianBlur(np.roll(m, (shift, shift), (0, 1)), (0, 0), max(1.0, SHADOW_BLUR_M * ppm))
        patch *= (1.0 - 0.55 * shadow)[..., None]
        rr, qq = np.mgrid[rlo:rhi, qlo:qhi]
        g = white(r0 + rlo, q0 + qlo, *shape, self.seed * 7 + 11)
        if obj.kind == "tyre":
            ang = np.arctan2(rr - cr, qq - cq)
            tread = 0.5 + 0.5 * np.sin(ang * 36.0)
            lum = 0.07 + 0.06 * tread + 0.03 * g
            col = np.stack([lum, lum, lum * 1.08], -1)
        else:
            u = ((qq - cq) * math.cos(obj.angle) + (rr - cr) * math.sin(obj.angle)) / max(half, 1.0)
            planks = (np.abs(np.sin(u * math.pi * 2.5)) > 0.12).astype(np.float32)
            lum = (0.35 + 0.25 * g) * (0.55 + 0.45 * planks)
            col = np.stack([lum * 1.5, lum * 0.8, lum * 0.4], -1)
        patch[:] = patch * (1.0 - m[..., None]) + col.astype(np.float32) * m[..., None]


def _sand(n: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    phase = 2 * math.pi * (x * 0.95 + y * 0.3) / 0.12 + 9.0 * n["large"]
    rip = 0.5 + 0.5 * np.sin(phase)
    lum = 0.60 + 0.07 * rip + 0.10 * (n["large"] - 0.5) + 0.05 * (n["small"] - 0.5) + 0.07 * (n["grain"] - 0.5)
    return lum[..., None] * np.array([1.15, 1.0, 0.76], np.float32)


def _gravel(n: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    stones = _smooth(0.47, 0.58, n["small"])
    lum = 0.34 + 0.42 * stones * (0.55 + 0.9 * n["fine"]) + 0.12 * (n["mid"] - 0.5) + 0.06 * (n["grain"] - 0.5)
    brown = _smooth(0.3, 0.7, n["large"])[..., None]
    tint = (1 - brown) * np.array([1.0, 1.0, 1.02], np.float32) + brown * np.array([1.12, 0.96, 0.78], np.float32)
    return lum[..., None] * tint


def _shells(n: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    base = (0.24 + 0.06 * (n["large"] - 0.5) + 0.05 * (n["grain"] - 0.5))[..., None] * np.array(
        [1.1, 1.0, 0.85], np.float32
    )
    dense = _smooth(0.3, 0.55, n["mid"])
    shells = (_smooth(0.56, 0.64, n["fine"]) * dense)[..., None]
    dark = (_smooth(0.40, 0.33, n["fine"]) * dense * 0.6)[..., None]
    white_col = np.array([0.93, 0.91, 0.86], np.float32) * (0.85 + 0.3 * n["grain"])[..., None]
    out = base * (1 - shells) + white_col * shells
    return out * (1 - dark) + np.array([0.08, 0.08, 0.1], np.float32) * dark


def _reef(n: dict[str, np.ndarray], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    base = np.array([0.16, 0.22, 0.15], np.float32)
    cols = np.array([[0.55, 0.25, 0.50], [0.85, 0.45, 0.22], [0.30, 0.55, 0.30], [0.80, 0.75, 0.45]], np.float32)
    which = np.clip((n["large"] * 4.0 * 1.6 - 1.2).astype(np.int32), 0, 3)
    coral = _smooth(0.45, 0.55, n["mid"])[..., None]
    detail = (0.55 + 0.9 * n["small"] * (0.6 + 0.8 * n["fine"]))[..., None]
    return (base * (1 - coral) + cols[which] * coral) * detail


_TEXTURES = {"sand": _sand, "gravel": _gravel, "shells": _shells, "reef": _reef}
