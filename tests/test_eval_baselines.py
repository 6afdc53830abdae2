"""Baselines: uniform triggers, the α-sweep (same extractor), Pareto fronts and PySceneDetect."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.baselines import Policy, uniform_phases, uniform_policies, uniform_triggers
from dino_explorer.companion.eval.inputs import Signals
from dino_explorer.companion.eval.scenedetect_baseline import scenedetect_policies
from dino_explorer.companion.eval.sweep import alpha_sweep, fronts, pareto_front, signal_policies
from dino_explorer.companion.surprise.extractor import ExtractorParams, extract


def test_uniform_triggers() -> None:
    assert uniform_triggers(10.0, 3.0) == [3.0, 6.0, 9.0]
    assert uniform_triggers(9.0, 3.0) == [3.0, 6.0]  # 9.0 is not < 9.0
    assert uniform_triggers(2.0, 5.0) == []
    assert uniform_policies(10.0, [5.0])[Policy("uniform", 5.0)] == [5.0]
    # a phase moves the first tick; phase 0 keeps the tick at 0 out
    assert uniform_triggers(10.0, 4.0, 2.0) == [2.0, 6.0]
    assert uniform_triggers(10.0, 4.0, 0.5) == [0.5, 4.5, 8.5]
    assert uniform_phases(4.0, 4) == [0.0, 1.0, 2.0, 3.0]
    pol = uniform_policies(10.0, [4.0], n_phases=2)
    assert pol == {Policy("uniform", 4.0, 0.0): [4.0, 8.0], Policy("uniform", 4.0, 2.0): [2.0, 6.0]}
    with pytest.raises(UserError, match="phase"):
        uniform_triggers(10.0, 4.0, 4.0)
    with pytest.raises(UserError, match="period must be > 0"):
        uniform_triggers(10.0, 0.0)
    assert Policy("uniform", 12.0).setting == "Δt=12 s" and Policy("comp", 2.5).setting == "α=2.5"
    with pytest.raises(UserError, match="unknown method 'nope'"):
        Policy("nope", 1.0)


def _signal(n: int = 400, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.gamma(2.0, 0.01, n)
    for k, amp in ((120, 0.3), (200, 0.08), (260, 0.05), (330, 0.6)):
        x[k : k + 3] += amp
    return x


def test_alpha_sweep_equals_extract_at_each_alpha() -> None:
    x = _signal()
    rate = 10.0
    t = np.arange(len(x)) / rate
    params = ExtractorParams(warmup=50)
    sweep = alpha_sweep(x, t, rate, params, [0.5, 1.5, 2.5, 4.0])
    for a, times in sweep.items():
        assert times == [tr.t_s for tr in extract(x, rate, replace(params, alpha=a), t)]
    counts = [len(sweep[a]) for a in (0.5, 1.5, 2.5, 4.0)]
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]  # higher α, fewer triggers


def test_signal_policies_reads_variant_columns(tmp_path) -> None:
    x = _signal()
    t = np.arange(len(x)) / 10.0
    sig = Signals(tmp_path / "s.csv", {"t_s": t, "s_comp": x, "s_naive": x[::-1].copy(), "s_direct": x * 2})
    pol = signal_policies(sig, 10.0, ExtractorParams(warmup=50), [2.5])
    assert set(pol) == {Policy("comp", 2.5), Policy("naive", 2.5), Policy("direct", 2.5)}
    assert pol[Policy("comp", 2.5)] == [tr.t_s for tr in extract(x, 10.0, ExtractorParams(warmup=50), t)]
    with pytest.raises(UserError, match="no column 's_comp'"):
        signal_policies(Signals(tmp_path / "s.csv", {"t_s": t}), 10.0, ExtractorParams(), [2.5])


def test_pareto_front() -> None:
    pts = [(10, 5), (20, 4), (15, 6), (30, 1), (20, 2), (5, 6)]
    # (5,6) dominated by (15,6); (20,2) by (20,4); (10,5) by (15,6)
    assert pareto_front(pts) == [(15, 6), (20, 4), (30, 1)]
    rows = [
        {"method": "a", "bsr": 0.5, "peak_f1": 0.2},
        {"method": "a", "bsr": 0.6, "peak_f1": None},
        {"method": "b", "bsr": 0.4, "peak_f1": 0.9},
    ]
    assert fronts(rows, "peak_f1") == {"a": [(0.5, 0.2)], "b": [(0.4, 0.9)]}


def make_cut_clip(path: Path, cut_frame: int = 45, n: int = 90, fps: int = 30) -> Path:
    """A small clip with one hard cut at ``cut_frame`` (plus mild noise and a drifting patch)."""
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = 160, 120, "yuv420p"
        for i in range(n):
            img = np.empty((120, 160, 3), np.uint8)
            if i < cut_frame:
                img[:] = (30, 60, 120)
                img[40:80, 20 + i % 10 : 60 + i % 10] = 200
            else:
                img[:] = (200, 180, 40)
                img[10:50, 100:150] = 10
            img = np.clip(img.astype(int) + rng.integers(-4, 5, img.shape), 0, 255).astype(np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def test_scenedetect_finds_the_hard_cut_and_matches_the_library(tmp_path) -> None:
    import scenedetect

    clip = make_cut_clip(tmp_path / "cut.mp4")
    got = scenedetect_policies(clip, {"adaptive": [3.0], "content": [27.0, 250.0]})
    assert got[Policy("adaptive", 3.0)] == [pytest.approx(45 / 30)]
    assert got[Policy("content", 27.0)] == [pytest.approx(45 / 30)]
    assert got[Policy("content", 250.0)] == []  # above any possible score
    # one shared decode gives what the library's own detect() gives per detector
    ref = scenedetect.detect(str(clip), scenedetect.ContentDetector(threshold=27.0))
    assert [s[0].seconds for s in ref[1:]] == got[Policy("content", 27.0)]
    with pytest.raises(UserError, match="PySceneDetect cannot open"):
        scenedetect_policies(tmp_path / "missing.mp4", {"content": [27.0]})


def test_bench_rows_average_a_timer_over_its_phases() -> None:
    """Hand-computed: 10 s, every 4 s at phases 0 and 2 s, one event [1.5, 2.5], tol 0. Phase 0
    ticks at 4 and 8 (no hit: F1 0), phase 2 at 2 and 6 (one hit of two ticks: P 1/2, R 1,
    F1 2/3); the row is the mean, F1 1/3, SPCR 1/2, triggers 2."""
    from dino_explorer.companion.eval.annotations import parse_annotations
    from dino_explorer.companion.eval.metrics import build_reference, score
    from dino_explorer.companion.eval.report import rows

    ann = parse_annotations(
        {"phase1": [{"reviewer": "r", "start_s": 1.5, "end_s": 2.5, "category": "spatial"}]}, "ann", 10.0
    )
    ref = build_reference(ann, 0.0)
    pol = uniform_policies(10.0, [4.0], n_phases=2)
    (r,) = rows({p: score(t, ref, 10.0, tol=0.0) for p, t in pol.items()})
    assert r["peak_f1"] == pytest.approx(1 / 3) and r["spcr_p1"] == pytest.approx(0.5)
    assert r["n_triggers"] == 2 and r["n_phases"] == 2 and r["value"] == 4.0
    assert r["setting"] == "Δt=4 s, mean of 2 phases"
