"""The pipeline's arch-independent steps (docs/blueos.md, "arm64"): the colour conversion of
decoded frames, the lite encoder's orientation bins and Sobel, each against an independent
expectation (BT.601's equations, float64 angles, OpenCV's Sobel)."""

from __future__ import annotations

import math

import av
import cv2
import numpy as np
import pytest

from dino_explorer.companion.perception.encoders.lite import orientation_bins, sobel
from dino_explorer.companion.video import frame_rgb, iter_frames


def _yuv_frame(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> av.VideoFrame:
    planes = np.concatenate([y, u.reshape(-1, y.shape[1]), v.reshape(-1, y.shape[1])])
    return av.VideoFrame.from_ndarray(planes, format="yuv420p")


def _bt601(y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """BT.601 limited range to RGB in float64, chroma repeated over its 2 × 2 pixels."""
    up = lambda c: np.repeat(np.repeat(c.astype(np.float64), 2, 0), 2, 1) - 128.0  # noqa: E731
    luma = 255.0 / 219.0 * (y.astype(np.float64) - 16.0)
    cb, cr = up(u), up(v)
    rgb = np.stack(
        [
            luma + 255.0 / 112.0 * 0.701 * cr,
            luma - 255.0 / 112.0 * (0.886 * 0.114 / 0.587 * cb + 0.701 * 0.299 / 0.587 * cr),
            luma + 255.0 / 112.0 * 0.886 * cb,
        ],
        axis=-1,
    )
    return np.clip(np.rint(rgb), 0, 255)


@pytest.mark.parametrize(
    "yuv,rgb",
    [((16, 128, 128), (0, 0, 0)), ((235, 128, 128), (255, 255, 255)), ((126, 128, 128), (128, 128, 128)),
     ((81, 90, 240), (255, 0, 0)), ((145, 54, 34), (0, 255, 0)), ((41, 240, 110), (0, 0, 255))],
)  # fmt: skip
def test_bt601_colours_of_a_flat_frame(yuv: tuple[int, int, int], rgb: tuple[int, int, int]) -> None:
    # BT.601's limited-range black, white, mid grey and primaries (Y'CbCr of Rec. 601 tables)
    y = np.full((8, 8), yuv[0], np.uint8)
    u, v = (np.full((4, 4), c, np.uint8) for c in yuv[1:])
    got = frame_rgb(_yuv_frame(y, u, v))
    assert got.shape == (8, 8, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - np.array(rgb)).max() <= 2


def test_frame_rgb_is_bt601_within_one_level() -> None:
    rng = np.random.default_rng(3)
    y = rng.integers(16, 236, (36, 64), dtype=np.uint8)  # Y below 16 is clamped: not compared
    u, v = (rng.integers(16, 241, (18, 32), dtype=np.uint8) for _ in range(2))
    got = frame_rgb(_yuv_frame(y, u, v))
    assert got.shape == (36, 64, 3) and got.dtype == np.uint8
    diff = np.abs(got.astype(np.float64) - _bt601(y, u, v))
    assert diff.max() <= 1 and diff.mean() < 0.1


def test_full_range_and_other_formats_go_to_swscale() -> None:
    rng = np.random.default_rng(4)
    planes = rng.integers(0, 256, (54, 64), dtype=np.uint8)
    full = av.VideoFrame.from_ndarray(planes, format="yuvj420p")
    np.testing.assert_array_equal(frame_rgb(full), full.to_ndarray(format="rgb24"))
    odd = av.VideoFrame.from_ndarray(rng.integers(0, 256, (7, 9, 3), dtype=np.uint8), format="rgb24")
    np.testing.assert_array_equal(frame_rgb(odd), odd.to_ndarray(format="rgb24"))


def test_iter_frames_converts_with_frame_rgb(tmp_path) -> None:
    path = tmp_path / "clip.mp4"
    rng = np.random.default_rng(5)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=10)
        st.width, st.height, st.pix_fmt = 64, 48, "yuv420p"
        for _ in range(3):
            img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    with av.open(str(path)) as c:
        want = [cv2.cvtColor(f.to_ndarray(), cv2.COLOR_YUV2RGB_I420) for f in c.decode(video=0)]
    got = [rgb for _i, _t, rgb in iter_frames(path)]
    assert len(got) == len(want) == 3
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_orientation_bins_on_the_edges_and_between() -> None:
    # exact edges land in the upper bin; the zero vector's bin is irrelevant (no magnitude)
    gx = np.array([1, 1, 0, -1, -1, 0, 1, -1, 2, -3], np.float32)
    gy = np.array([0, 1, 1, 1, 0, -1, -1, -1, 0, 0], np.float32)
    np.testing.assert_array_equal(orientation_bins(gx, gy), [0, 2, 4, 6, 0, 4, 6, 2, 0, 0])
    deg = np.array([10, 30, 50, 80, 100, 120, 150, 170, -10, -100, 200], np.float64)
    rad = np.radians(deg)
    want = [int((d % 180) // 22.5) for d in deg]
    got = orientation_bins(np.cos(rad).astype(np.float32), np.sin(rad).astype(np.float32))
    np.testing.assert_array_equal(got, want)


def test_orientation_bins_equal_float64_angles_off_the_edges() -> None:
    rng = np.random.default_rng(6)
    gx, gy = (rng.normal(size=20000).astype(np.float32) for _ in range(2))
    theta = np.mod(np.arctan2(gy.astype(np.float64), gx.astype(np.float64)), math.pi) / (math.pi / 8)
    away = np.abs(theta - np.rint(theta)) > 1e-5  # float32 products may round across an edge nearer
    got = orientation_bins(gx, gy)
    assert got.dtype == np.int64 and got.min() >= 0 and got.max() <= 7
    np.testing.assert_array_equal(got[away], np.floor(theta[away]).astype(int))
    assert away.mean() > 0.999


def test_sobel_is_opencvs_sobel() -> None:
    rng = np.random.default_rng(7)
    ints = rng.integers(-50, 50, (9, 13)).astype(np.float32)  # integer sums: exact in both
    for img, atol in ((ints, 0.0), (rng.normal(size=(20, 31)).astype(np.float32), 2e-6)):
        gx, gy = sobel(img)
        assert gx.dtype == gy.dtype == np.float32 and gx.shape == gy.shape == img.shape
        np.testing.assert_allclose(gx, cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3), rtol=0, atol=atol)
        np.testing.assert_allclose(gy, cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3), rtol=0, atol=atol)
