"""Archive pieces without Ray: sources, region geometry, catalogue, page, resume and failure paths
of the per-video task (run in this process)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from dino_explorer.companion.archive import catalogue
from dino_explorer.companion.archive.evidence import changed_region, region_boxes
from dino_explorer.companion.archive.executor import SerialExecutor, build_executor
from dino_explorer.companion.archive.page import render
from dino_explorer.companion.archive.runner import run_archive
from dino_explorer.companion.archive.sources import find_jobs
from dino_explorer.companion.archive.task import ArchiveOptions, archive_config_hash, process_video, read_result
from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.region import RegionParams


def test_sources_folders_lists_and_unique_names(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    (a / "day1").mkdir(parents=True)
    b.mkdir()
    for p in (a / "day1" / "dive.mp4", a / "x.MKV", b / "dive.mp4", a / "notes.txt"):
        p.write_bytes(b"")
    lst = tmp_path / "more.txt"
    lst.write_text(f"# survey 2\n{b / 'dive.mp4'}\n\nmissing.mp4  # not there yet\n{a / 'x.MKV'}\n")
    jobs = find_jobs([a, lst])
    names = {j.name: j.path for j in jobs}
    # a/day1/dive.mp4 keeps its folder; b/dive.mp4 from the list is "dive"; x.MKV is listed twice (once kept)
    assert set(names) == {"day1__dive", "x", "dive", "missing"}
    assert names["missing"] == tmp_path / "missing.mp4"  # relative to the list file; reported by the task
    assert find_jobs([b, b / "dive.mp4"]) == find_jobs([b])
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "dive.mp4").write_bytes(b"")
    clash = [j.name for j in find_jobs([b, tmp_path / "c"])]
    assert len(set(clash)) == 2 and all(n.startswith("dive-") and len(n) == 13 for n in clash)
    with pytest.raises(UserError, match="no such file or folder"):
        find_jobs([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no video"):
        find_jobs([tmp_path / "empty"])


def test_region_boxes_follow_region_means_split() -> None:
    # a 7 x 10 patch grid on 3 x 4 regions: np.array_split gives rows 3,2,2 and cols 3,3,2,2
    p = RegionParams(rows=3, cols=4)
    boxes = region_boxes((7, 10), p, (70, 100))
    assert boxes[0] == (0, 0, 30, 30) and boxes[3] == (80, 0, 100, 30) and boxes[11] == (80, 50, 100, 70)
    # together they tile the frame exactly once
    cover = np.zeros((70, 100), int)
    for x0, y0, x1, y1 in boxes:
        cover[y0:y1, x0:x1] += 1
    assert (cover == 1).all()


def test_changed_region_is_the_region_that_changed() -> None:
    rng = np.random.default_rng(0)
    before = rng.normal(size=(6, 8, 5)).astype(np.float32)
    after = before.copy()
    after[2:4, 6:8] += 3.0  # patch rows 2-3, cols 6-7: region row 1, col 3 of 3 x 4
    r = changed_region(before, after, RegionParams(), (60, 80))
    assert (r.row, r.col) == (1, 3)
    assert (r.x0, r.y0, r.x1, r.y1) == (60, 20, 80, 40)
    whole = changed_region(None, after, RegionParams(), (60, 80))
    assert (whole.row, whole.x0, whole.y0, whole.x1, whole.y1) == (-1, 0, 0, 80, 60) and math.isnan(whole.change)


def _outcome(name: str, triggers: list[dict[str, object]]) -> dict[str, object]:
    return {
        "name": name,
        "video": f"/v/{name}.mp4",
        "status": "done",
        "warning": None,
        "duration_s": 12.0,
        "variant": "comp",
        "encoder": "lite",
        "motion": "dis",
        "detector": "region",
        "config_sha256": "c" * 64,
        "video_sha256": "v" * 64,
        "plot": "surprise.png",
        "triggers": triggers,
    }


def _trig(t: float, region: dict[str, int] | None) -> dict[str, object]:
    return {
        "index": int(t * 10),
        "t_s": t,
        "score": 5.0,
        "raw": 6.0,
        "threshold": 2.5,
        "thumbnail": f"thumbs/t{t}.jpg",
        "clip": f"clips/t{t}.mp4",
        "region": region,
    }


def test_catalogue_rows_csv_and_parquet_agree(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    region = {"row": 1, "col": 2, "x0": 10, "y0": 20, "x1": 30, "y1": 40}
    outs = [
        _outcome("a", [_trig(3.5, region), _trig(7.25, None)]),
        _outcome("b", []),
        {"name": "c", "video": "/v/c.mp4", "status": "error", "error": "video /v/c.mp4: no such file"},
    ]
    table = catalogue.rows(outs)
    assert [(r["video"], r["trigger"], r["t_s"]) for r in table] == [("a", 0, 3.5), ("a", 1, 7.25), ("c", None, None)]
    assert table[0]["thumbnail"] == "videos/a/thumbs/t3.5.jpg" and table[0]["region_x1"] == 30
    assert table[1]["region_row"] is None and table[2]["error"] == "video /v/c.mp4: no such file"
    catalogue.write_csv(tmp_path / "c.csv", table)
    catalogue.write_parquet(tmp_path / "c.parquet", table)
    with (tmp_path / "c.csv").open() as fh:
        got = list(csv.DictReader(fh))
    assert tuple(got[0]) == catalogue.NAMES and got[1]["t_s"] == "7.25" and got[2]["status"] == "error"
    back = pq.read_table(tmp_path / "c.parquet").to_pylist()
    assert back == table
    assert not list(tmp_path.glob(".*.tmp"))


def test_page_has_one_figure_per_trigger_and_escapes_names() -> None:
    region = {"row": 0, "col": 0, "x0": 0, "y0": 0, "x1": 4, "y1": 4}
    page = render(
        [
            _outcome("<b>", [_trig(1.0, region), _trig(2.0, None)]),
            {"name": "bad", "video": "/v/bad.mp4", "status": "error", "error": "<script>x</script>"},
        ]
    )
    assert page.count('<figure class="trigger"') == 2 and 'data-triggers="2"' in page
    assert "<b>" not in page and 'id="v-&lt;b&gt;"' in page
    assert "<script>x</script>" not in page and "&lt;script&gt;x&lt;/script&gt;" in page
    assert "http://" not in page and "https://" not in page  # nothing from the network


def test_config_hash_follows_what_replay_reads() -> None:
    base = config_from_dict({})
    h = archive_config_hash(base)
    assert archive_config_hash(config_from_dict({"extractor": {"alpha": 3.0}})) != h
    assert archive_config_hash(config_from_dict({"surprise": {"detector": "paper"}})) != h
    assert archive_config_hash(base, ArchiveOptions(variant="direct")) != h
    # the daemon's own sections leave a replay unchanged
    assert archive_config_hash(config_from_dict({"mavlink": {"system_id": 7}})) == h


def test_unreadable_video_is_an_error_outcome_not_a_raise(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    [job] = find_jobs([bad])
    out = process_video(job, tmp_path / "out", config_from_dict({}), ArchiveOptions())
    assert out["status"] == "error" and "cannot be opened as a video" in out["error"]
    assert not (tmp_path / "out" / "videos" / "bad").exists()
    assert not list((tmp_path / "out" / "videos").glob(".tmp-*"))  # its attempt folder is gone


def test_serial_archive_resumes_and_reports(tmp_path: Path, scene_change_video: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "cut.mp4").symlink_to(scene_change_video)
    (src / "broken.mkv").write_bytes(b"garbage" * 50)
    cfg = config_from_dict({"extractor": {"warmup": 30}, "predictor": {"hidden": 16}})
    first = run_archive([src], tmp_path / "out", cfg, SerialExecutor(), progress=False)
    assert sorted((o["name"], o["status"]) for o in first.outcomes) == [("broken", "error"), ("cut", "done")]
    cut = next(o for o in first.outcomes if o["name"] == "cut")
    assert any(7.9 <= t["t_s"] <= 8.4 for t in cut["triggers"])  # the cut at 8.0 s (test_core_replay)
    published = tmp_path / "out" / "videos" / "cut"
    stamp = (published / "result.json").stat().st_mtime_ns
    again = run_archive([src], tmp_path / "out", cfg, SerialExecutor(), progress=False)
    assert {o["name"]: o["status"] for o in again.outcomes} == {"broken": "error", "cut": "skipped"}
    assert (published / "result.json").stat().st_mtime_ns == stamp
    assert read_result(published) == {k: v for k, v in cut.items() if k != "status"}
    doc = json.loads((tmp_path / "out" / "archive.json").read_text())
    assert [v["status"] for v in doc["videos"]] == ["error", "skipped"]


def test_build_executor_checks_its_arguments() -> None:
    assert build_executor("serial").name == "serial"
    with pytest.raises(UserError, match="valid are serial, ray"):
        build_executor("dask")
    with pytest.raises(UserError, match="--ray needs the ray executor"):
        build_executor("serial", "127.0.0.1:6379")
