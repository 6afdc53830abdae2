"""bench-speed runs and reports finite numbers; the streaming GRU equals the windowed one where
that is exact; helpers (stats, cpuinfo parsing, trigger agreement, overlap threads) by hand."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
import torch

from dino_explorer.benchmarks.machine import parse_cpuinfo
from dino_explorer.benchmarks.pipeline import FrameReader
from dino_explorer.benchmarks.report import render, write_json
from dino_explorer.benchmarks.signal_compare import agreement, corr
from dino_explorer.benchmarks.speed import quick_config, run
from dino_explorer.benchmarks.stats import summarize
from dino_explorer.companion.cli import main as cli_main
from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.predictor_online import OnlinePredictor, build_model
from dino_explorer.companion.surprise.predictor_stage import build_predictors
from dino_explorer.companion.surprise.streaming import StreamingPredictor, make_predictor
from tests.torch_support import assert_tensors_close


def _video(path: Path, n: int = 24, w: int = 160, h: int = 96) -> Path:
    """A short H.264 clip of a textured pattern drifting right by 2 px per frame."""
    yy, xx = np.mgrid[0:h, 0:w]
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=Fraction(30))
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for i in range(n):
            x = xx - 2 * i
            img = np.stack(
                [
                    127 + 100 * np.sin(x / 7.0),
                    127 + 100 * np.cos(yy / 5.0 + x / 11.0),
                    127 + 60 * np.sin((x + yy) / 9.0),
                ],
                -1,
            ).astype(np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(pkt)
        for pkt in s.encode(None):
            out.mux(pkt)
    return path


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _video(tmp_path_factory.mktemp("bench") / "clip.mp4")


@pytest.mark.slow  # ~16 s on a loaded 2-core box
def test_quick_benchmark_runs_with_finite_numbers(clip: Path, tmp_path: Path) -> None:
    cfg = quick_config(videos=(clip,), frames=5, warmup=1, isolate=False, torch_threads=1, signal_samples=30)
    report = run(cfg)
    pipes = [r for r in report.rows if r.kind == "pipeline"]
    assert {r.name for r in pipes} >= {"lite+dis-fast+window-seq", "lite+dis-fast+stream-seq"}
    assert any("overlap" in r.name for r in pipes)
    for r in report.rows:
        assert r.skipped is None, (r.name, r.skipped)
        for name, st in r.stages.items():
            assert st.finite, (r.name, name, st)
            assert st.median_ms <= st.p95_ms <= st.max_ms + 1e-9
        for key, value in r.metrics.items():
            assert math.isfinite(value), (r.name, key)
    for r in pipes:
        assert r.stages["step_total"].n == 5 and r.metrics["fps"] > 0
    assert {r.kind for r in report.rows} == {"baseline", "pipeline", "daemon", "uplink", "motion", "replay", "gru"}
    assert {r.name for r in report.rows if r.kind == "daemon"} == {
        "daemon-lite+dis-fast+window@10Hz",
        "daemon-lite+dis-fast+stream@10Hz",
    }
    for r in report.rows:
        if r.kind == "daemon":  # 5 analysis steps at 10 Hz of a 30 FPS camera; the ratio is what it says
            m = r.metrics
            assert (m["steps"], m["frames"]) == (5, 15) and m["live_frames"] >= 1
            assert m["ratio_cpu"] == pytest.approx(m["other_cpu_ms_s"] / m["encoder_cpu_ms_s"])
    up = {r.name: r.metrics for r in report.rows if r.kind == "uplink"}
    assert up["uplink-full"]["live_frames"] == up["uplink-full"]["frames"] + 1  # + the warm-up frame
    assert up["uplink-full"]["uplink_kbit_s"] > up["uplink-base"]["uplink_kbit_s"] > 0
    assert {r.name for r in report.rows if r.kind == "gru"} == {"gru-D24-autograd", "gru-D24-bptt", "gru-D24-numpy"}
    (sig,) = report.signals
    assert sig.n_samples == 30 and sig.exact_max_abs_diff < 1e-5
    assert all(math.isfinite(v.corr_raw) for v in sig.variants)
    text = render(report)
    assert report.machine.cpu_model in text and "| target" in text
    write_json(report, tmp_path / "bench.json")
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["machine"]["logical_cpus"] >= 1 and len(data["targets"]) == len(report.targets)


def test_cli_rejects_unknown_encoder(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["bench-speed", "--quick", "--encoders", "vit-nope"]) == 2
    err = capsys.readouterr().err
    assert "vit-nope" in err and "vits16-224" in err


def _cues(n: int, d: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    z = np.cumsum(rng.normal(0, 0.1, (n, d)), axis=0).astype(np.float32)
    return z, rng.normal(0, 0.05, (n, 2)).astype(np.float32)


def _run(p: OnlinePredictor, z: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    s, zh = [], []
    for k in range(len(z)):
        s.append(p.step(z[k], m[k]))
        if k:
            zh.append(p.z_hat.copy())
    return np.array(s), zh


@pytest.mark.parametrize("cue_align", ["lagged", "current"])
def test_stream_equals_window_without_adaptation(cue_align: str) -> None:
    z, m = _cues(30, 6)
    try:
        win = make_predictor(build_model(6, 2, hidden=16, seed=3), "window", 30, adapt=False, cue_align=cue_align)
    except TypeError:
        pytest.skip("OnlinePredictor of this checkout has no cue_align")
    stream = make_predictor(build_model(6, 2, hidden=16, seed=3), "stream", 30, adapt=False, cue_align=cue_align)
    assert isinstance(stream, StreamingPredictor) and type(win) is OnlinePredictor
    s_w, zh_w = _run(win, z, m)
    s_s, zh_s = _run(stream, z, m)
    np.testing.assert_allclose(s_s, s_w, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.stack(zh_s), np.stack(zh_w), rtol=1e-5, atol=1e-6)


def test_stream_differs_from_a_window_shorter_than_the_sequence() -> None:
    z, m = _cues(30, 6)
    win = make_predictor(build_model(6, 2, hidden=16, seed=3), "window", 5, adapt=False)
    stream = make_predictor(build_model(6, 2, hidden=16, seed=3), "stream", 5, adapt=False)
    s_w, _ = _run(win, z, m)
    s_s, _ = _run(stream, z, m)
    np.testing.assert_allclose(s_s[:6], s_w[:6], rtol=1e-5, atol=1e-6)  # history <= window: same
    assert np.max(np.abs(s_s[10:] - s_w[10:])) > 1e-4  # truncated window forgets, the state does not


def test_first_online_update_is_identical() -> None:
    """Scoring sample 2 both forms see one cue from a zero state: same loss, same SGD step."""
    z, m = _cues(3, 5)
    win = make_predictor(build_model(5, 2, hidden=8, seed=1), "window", 50, lr=0.01)
    stream = make_predictor(build_model(5, 2, hidden=8, seed=1), "stream", 50, lr=0.01)
    before = [p.detach().clone() for p in win.model.parameters()]
    for k in range(2):
        assert win.step(z[k], m[k]) == pytest.approx(stream.step(z[k], m[k]), rel=1e-6)
    for a, b, c in zip(win.model.parameters(), stream.model.parameters(), before):
        assert_tensors_close(a, b)
    assert any(not torch.equal(a, c) for a, c in zip(win.model.parameters(), before))


def test_engine_predictor_mode_from_config() -> None:
    from dino_explorer.companion.surprise.predictor_numpy import NumpyOnlinePredictor, NumpyStreamingPredictor

    default_comp, default_naive = build_predictors(config_from_dict({}, env={}), 24, 2)
    assert type(default_comp) is NumpyOnlinePredictor and type(default_naive) is NumpyOnlinePredictor
    comp, naive = build_predictors(config_from_dict({"predictor": {"mode": "stream", "hidden": 8}}, env={}), 24, 2)
    assert isinstance(comp, NumpyStreamingPredictor) and isinstance(naive, NumpyStreamingPredictor)
    with pytest.raises(UserError, match="mode.*'window'.*'stream'"):
        config_from_dict({"predictor": {"mode": "fast"}}, env={})


def test_summarize_by_hand() -> None:
    st = summarize([0.001, 0.002, 0.003, 0.004])
    assert (st.n, st.mean_ms, st.median_ms, st.max_ms) == (
        4,
        pytest.approx(2.5),
        pytest.approx(2.5),
        pytest.approx(4.0),
    )
    assert st.p95_ms == pytest.approx(3.85)  # linear: 3 + 0.85 * (4 - 3)
    assert not summarize([]).finite


def test_parse_cpuinfo() -> None:
    x86 = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Gold\nflags\t\t: fpu sse4_2 avx avx2 avx512f amx_int8\n"
    assert parse_cpuinfo(x86) == ("Intel(R) Xeon(R) Gold", ("sse4_2", "avx", "avx2", "avx512f", "amx_int8"))
    arm = "processor\t: 0\nFeatures\t: fp asimd evtstrm asimddp\nHardware\t: BCM2835\nModel\t: Raspberry Pi 5\n"
    assert parse_cpuinfo(arm) == ("BCM2835", ("asimd", "asimddp"))


def test_trigger_agreement_and_correlation_by_hand() -> None:
    assert agreement([1.0, 5.0], [1.2, 9.0], 0.5) == (1, 0.5, 0.5, 0.5)
    assert agreement([], [], 0.5)[0] == 0
    assert corr(np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 6.5])) == pytest.approx(
        4.5 / math.sqrt(2 * 10.1666667), abs=1e-6
    )
    assert math.isnan(corr(np.ones(3), np.arange(3.0)))


def test_frame_reader_reraises_and_joins() -> None:
    def source():
        yield 0, 0.0, np.zeros((2, 2, 3), np.uint8)
        raise UserError("video x.mp4: decoding failed")

    reader = FrameReader(source())
    assert next(reader)[0] == 0
    with pytest.raises(UserError, match="x.mp4"):
        next(reader)
    reader.close()
    full = FrameReader(((i, 0.0, np.zeros(1)) for i in range(100)), maxsize=2)
    assert next(full)[0] == 0
    full.close()  # the producer is blocked on a full queue: close must still stop and join it


def test_dis_converts_each_frame_once_and_matches_uncached(monkeypatch: pytest.MonkeyPatch) -> None:
    from dino_explorer.companion.perception.motion.dis import DisMotion

    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (90, 160, 3), dtype=np.uint8)
    frames = [np.ascontiguousarray(np.roll(base, 2 * k, axis=1)) for k in range(4)]
    cached, calls = DisMotion("fast", 80), []
    real = cached._grey
    monkeypatch.setattr(cached, "_grey", lambda rgb: calls.append(1) or real(rgb))
    twin = DisMotion("fast", 80)  # same call history, but ``prev`` is always a new array
    for k in range(1, 4):
        np.testing.assert_array_equal(cached.flow(frames[k - 1], frames[k]), twin.flow(frames[k - 1].copy(), frames[k]))
    assert len(calls) == 2 + 1 + 1  # first pair: both frames; later pairs: only the new frame
