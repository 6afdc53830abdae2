"""Where in the image a trigger's change was (dino_explorer/companion/surprise/where.py), and its event-log field."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dino_explorer.companion.eventlog import EventLog, EventRecord, parse_line
from dino_explorer.companion.surprise.region import RegionParams, RegionSurprise
from dino_explorer.companion.surprise.where import Where, region_boxes, split_bounds, where_of


def test_split_bounds_cut_as_array_split() -> None:
    assert split_bounds(10, 3) == [(0, 4), (4, 7), (7, 10)]  # sizes 4, 3, 3
    assert split_bounds(2, 4) == [(0, 1), (1, 2)]  # fewer items than parts: one each
    for n, k in ((9, 3), (16, 4), (7, 5), (37, 4)):
        chunks = np.array_split(np.arange(n), k)
        assert split_bounds(n, k) == [(int(c[0]), int(c[-1]) + 1) for c in chunks]


def test_region_boxes_by_hand() -> None:
    boxes = region_boxes(6, 8, 3, 4)  # 2 x 2 patches per region
    assert len(boxes) == 12
    assert boxes[0] == (0.0, 0.0, 0.25, pytest.approx(1 / 3))
    assert boxes[5] == (0.25, pytest.approx(1 / 3), 0.5, pytest.approx(2 / 3))  # row 1, col 1
    assert boxes[11] == (0.75, pytest.approx(2 / 3), 1.0, 1.0)


def test_the_changed_region_is_found_and_boxed() -> None:
    """A grid that changes only in patches rows 3-5, cols 8-11 (region row 1, col 2 of 3 x 4 on
    9 x 16): after a calm history that region is the strongest, and its box covers those patches."""
    rng = np.random.default_rng(1)
    params = RegionParams(rows=3, cols=4, top=2, scale_s=5.0, slow_s=0.0)
    rs = RegionSurprise(5.0, params)
    base = rng.normal(size=(9, 16, 8))
    for _ in range(20):
        rs.push(base + 0.01 * rng.normal(size=base.shape))
    changed = base + 0.01 * rng.normal(size=base.shape)
    changed[3:6, 8:12] += 3.0
    rs.push(changed)
    fast, slow = rs.last_ratios()
    assert slow is None and fast is not None and fast.shape == (12,)
    w = where_of((fast, slow), (9, 16), 3, 4, 2)
    assert w is not None and w.scale == "fast"
    assert w.regions[0] == 1 * 4 + 2
    assert w.boxes[0] == pytest.approx((0.5, 1 / 3, 0.75, 2 / 3))
    assert w.ratios[0] > 10 * w.ratios[1]  # the others only carry the noise


def test_where_of_picks_the_larger_scale_and_orders_by_ratio() -> None:
    fast = np.array([1.0, 2.0, 1.0, 1.0])
    slow = np.array([0.5, 0.5, 9.0, 3.0])  # top-2 mean 6 > fast's 1.5
    w = where_of((fast, slow), (2, 2), 2, 2, 2)
    assert w is not None
    assert (w.scale, w.regions, w.ratios) == ("slow", (2, 3), (9.0, 3.0))
    assert w.boxes == ((0.0, 0.5, 0.5, 1.0), (0.5, 0.5, 1.0, 1.0))
    assert where_of((None, None), (2, 2), 2, 2, 2) is None
    assert where_of((np.array([np.nan] * 4), None), (2, 2), 2, 2, 2) is None
    with pytest.raises(ValueError, match="region ratios"):
        where_of((np.ones(5), None), (2, 2), 2, 2, 2)


def test_where_round_trips_and_hostile_dicts_are_refused() -> None:
    w = Where(3, 4, "fast", (6, 1), (5.25, 2.0), ((0.5, 1 / 3, 0.75, 2 / 3), (0.25, 0.0, 0.5, 1 / 3)))
    back = Where.from_dict(json.loads(json.dumps(w.to_dict())))
    assert back.regions == w.regions and back.ratios == w.ratios
    assert back.boxes[0] == pytest.approx(w.boxes[0], abs=1e-4)
    good = w.to_dict()
    bad = [
        [],
        {**good, "grid": [0, 4]},
        {**good, "grid": [True, 4]},
        {**good, "scale": "medium"},
        {**good, "regions": [12, 1]},
        {**good, "regions": [6]},
        {**good, "ratios": [float("nan"), 1.0]},
        {**good, "ratios": [-1.0, 1.0]},
        {**good, "boxes": [[0.5, 0.1, 0.4, 0.2], [0.0, 0.0, 1.0, 1.0]]},
        {**good, "boxes": [[0.0, 0.0, 2.0, 1.0], [0.0, 0.0, 1.0, 1.0]]},
        {**good, "boxes": [[0, 0, 1], [0.0, 0.0, 1.0, 1.0]]},
    ]
    for d in bad:
        with pytest.raises(ValueError, match="where"):
            Where.from_dict(d)


def _rec(seq: int, **kw) -> EventRecord:
    base = dict(
        seq=seq,
        t_s=1.0,
        time_boot_ms=1000,
        time_utc_us=1,
        score=0.5,
        raw=0.6,
        threshold=0.25,
        sample_index=5,
        confirmed_t_s=1.2,
    )
    base.update(kw)
    return EventRecord(**base)


def test_event_log_keeps_where_and_reads_old_and_damaged_lines(tmp_path: Path) -> None:
    w = Where(2, 2, "slow", (3,), (4.0,), ((0.5, 0.5, 1.0, 1.0),))
    with EventLog(tmp_path / "e.jsonl") as log:
        log.append(_rec(0, where=w))
        log.append(_rec(1))
    lines = (tmp_path / "e.jsonl").read_text().splitlines()
    on_disk = json.loads(lines[0])["where"]
    assert on_disk == {
        "grid": [2, 2],
        "scale": "slow",
        "regions": [3],
        "ratios": [4.0],
        "boxes": [[0.5, 0.5, 1.0, 1.0]],
    }
    with EventLog(tmp_path / "e.jsonl") as log:
        got = list(log.iter_records())
    assert got[0].where == w and got[1].where is None
    # a line from before the field existed, and one whose where is damaged: both events stand
    old = json.loads(lines[1])
    del old["where"]
    rec = parse_line(json.dumps(old).encode())
    assert isinstance(rec, EventRecord) and rec.where is None and rec.seq == 1
    hostile = json.loads(lines[0])
    hostile["where"]["boxes"] = [[0, 0, 1e308, "x"]]
    rec = parse_line(json.dumps(hostile).encode())
    assert isinstance(rec, EventRecord) and rec.where is None and rec.seq == 0
