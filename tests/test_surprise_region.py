"""Region score (dino_explorer/companion/surprise/region.py) against hand-computed values and the paper's
hybrid score."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dino_explorer.companion.surprise.excess import ExcessParams, ExcessScorer, excess_series
from dino_explorer.companion.surprise.region import (
    RegionParams,
    RegionSurprise,
    hybrid_rows,
    region_means,
    region_score,
)
from dino_explorer.companion.surprise.score import surprise


def test_region_means_split_the_grid_evenly() -> None:
    g = np.arange(6 * 8, dtype=np.float64).reshape(6, 8, 1)  # value = 8 * row + col
    m = region_means(g, 3, 4)
    # region (0, 0) = rows 0-1, cols 0-1: (0 + 1 + 8 + 9) / 4
    assert m.shape == (12, 1)
    assert m[0, 0] == pytest.approx(4.5)
    assert m[11, 0] == pytest.approx((38 + 39 + 46 + 47) / 4)
    # a 9 x 16 lite grid: 3 x 4 patches per region
    assert region_means(np.ones((9, 16, 5)), 3, 4).shape == (12, 5)
    # a grid smaller than the region grid: one region per patch along that axis
    assert region_means(np.ones((2, 3, 4)), 3, 4).shape == (6, 4)


def test_hybrid_rows_is_the_papers_score_per_row() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 7)), rng.normal(size=(5, 7))
    b[2] = 0.0  # cos of a zero vector counts as 0, as in surprise()
    want = [surprise(a[i], b[i], 0.5) for i in range(5)]
    assert hybrid_rows(a, b, 0.5) == pytest.approx(want)


def test_region_score_is_mean_of_top_ratios() -> None:
    err = np.array([1.0, 8.0, 3.0, 6.0])
    scale = np.array([1.0, 2.0, 1.0, 1.0])  # ratios 1, 4, 3, 6
    assert region_score(err, scale, 2) == pytest.approx(5.0)
    assert region_score(err, scale, 4) == pytest.approx(3.5)
    assert region_score(np.array([1.0]), np.array([0.0]), 1) == pytest.approx(1e12)  # scale floored


def test_localized_change_scores_high_where_pooled_change_does_not() -> None:
    """An object in one region: the region score jumps; the pooled Δz barely moves."""
    rng = np.random.default_rng(1)
    rs = RegionSurprise(10.0, RegionParams(slow_s=0.0))
    base = rng.normal(size=(9, 16, 8))
    fast = []
    pooled = []
    prev = None
    for t in range(60):
        g = base + 0.05 * rng.normal(size=base.shape)
        if t == 50:
            g[:3, :4] += 1.0  # one region of twelve changes
        fast.append(rs.push(g)[0])
        z = g.mean(axis=(0, 1))
        pooled.append(0.0 if prev is None else surprise(z, prev))
        prev = z
    assert fast[0] == 0.0
    quiet = np.median(fast[5:50])
    assert fast[50] > 10 * quiet
    # the same change is far weaker pooled: relative jump of the pooled score is smaller
    assert pooled[50] / np.median(pooled[5:50]) < fast[50] / quiet


def test_slow_scale_compares_against_the_grid_slow_s_back() -> None:
    rs = RegionSurprise(10.0, RegionParams(rows=1, cols=1, top=1, slow_s=0.3, scale_s=100.0))
    assert rs.slow_lag == 3
    grids = [np.full((2, 2, 2), v) for v in (1.0, 2.0, 3.0, 4.0, 5.0)]
    out = [rs.push(g) for g in grids]
    assert [o[1] for o in out[:3]] == [0.0, 0.0, 0.0]  # no grid 3 steps back yet
    # step 3: 4 vs 1 -> hybrid = 2 * 3² + 0 (same direction); its own median so far is itself -> 1
    assert out[3][1] == pytest.approx(1.0)
    # step 4: 5 vs 2 -> 18 as well; median of [18, 18] -> 1
    assert out[4][1] == pytest.approx(1.0)
    # the one-step change: 2 * 1² each step, ratio 1 against its median
    assert [o[0] for o in out[1:]] == pytest.approx([1.0] * 4)


def test_non_finite_grid_is_refused() -> None:
    rs = RegionSurprise(10.0)
    g = np.ones((9, 16, 4))
    g[0, 0, 0] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        rs.push(g)


@pytest.mark.parametrize(
    "kw", [dict(rows=0), dict(top=13), dict(scale_s=0.0), dict(slow_s=-1.0), dict(slow_s=math.inf)]
)
def test_bad_params_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        RegionParams(**kw)  # type: ignore[arg-type]


def test_region_excess_takes_the_larger_of_the_two_scales_and_matches_the_batch_form() -> None:
    rng = np.random.default_rng(2)
    n = 400
    fast = np.exp(rng.normal(size=n) * 0.2)
    slow = np.exp(rng.normal(size=n) * 0.2)
    fast[300] *= 20.0  # a fast onset
    slow[350] *= 20.0  # a slow change
    affine = np.zeros((n, 6))
    comp_raw = np.full(n, 5.0)  # ignored with score = "region"
    p = ExcessParams()
    batch = excess_series({"comp": comp_raw, "direct": comp_raw, "region": fast, "region_slow": slow}, affine, 10.0, p)
    sc = ExcessScorer(10.0, p)
    stream = [sc.push(affine[i], np.zeros(0), 5.0, math.nan, 5.0, (fast[i], slow[i]))[0] for i in range(n)]
    assert batch["comp"] == pytest.approx(stream)
    assert batch["comp"][300] > 10 and batch["comp"][350] > 10
    assert np.median(batch["comp"][100:290]) < 2.0
    # the compensated variant's own S_t column does not matter in region mode
    other = excess_series(
        {"comp": comp_raw * 7, "direct": comp_raw, "region": fast, "region_slow": slow}, affine, 10.0, p
    )
    assert other["comp"] == pytest.approx(batch["comp"])
    with pytest.raises(ValueError, match="region score columns"):
        excess_series({"comp": comp_raw, "direct": comp_raw}, affine, 10.0, p)


def test_config_bounds_of_the_region_keys_are_one_line_errors() -> None:
    from dino_explorer.companion.config import config_from_dict
    from dino_explorer.companion.errors import UserError

    cfg = config_from_dict({"surprise": {"region": {"rows": 2, "cols": 2, "top": 4}}}, env={})
    assert (cfg.surprise.region.rows, cfg.surprise.region.top) == (2, 4)
    with pytest.raises(UserError, match="region_top = 5 is more than the 2 x 2 regions"):
        config_from_dict({"surprise": {"region": {"rows": 2, "cols": 2, "top": 5}}}, env={})
    with pytest.raises(UserError, match=r"\[surprise\]\.region\.slow_s = -1.0 is out of range"):
        config_from_dict({"surprise": {"region": {"slow_s": -1.0}}}, env={})
    with pytest.raises(UserError, match="detector"):
        config_from_dict({"surprise": {"detector": "patch"}}, env={})
