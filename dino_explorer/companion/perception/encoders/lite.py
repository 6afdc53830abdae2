"""Weight-free default encoder: colour and texture statistics on a spatial grid.

Needs no download and is deterministic. The frame is resized to ``width × height`` (default
256 × 144, a 16 × 9 grid of 16-pixel cells), blurred with a Gaussian of σ = 1.5 px and converted
to CIE L*a*b* (a perceptual colour space). The blur matters: without it the texture features
followed H.264 artefacts — frame-to-frame surprise on an encoded simulator clip was 3.6× that on
the same frames before encoding, with spikes at keyframes; with it, 1.4×. Each cell gets a 24-dim
descriptor, every entry scaled by fixed constants to O(0.1–1):

====  ===============================================================
 0-2  mean L*/100, a*/64, b*/64
 3-5  std  L*/25,  a*/16, b*/16
 6-13 gradient-orientation energy, 8 unsigned bins over [0, π), fine scale (3 × 3 Sobel on L*)
14-21 the same at a coarse scale (L* blurred again, σ = 3 px)
  22  mean |Laplacian of L*| (fine texture energy)
  23  mean |difference of Gaussians| of L* (blob / mid-scale texture energy)
====  ===============================================================

Orientation energies are ``sqrt(Σ magnitude / cell area) / 4`` per bin. The whole descriptor is
then multiplied by ``SCALE = 5``: the surprise is not scale-free (``||z − ẑ||²`` grows with the
square of the feature scale, the paper's ``τ_min = 0.005`` does not), and at scale 1 the
frame-to-frame Direct Δz score on steady footage (the NOAA clips, simulator dives) was ~0.0003–0.0008,
far below ``τ_min``, so the floor instead of the adaptive threshold decided every trigger.
At scale 5 steady footage scores ~0.01–0.02 and the adaptive term governs, as intended.
The patch grid is (9, 16, 24) and ``z_t`` its mean, exactly as the DINOv3 path pools patch tokens.
"""

from __future__ import annotations

import cv2
import numpy as np

from dino_explorer.companion.perception.base import Encoding

N_BINS = 8
DIM = 6 + 2 * N_BINS + 2
SCALE = 5.0
PRE_BLUR = 1.5  # px at the working size, against sensor noise and codec artefacts


