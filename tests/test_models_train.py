"""Predictor pre-training on a generated clip (lite encoder + DIS), checkpoints, resume, and the
inference-only ONNX predictor."""

from __future__ import annotations

import inspect
import shutil
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
import torch

from dino_explorer.companion.cli import main as cli_main
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.predictor_online import OnlinePredictor, load_checkpoint
from dino_explorer.companion.surprise.predictor_onnx import OnnxPredictor
from dino_explorer.companion.surprise.score import surprise
from dino_explorer.export.train import TrainConfig, cache_dir, train
from tests.torch_support import assert_tensors_close

L = 10
SMALL = dict(window=L, hidden=32, layers=1, batch=16, progress=False)


def make_clip(path: Path, n: int = 150, fps: int = 10, w: int = 160, h: int = 96) -> Path:
    """A camera panning over a smooth texture along a Lissajous path."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur((rng.random((2 * h, 3 * w, 3)) * 255).astype(np.uint8), (0, 0), 3)
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for i in range(n):
            x, y = int(w // 3 + 30 * np.sin(i * 0.15)), int(h // 4 + 15 * np.sin(i * 0.07))
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(tex[y : y + h, x : x + w]), format="rgb24")
            for p in s.encode(frame):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_clip(tmp_path_factory.mktemp("clip") / "dive.mp4")


@pytest.fixture(scope="module")
def trained(clip: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("train") / "predictor.pt"
    result = train(TrainConfig(videos=(clip,), encoder="lite", out=out, epochs=3, **SMALL))
    return out, result


@pytest.mark.slow  # trains a predictor (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_training_lowers_validation_loss(trained) -> None:
    _out, result = trained
    first, last = result.history[0], result.history[-1]
    assert [r["epoch"] for r in result.history] == [0, 1, 2, 3]
    for v in ("naive", "comp"):
        assert last[f"val_{v}"] < 0.5 * first[f"val_{v}"]
        assert np.isfinite(last[f"train_{v}"])


@pytest.mark.slow  # trains a predictor (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_checkpoint_round_trip_recomputes_val_loss(trained) -> None:
    """Load the checkpoint and recompute the last validation loss with the numpy score from the
    cached features: the split is the final 20 % of samples, targets t >= L."""
    out, result = trained
    models, meta = load_checkpoint(out)
    assert set(models) == {"naive", "comp"}
    assert (models["naive"].d_cue, models["comp"].d_cue) == (0, 2)
    assert (meta["epoch"], meta["window"], meta["d_latent"]) == (3, L, 24)
    (cache,) = cache_dir(out).glob("*.npz")
    data = np.load(cache)
    z, m = data["z"], data["m"]
    n = len(z)
    targets = range(max(L, int(np.floor(0.8 * n))), n)
    for name, cols in (("naive", z), ("comp", np.concatenate([z, m], axis=1))):
        model = models[name].eval()
        with torch.no_grad():
            scores = [
                surprise(z[t], z[t - 1] + model(torch.from_numpy(cols[t - L : t][None]).float())[0].numpy(), 0.5)
                for t in targets
            ]
        assert np.mean(scores) == pytest.approx(result.history[-1][f"val_{name}"], rel=1e-4)


@pytest.mark.slow  # three trainings: 1.6 s CPU of the quick loop (20:02, load 7 on the 2-core box)
def test_resume_equals_uninterrupted_and_uses_cache(
    clip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    train(TrainConfig(videos=(clip,), encoder="lite", out=a, epochs=2, **SMALL))
    shutil.copytree(cache_dir(a), cache_dir(b))  # same features; saves a second extraction
    train(TrainConfig(videos=(clip,), encoder="lite", out=b, epochs=4, **SMALL))

    def no_extract(*_args, **_kw):
        raise AssertionError("features must come from the cache")

    monkeypatch.setattr("dino_explorer.companion.replay.extract_features", no_extract)
    resumed = train(TrainConfig(videos=(clip,), encoder="lite", out=a, epochs=4, resume=True, **SMALL))
    assert [r["epoch"] for r in resumed.history] == [0, 1, 2, 3, 4]
    ma, _ = load_checkpoint(a)
    mb, meta_b = load_checkpoint(b)
    for name in ("naive", "comp"):
        for (ka, va), (kb, vb) in zip(ma[name].state_dict().items(), mb[name].state_dict().items(), strict=True):
            assert ka == kb
            assert_tensors_close(va, vb, rtol=1e-5, atol=1e-6)
    assert resumed.history[-1]["val_comp"] == pytest.approx(meta_b["history"][-1]["val_comp"], rel=1e-5)
    with pytest.raises(UserError, match=r"--resume: .*a\.pt\.state was made with other settings \(window"):
        train(TrainConfig(videos=(clip,), encoder="lite", out=a, epochs=5, resume=True, **(SMALL | {"window": 8})))
    with pytest.raises(UserError, match="no training state"):
        train(TrainConfig(videos=(clip,), encoder="lite", out=tmp_path / "c.pt", epochs=1, resume=True, **SMALL))


@pytest.mark.slow  # trains a predictor (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_exported_predictor_matches_online_predictor(
    trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, _result = trained
    models, _meta = load_checkpoint(out)
    onnx_path = tmp_path / "comp.onnx"
    assert cli_main(["export", "predictor", "--checkpoint", str(out), "--out", str(onnx_path)]) == 0
    assert "comp predictor, D=24, d_cue=2, window 10" in capsys.readouterr().out
    rng = np.random.default_rng(0)
    zs = rng.normal(0.3, 0.1, size=(25, 24)).astype(np.float32)
    cues = rng.normal(0, 0.01, size=(25, 2)).astype(np.float32)
    aligns = ["lagged"] + (["current"] if "cue_align" in inspect.signature(OnlinePredictor).parameters else [])
    for align in aligns:
        kw = {"cue_align": align} if align != "lagged" else {}
        ref = OnlinePredictor(models["comp"], window=L, adapt=False, **kw)
        got = OnnxPredictor(onnx_path, d_latent=24, cue_align=align)
        s_ref = [ref.step(z, c) for z, c in zip(zs, cues, strict=True)]
        s_got = [got.step(z, c) for z, c in zip(zs, cues, strict=True)]
        assert s_got[0] == 0.0 and s_ref[0] == 0.0
        np.testing.assert_allclose(s_got, s_ref, rtol=1e-4, atol=1e-7)
    with pytest.raises(UserError, match=r"comp\.onnx expects D=24 latents, but the encoder gives D=384"):
        OnnxPredictor(onnx_path, d_latent=384)
    assert (
        cli_main(["export", "predictor", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.onnx")])
        == 2
    )
    assert "none.pt: no such file" in capsys.readouterr().err


def test_train_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        cli_main(
            ["train", "--videos", str(tmp_path / "missing.mp4"), "--encoder", "lite", "--out", str(tmp_path / "p.pt")]
        )
        == 2
    )
    assert "missing.mp4: no such file" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert (
        cli_main(["train", "--videos", str(tmp_path / "empty"), "--encoder", "lite", "--out", str(tmp_path / "p.pt")])
        == 2
    )
    assert "holds no videos" in capsys.readouterr().err


@pytest.mark.slow  # exports a DINOv3, then two trainings on it: 2.6 s CPU of the quick loop (20:02, load 7)
def test_train_on_exported_dinov3_and_refuse_other_encoder_on_resume(trained, clip: Path, tmp_path: Path) -> None:
    from dino_explorer.export.dinov3 import LoadedDino, export_dinov3
    from tests.test_models_dinov3 import MEAN, STD, tiny_model

    enc = tmp_path / "tiny_dino.onnx"
    export_dinov3(LoadedDino(tiny_model(False), "tiny", "0" * 64, tuple(MEAN), tuple(STD)), enc, (64, 96))
    lite_out, _ = trained
    with pytest.raises(UserError, match=r"other settings \(d_latent: saved 24, now 64; encoder: saved 'lite24'"):
        train(TrainConfig(videos=(clip,), encoder=str(enc), out=lite_out, epochs=4, resume=True, **SMALL))
    out = tmp_path / "dino.pt"
    result = train(TrainConfig(videos=(clip,), encoder=str(enc), out=out, epochs=1, **SMALL))
    models, meta = load_checkpoint(out)
    assert meta["d_latent"] == 64 and models["comp"].d_latent == 64 and models["comp"].d_in == 66
    assert meta["encoder"].startswith("onnx") and len(result.history) == 2
