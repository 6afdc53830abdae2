"""RAFT export: a randomly initialised torchvision raft_small exported at 128x128 and checked
against torch, its metadata, and the runtime motion estimator."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from dino_explorer.companion.cli import main as cli_main
from dino_explorer.companion.model_files.onnx_session import MotionMeta, read_meta
from dino_explorer.companion.perception.motion.raft_onnx import RaftOnnxMotion

pytest.importorskip("torchvision")

from dino_explorer.export.raft import build_raft

H = W = 128
ITERS = 3


def frames(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random texture and the same texture shifted right by 3 px and down by 2 px."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur((rng.random((H + 16, W + 16, 3)) * 255).astype(np.uint8), (0, 0), 2.0)
    return np.ascontiguousarray(tex[8 : 8 + H, 8 : 8 + W]), np.ascontiguousarray(tex[6 : 6 + H, 5 : 5 + W])


def as_input(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgb.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None]


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[torch.nn.Module, Path, Path]:
    root = tmp_path_factory.mktemp("raft")
    torch.manual_seed(0)
    model = build_raft(small=True).eval()
    ckpt = root / "raft_small_random.pth"
    torch.save(model.state_dict(), ckpt)
    out = root / "raft.onnx"
    assert (
        cli_main(
            [
                "export",
                "raft",
                "--checkpoint",
                str(ckpt),
                "--out",
                str(out),
                "--height",
                str(H),
                "--width",
                str(W),
                "--small",
                "--iters",
                str(ITERS),
            ]
        )
        == 0
    )
    return model, ckpt, out


def test_onnx_flow_matches_torch(exported) -> None:
    import onnxruntime as ort

    model, _ckpt, out = exported
    a, b = frames()
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["image1", "image2"]
    (flow,) = sess.run(["flow"], {"image1": as_input(a).numpy(), "image2": as_input(b).numpy()})
    with torch.no_grad():
        ref = model(as_input(a), as_input(b), num_flow_updates=ITERS)[-1].numpy()
    assert flow.shape == ref.shape == (1, 2, H, W)
    scale = float(np.abs(ref).max())
    assert scale > 1e-3  # a random RAFT still produces a non-trivial field
    assert float(np.abs(flow - ref).max()) <= 1e-3 * scale + 1e-5


def test_metadata_round_trip(exported) -> None:
    _model, ckpt, out = exported
    meta = read_meta(out, MotionMeta)
    assert (meta.arch, meta.input_size, meta.iters) == ("raft_small", (H, W), ITERS)
    assert meta.checkpoint_sha256 == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert "torchvision" in meta.exporter


def test_runtime_motion_is_global_mean_flow(exported) -> None:
    model, _ckpt, out = exported
    motion = RaftOnnxMotion(out, threads=1)
    assert motion.name == "raft"
    a, b = frames(1)
    with torch.no_grad():
        ref = model(as_input(a), as_input(b), num_flow_updates=ITERS)[-1][0].numpy()
    expected = np.array([ref[0].mean() / W, ref[1].mean() / H])
    m = motion.estimate(a, b)
    assert m.shape == (2,) and m.dtype == np.float32
    np.testing.assert_allclose(m, expected, rtol=1e-3, atol=1e-6)
    # a larger frame pair is resized to the exported size
    big_a = np.repeat(np.repeat(a, 2, 0), 2, 1)
    assert motion.flow(big_a, big_a).shape == (H, W, 2)


def test_export_errors(exported, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _model, ckpt, _out = exported
    out = tmp_path / "x.onnx"
    assert (
        cli_main(
            [
                "export",
                "raft",
                "--checkpoint",
                str(ckpt),
                "--out",
                str(out),
                "--height",
                "120",
                "--width",
                "128",
                "--small",
            ]
        )
        == 2
    )
    assert "multiples of 8 and >= 128" in capsys.readouterr().err
    # raft_small weights into raft_large: the error names the variant to use
    assert (
        cli_main(["export", "raft", "--checkpoint", str(ckpt), "--out", str(out), "--height", "128", "--width", "128"])
        == 2
    )
    err = capsys.readouterr().err
    assert str(ckpt) in err and "raft_small (add --small)" in err
    assert not out.exists()
