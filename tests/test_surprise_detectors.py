"""The detector registry: names, the stages each detector builds, shared stages stepped once."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.engine import Engine
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.detectors.registry import DETECTORS, availability, configured, parse_names


def _frames(n: int = 16, seed: int = 4) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    scene = rng.integers(0, 255, (90, 400, 3), dtype=np.uint8)
    return [np.ascontiguousarray(scene[:, 6 * k : 6 * k + 160]) for k in range(n)]


def _cfg(**surprise: object):
    return config_from_dict({"predictor": {"hidden": 8}, "extractor": {"warmup": 3}, "surprise": surprise}, env={})


def test_registry_names_every_detector_and_rejects_unknown_names() -> None:
    assert set(DETECTORS) == {"region", "pooled", "paper", "naive", "direct"}
    assert availability() == {name: None for name in DETECTORS}
    assert parse_names(" naive, direct,naive ,") == ("naive", "direct")
    assert parse_names("") == ()
    with pytest.raises(UserError) as err:
        parse_names("naive,sharp")
    assert str(err.value) == "--baselines: unknown detector 'sharp'; valid: region, pooled, paper, naive, direct"
    assert [configured(_cfg(detector=d)) for d in ("region", "pooled", "paper")] == [
        "region",
        "pooled",
        "paper",
    ]


def test_the_default_engine_builds_no_gru() -> None:
    eng = Engine.from_config(_cfg())
    assert eng.detector.name == "region" and eng.baselines == {}
    assert eng.raw_names == {"region", "region_slow"}
    assert eng.stages is not None and eng.stages.comp_predictor is None
    r = [eng.step(f, k / 10.0) for k, f in enumerate(_frames(4))][-1]
    assert math.isnan(r.raw.comp) and math.isnan(r.raw.naive) and math.isfinite(r.raw.region)
    assert set(r.timings) == {"encoder", "motion", "detector_region", "extractor"}


def test_pooled_and_the_paper_baseline_share_one_compensated_gru() -> None:
    """Online SGD makes a GRU stepped twice per frame give other errors: equal S_comp with and
    without the second reader means the stage ran once."""
    alone = Engine.from_config(_cfg(detector="paper"))
    both = Engine.from_config(_cfg(detector="pooled"), baselines=("paper",))
    a = [alone.step(f, k / 10.0) for k, f in enumerate(_frames())]
    b = [both.step(f, k / 10.0) for k, f in enumerate(_frames())]
    assert [r.raw.comp for r in b] == [r.raw.comp for r in a]
    assert [r.baselines["paper"] for r in b] == [r.score for r in a] == [r.raw.comp for r in a]
    assert len({round(r.raw.comp, 6) for r in a[1:]}) > 5  # the errors vary step to step
    assert [r.score for r in b] != [r.score for r in a]  # pooled: the same S_t over its expectation


def test_direct_baseline_in_paper_mode_is_the_hybrid_score_of_consecutive_latents() -> None:
    eng = Engine.from_config(_cfg(detector="paper"), baselines=("direct",))
    rs = [eng.step(f, k / 10.0) for k, f in enumerate(_frames(6))]
    lam = eng.stages.cfg.predictor.lam if eng.stages else 0.5
    for prev, cur in itertools.pairwise(rs):
        z, zp = cur.z.astype(np.float64), prev.z.astype(np.float64)
        expected = float(np.sum((z - zp) ** 2)) + lam * (1 - float(z @ zp) / (np.linalg.norm(z) * np.linalg.norm(zp)))
        assert cur.s_direct == pytest.approx(expected, rel=1e-9) and cur.raw.direct == cur.s_direct
    assert rs[0].s_direct == 0.0  # no history: defined as 0


def test_each_baseline_has_its_own_extractor() -> None:
    cfg = _cfg()
    eng = Engine.from_config(cfg, baselines=("paper", "direct"))
    assert eng.detectors["paper"].extractor == cfg.extractor  # raw S_t: the paper's tau_min, R
    assert eng.detector.extractor.tau_min == cfg.surprise.excess.floor  # a ratio: the excess floor
    assert eng.detectors["direct"].extractor == eng.detector.extractor  # follows the configured mode


def test_each_detector_family_is_its_own_table_with_the_loaders_checks() -> None:
    from dino_explorer.companion.surprise.excess import ExcessParams
    from dino_explorer.companion.surprise.region import RegionParams

    cfg = config_from_dict({"surprise": {"excess": {"ridge": 4.0}, "region": {"rows": 2}}}, "x.toml", env={})
    assert cfg.surprise.excess == ExcessParams(ridge=4.0) and cfg.surprise.region == RegionParams(rows=2)
    env = {"DINO_EXPLORER_SURPRISE_EXCESS_FLOOR": "3.5"}
    assert config_from_dict({}, "x.toml", env=env).surprise.excess.floor == 3.5
    with pytest.raises(UserError) as err:
        config_from_dict({"surprise": {"excess": {"memory_s": 0.5}}}, "x.toml", env={})
    assert str(err.value) == "x.toml [surprise].excess.memory_s = 0.5 is out of range [1.0, 86400.0]"
    with pytest.raises(UserError, match=r"unknown key 'score'; valid keys: memory_s, cruise_s, clip, ridge"):
        config_from_dict({"surprise": {"excess": {"score": "pooled"}}}, "x.toml", env={})  # set by the detector
    with pytest.raises(UserError, match=r"unknown key 'lam'"):
        config_from_dict({"surprise": {"region": {"lam": 1.0}}}, "x.toml", env={})  # that is [predictor] lam


def test_a_key_no_detector_of_the_run_reads_is_one_warning_line(caplog: pytest.LogCaptureFixture) -> None:
    cfg = config_from_dict(
        {"predictor": {"hidden": 8}, "extractor": {"tau_min": 0.01, "alpha": 2.0}, "surprise": {"region": {"top": 2}}},
        "dive.toml",
        env={},
    )
    with caplog.at_level("WARNING", logger="dino_explorer.companion.surprise.detectors.registry"):
        Engine.from_config(cfg)  # the region detector: no GRU, a ratio's floor
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "dive.toml: [predictor] hidden is set but no detector of this run reads it (region)",
        "dive.toml: [extractor] tau_min is set but no detector of this run reads it (region)",
    ]
    caplog.clear()
    with caplog.at_level("WARNING", logger="dino_explorer.companion.surprise.detectors.registry"):
        Engine.from_config(cfg, baselines=("paper",))  # the paper baseline reads both
    assert caplog.records == []
