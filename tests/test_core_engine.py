"""Engine wiring of the detectors: the configured one, and the baselines a caller names."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.engine import Engine
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.replay import run_replay
from dino_explorer.companion.surprise.predictor_stage import naive_wanted


def _frames(n: int = 24, seed: int = 3) -> list[np.ndarray]:
    """A textured scene panning right, with a cut half-way (different texture)."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 255, (90, 400, 3), dtype=np.uint8)
    b = rng.integers(0, 255, (90, 400, 3), dtype=np.uint8)
    return [np.ascontiguousarray((a if k < n // 2 else b)[:, 4 * k : 4 * k + 160]) for k in range(n)]


def _run(
    predictor: dict, naive_default: bool = True, raw: list | None = None
) -> tuple[list[float], list[float], Engine]:
    cfg = config_from_dict({"predictor": {"hidden": 16, **predictor}, "extractor": {"warmup": 5}}, env={})
    comp, naive = [], []
    eng = Engine.from_config(cfg, baselines=("naive", "direct") if naive_default else ("direct",))
    for k, f in enumerate(_frames()):
        r = eng.step(f, k / 10.0)
        comp.append(r.s_comp)
        naive.append(r.s_naive)
        if raw is not None:
            raw.append(r.raw)
    return comp, naive, eng


@pytest.mark.parametrize("mode", ["window", "stream"])
def test_naive_on_runs_the_baseline(mode):
    raw: list = []
    _, naive, eng = _run({"mode": mode, "naive": "on"}, raw=raw)
    assert "naive" in eng.baselines
    assert all(math.isfinite(v) for v in naive)
    # the naive error peaks at the cut (frame 12: the texture changes), as the Direct Δz does
    raw_naive = [r.naive for r in raw]
    assert int(np.argmax(raw_naive)) == 12 == int(np.argmax([r.direct for r in raw]))


def test_naive_off_leaves_the_compensated_signal_unchanged():
    c_on, _, _ = _run({"naive": "on"})
    c_off, n_off, eng = _run({"naive": "off"})
    assert "naive" not in eng.baselines
    assert c_off == c_on
    assert all(math.isnan(v) for v in n_off)


@pytest.mark.parametrize(
    "value,default,expected", [("auto", True, True), ("auto", False, False), ("on", False, True), ("off", True, False)]
)
def test_naive_auto_follows_the_caller(value, default, expected):
    assert naive_wanted(config_from_dict({"predictor": {"naive": value}}, env={}), default) is expected


def test_naive_rejects_unknown_values():
    with pytest.raises(
        UserError, match=r"\[predictor\]\.naive = 'maybe' is not valid; choose one of 'auto', 'on', 'off'"
    ):
        config_from_dict({"predictor": {"naive": "maybe"}}, env={})


@pytest.mark.slow  # a whole replay (test_core_replay keeps one in the quick loop)
def test_replay_without_naive_has_no_naive_triggers(scene_change_video, tmp_path):
    cfg = config_from_dict({"predictor": {"hidden": 16, "naive": "off"}, "extractor": {"warmup": 30}}, env={})
    res = run_replay(scene_change_video, tmp_path / "o", cfg, progress=False, baselines=("naive", "direct"))
    assert set(res.triggers) == {"comp", "direct"}
    payload = json.loads((tmp_path / "o" / "triggers.json").read_text())
    assert set(payload["variants"]) == {"comp", "direct"}
    with (tmp_path / "o" / "signals.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert all(r["s_naive"] == "nan" for r in rows)
    assert any(float(r["s_comp"]) > 0 for r in rows)


@pytest.mark.parametrize("surprise,runs", [({}, False), ({"detector": "pooled"}, True), ({"detector": "paper"}, True)])
def test_compensated_gru_is_skipped_only_where_no_trigger_reads_it(surprise, runs):
    """The daemon's engine (no baselines) steps the compensated GRU only in paper mode or with
    the pooled score, and the region score only with the region score; its signals and triggers are
    those of a replay's engine that runs every stage (baselines paper and region)."""
    cfg = config_from_dict({"predictor": {"hidden": 16}, "extractor": {"warmup": 5}, "surprise": surprise}, env={})
    out = {}
    for always in (True, False):
        eng = Engine.from_config(cfg, baselines=("paper", "region") if always else ())
        assert ("comp" in eng.raw_names) is (always or runs)
        assert ("region" in eng.raw_names) is (always or not runs)
        rs = [eng.step(f, k / 10.0) for k, f in enumerate(_frames())]
        out[always] = rs
    ref, daemon = out[True], out[False]
    assert all(math.isfinite(r.raw.comp) for r in ref[1:])
    assert all(math.isfinite(r.raw.comp) for r in daemon[1:]) is runs
    assert all(math.isfinite(r.raw.region) for r in daemon) is not runs
    assert [r.s_comp for r in daemon] == pytest.approx([r.s_comp for r in ref], rel=1e-9)
    assert [[t.index for t in r.triggers] for r in daemon] == [[t.index for t in r.triggers] for r in ref]
    assert any(r.triggers for r in ref)  # the cut at frame 12 fires