def _cell_index(height: int, width: int, cell: int) -> np.ndarray:
    """``(H, W)`` int64: the index of each pixel's cell in row-major grid order, times ``N_BINS``."""
    gw = width // cell
    return ((np.arange(height) // cell)[:, None] * gw + (np.arange(width) // cell)[None, :]) * N_BINS


_C8, _S8 = np.float32(np.cos(np.pi / 8)), np.float32(np.sin(np.pi / 8))


def orientation_bins(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Unsigned orientation bin of each gradient, ``floor((θ mod π) / (π / 8))``: int64 in [0, 8).

    By comparisons of correctly rounded float32 products, not ``arctan2``: numpy's float32
    arctan2 differs by up to 2 ulp between x86_64 and aarch64, and a gradient on a bin edge
    (``gx == gy``, ``gx == 0``: common on flat, quantised L*) then changed bins -- 18 % of the
    patch features of the NOAA clip differed, by up to 0.18 (docs/blueos.md, "arm64").
    A gradient exactly on an edge lands in the upper bin, as floor() puts it.
    """
    # θ mod π is the angle of whichever of ±(gx, gy) has y > 0 (or y == 0, x > 0): (|gx|, |gy|)
    # in [0, π/2) when gx and gy have the same sign, else (-|gx|, |gy|) in [π/2, π); there
    # θ >= φ for an edge φ exactly when y·cos φ >= x·sin φ, with φ = π/8, π/4, 3π/8 and their
    # mirror images 5π/8, 3π/4, 7π/8 (cos and sin swapped, one negated)
    y, u = np.abs(gy), np.abs(gx)
    p1, q1, p3, q3 = y * _C8, u * _S8, y * _S8, u * _C8
    upper = (gx == 0) | (((gx < 0) != (gy < 0)) & (gy != 0))
    lower_bin = (p1 >= q1).view(np.uint8) + (y >= u).view(np.uint8) + (p3 >= q3).view(np.uint8)
    upper_bin = (p3 <= q3).view(np.uint8) + (y <= u).view(np.uint8) + (p1 <= q1).view(np.uint8) + np.uint8(4)
    # the zero gradient lands in bin 7; it has no magnitude, so no bin gains from it
    return np.where(upper, upper_bin, lower_bin).astype(np.int64)


def sobel(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3 × 3 Sobel ``(d/dx, d/dy)`` of a float32 image, border reflected as OpenCV's default
    (``cv2.Sobel(img, CV_32F, 1, 0, ksize=3)`` and ``(0, 1)`` to rounding).

    In numpy, one IEEE operation at a time, so every architecture gets the same bits: OpenCV's
    float32 Sobel of the blurred L* differed between x86_64 and aarch64 in the last bit of a few
    pixels, enough to move a gradient across an orientation-bin edge (docs/blueos.md, "arm64").
    """
    p = np.pad(img, 1, mode="reflect")  # numpy's "reflect" is OpenCV's BORDER_REFLECT_101
    dx = p[:, 2:] - p[:, :-2]
    dy = p[2:, :] - p[:-2, :]
    gx = (dx[:-2] + dx[2:]) + np.float32(2) * dx[1:-1]
    gy = (dy[:, :-2] + dy[:, 2:]) + np.float32(2) * dy[:, 1:-1]
    return gx, gy


def _orientation_energy(l_chan: np.ndarray, cell: int, gh: int, gw: int, cell_index: np.ndarray) -> np.ndarray:
    gx, gy = sobel(l_chan)
    # not cv2.magnitude: its result depends on the buffers' alignment (SIMD body vs scalar tail:
    # 109 of 300 calls on one frame differed in the last bit), which made encodes irreproducible
    mag = np.sqrt(gx * gx + gy * gy)
    b = orientation_bins(gx, gy)
    # per-(cell, bin) magnitude sums in one pass, not a one-hot image and a reshape-sum
    sums = np.bincount((cell_index + b).ravel(), weights=mag.ravel(), minlength=gh * gw * N_BINS)
    return (np.sqrt(sums / (cell * cell)) / 4.0).astype(np.float32).reshape(gh, gw, N_BINS)


def _cell_mean(img: np.ndarray, gh: int, gw: int) -> np.ndarray:
    """Mean over each cell: an area resize by a whole factor averages exactly the cell's pixels."""
    out: np.ndarray = cv2.resize(img, (gw, gh), interpolation=cv2.INTER_AREA)
    return out


class LiteEncoder:
    name = "lite"
    dim = DIM

    def __init__(self, width: int = 256, height: int = 144, cell: int = 16) -> None:
        if width % cell or height % cell:
            raise ValueError(f"lite encoder size {width}x{height} must be a multiple of cell {cell}")
        self.width, self.height, self.cell = width, height, cell
        self.grid = (height // cell, width // cell)
        self._cell_index = _cell_index(height, width, cell)

    def encode(self, frame_rgb: np.ndarray) -> Encoding:
        if frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3 or frame_rgb.dtype != np.uint8:
            raise ValueError(f"expected an RGB uint8 frame (H, W, 3), got {frame_rgb.shape} {frame_rgb.dtype}")
        gh, gw = self.grid
        c = self.cell
        small = cv2.resize(frame_rgb, (self.width, self.height), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), PRE_BLUR)
        lab = cv2.cvtColor(small.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
        # in float64: in float32, E[x²] − E[x]² of a near-flat cell cancelled to noise (on the NOAA
        # clips up to 0.004 in a std of b*, 1e-3 of the feature)
        lab64 = lab.astype(np.float64)
        mean64 = _cell_mean(lab64, gh, gw)
        std = np.sqrt(np.maximum(_cell_mean(lab64 * lab64, gh, gw) - mean64 * mean64, 0.0)).astype(np.float32)
        mean = mean64.astype(np.float32)
        l_chan = np.ascontiguousarray(lab[..., 0])
        fine = _orientation_energy(l_chan, c, gh, gw, self._cell_index)
        coarse = _orientation_energy(cv2.GaussianBlur(l_chan, (0, 0), 3.0), c, gh, gw, self._cell_index)
        lap = np.abs(cv2.Laplacian(l_chan, cv2.CV_32F, ksize=3))
        dog = np.abs(cv2.GaussianBlur(l_chan, (0, 0), 1.0) - cv2.GaussianBlur(l_chan, (0, 0), 4.0))
        tex = np.stack([_cell_mean(lap, gh, gw) / 20.0, _cell_mean(dog, gh, gw) / 5.0], axis=-1)
        patches = np.concatenate(
            [
                mean * np.array([1 / 100, 1 / 64, 1 / 64], np.float32),
                std * np.array([1 / 25, 1 / 16, 1 / 16], np.float32),
                fine,
                coarse,
                tex,
            ],
            axis=-1,
        ).astype(np.float32) * np.float32(SCALE)
        return Encoding(pooled=patches.mean(axis=(0, 1)), patches=patches)
