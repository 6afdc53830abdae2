"""The weight-free lite encoder against its documented descriptor, computed cell by cell with
plain loops (the OpenCV filters are the library's; the per-cell statistics and orientation bins are
re-derived here), and against hand-built gradients whose orientation bin is known."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dino_explorer.companion.perception.encoders.lite import DIM, N_BINS, PRE_BLUR, SCALE, LiteEncoder

CELL = 16


def reference(frame: np.ndarray, cell: int = CELL) -> np.ndarray:
    """The module docstring's table, one cell at a time (the frame is at the working size)."""
    small = cv2.GaussianBlur(frame, (0, 0), PRE_BLUR)
    lab = cv2.cvtColor(small.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab).astype(np.float64)
    l_chan = np.ascontiguousarray(lab[..., 0].astype(np.float32))

    def orientation(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
        # unsigned angle in [0, π), binned in float64 (an exact diagonal, gx == gy, is 2.0 bins:
        # the upper bin, as the encoder's exact comparisons put it)
        ang = np.mod(np.arctan2(gy.astype(np.float64), gx.astype(np.float64)), np.pi)
        bins = np.minimum((ang * (N_BINS / np.pi)).astype(int), N_BINS - 1)
        return np.hypot(gx.astype(np.float64), gy.astype(np.float64)), bins

    fine, coarse = orientation(l_chan), orientation(cv2.GaussianBlur(l_chan, (0, 0), 3.0))
    lap = np.abs(cv2.Laplacian(l_chan, cv2.CV_32F, ksize=3)).astype(np.float64)
    dog = np.abs(cv2.GaussianBlur(l_chan, (0, 0), 1.0) - cv2.GaussianBlur(l_chan, (0, 0), 4.0)).astype(np.float64)
    gh, gw = frame.shape[0] // cell, frame.shape[1] // cell
    out = np.zeros((gh, gw, DIM))
    for r in range(gh):
        for c in range(gw):
            sl = (slice(r * cell, (r + 1) * cell), slice(c * cell, (c + 1) * cell))
            px = lab[sl].reshape(-1, 3)
            out[r, c, 0:3] = px.mean(axis=0) / [100, 64, 64]
            out[r, c, 3:6] = px.std(axis=0) / [25, 16, 16]
            for k, (mag, bins) in enumerate((fine, coarse)):
                m, b = mag[sl].ravel(), bins[sl].ravel()
                for j in range(N_BINS):
                    out[r, c, 6 + k * N_BINS + j] = np.sqrt(m[b == j].sum() / cell**2) / 4
            out[r, c, 22] = lap[sl].mean() / 20
            out[r, c, 23] = dog[sl].mean() / 5
    return out * SCALE


def test_descriptor_equals_the_cell_by_cell_reference() -> None:
    rng = np.random.default_rng(5)
    # texture at several scales plus flat patches (their std is exactly 0)
    frame = cv2.resize(rng.integers(0, 256, (8, 16, 3), dtype=np.uint8), (128, 64), interpolation=cv2.INTER_CUBIC)
    frame = cv2.add(frame, rng.integers(0, 40, frame.shape, dtype=np.uint8))
    frame[:32, :32] = (40, 90, 160)
    enc = LiteEncoder(width=128, height=64, cell=CELL)
    got = enc.encode(frame)
    want = reference(frame)
    assert got.patches.shape == (4, 8, DIM) and got.patches.dtype == np.float32
    # the coarse orientation energies at 1e-3: in the flat corner the blurred L*'s gradients are
    # its float32 rounding (|g| ~ 1e-5), noise whose bin differs between the two Sobel
    # implementations (numpy's one op at a time, OpenCV's); such a bin's energy stays < 1e-3,
    # where a real gradient's is O(0.1). Elsewhere the two differ by rounding only.
    coarse = slice(6 + N_BINS, 6 + 2 * N_BINS)
    np.testing.assert_allclose(got.patches[..., coarse], want[..., coarse], atol=1e-3)
    got_p, want_p = got.patches.copy(), want.copy()
    got_p[..., coarse] = want_p[..., coarse] = 0.0
    np.testing.assert_allclose(got_p, want_p, atol=5e-5)
    np.testing.assert_allclose(got.pooled, want.mean(axis=(0, 1)), atol=1e-4)
    # the flat corner cells' colour std: zero, not float32 cancellation noise
    assert np.abs(got.patches[0, 0, 3:6]).max() < 1e-6


@pytest.mark.parametrize(
    "direction,bin_",
    [("right", 0), ("left", 0), ("down", N_BINS // 2), ("up", N_BINS // 2)],
)
def test_a_ramp_puts_its_energy_in_its_orientation_bin(direction: str, bin_: int) -> None:
    """A brightness ramp has one gradient direction; unsigned bins fold left onto right (angle π
    is bin 0) and up onto down."""
    ramp = np.linspace(40, 215, 128)
    img = {
        "right": np.tile(ramp, (64, 1)),
        "left": np.tile(ramp[::-1], (64, 1)),
        "down": np.tile(ramp[:64, None], (1, 128)),
        "up": np.tile(ramp[:64][::-1, None], (1, 128)),
    }[direction]
    frame = np.repeat(img[..., None], 3, axis=2).astype(np.uint8)
    fine = LiteEncoder(width=128, height=64, cell=CELL).encode(frame).patches[1:3, 2:6, 6 : 6 + N_BINS]
    # inner cells (away from the image border's reflected gradients)
    assert (fine[..., bin_] > 0.1).all()
    others = np.delete(fine, bin_, axis=-1)
    assert others.max() < 0.2 * fine[..., bin_].min()


def test_working_size_must_be_whole_cells_and_frames_rgb_uint8() -> None:
    with pytest.raises(ValueError, match="multiple of cell"):
        LiteEncoder(width=100, height=64)
    with pytest.raises(ValueError, match="RGB uint8"):
        LiteEncoder().encode(np.zeros((64, 64, 3), np.float32))


def test_the_same_frame_encodes_to_the_same_bits() -> None:
    """Replays and the daemon must agree exactly: no result may depend on where a buffer landed
    in memory (cv2.magnitude's did, by its SIMD body vs its scalar tail)."""
    rng = np.random.default_rng(3)
    scene = rng.integers(0, 255, (90, 400, 3), dtype=np.uint8)
    frames = [np.ascontiguousarray(scene[:, 4 * k : 4 * k + 160]) for k in range(12)]
    enc = LiteEncoder()
    first = [enc.encode(f).patches.copy() for f in frames]
    held = []
    for _ in range(15):
        held.append(np.empty(int(rng.integers(1, 4096)), np.uint8))  # shift later allocations
        for f, want in zip(frames, first, strict=True):
            np.testing.assert_array_equal(enc.encode(f).patches, want)
