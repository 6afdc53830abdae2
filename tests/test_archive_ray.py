"""The archive on a real local Ray runtime (``RayExecutor()``: ``ray.init(address="local")``):
results equal serial replay, resume, a killed worker, corrupt files, and the bench as Ray tasks."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest

pytest.importorskip("ray")

from dino_explorer.companion.archive.executor import RayExecutor, SerialExecutor
from dino_explorer.companion.archive.runner import run_archive
from dino_explorer.companion.eval.score_videos import BenchConfig, run
from tests.archive_support import WorkerKiller, assert_equal_to_serial, config, make_dives, serial_replays

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]


@pytest.fixture(scope="module")
def dives(tmp_path_factory) -> tuple[Path, dict[str, Path]]:
    root = tmp_path_factory.mktemp("dives")
    videos = make_dives(root)
    return root, serial_replays(videos, tmp_path_factory.mktemp("serial"))


@pytest.fixture(scope="module")
def local_ray():
    ex = RayExecutor(num_cpus=2, max_retries=3)
    yield ex
    ex.close()


@pytest.fixture(scope="module")
def archived(dives, local_ray, tmp_path_factory):
    out = tmp_path_factory.mktemp("archive")
    return out, run_archive([dives[0]], out, config(), local_ray, progress=False)


def test_archive_equals_serial_replay_and_reports_corrupt_files(dives, archived) -> None:
    _root, serial = dives
    out, summary = archived
    status = {o["name"]: o["status"] for o in summary.outcomes}
    assert status == {"cutA": "done", "cutB": "done", "sim__dive": "done", "broken": "error", "truncated": "error"}
    errors = {o["name"]: o["error"] for o in summary.outcomes if o["status"] == "error"}
    assert "cannot be opened as a video" in errors["broken"] and "truncated.mp4" in errors["truncated"]
    n = assert_equal_to_serial(out, serial)
    assert n >= 2  # each cut clip triggers: the page and the catalogue have something to show
    with (out / "catalogue.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == n + 2  # one row per trigger, one per failed video
    assert sorted(r["video"] for r in rows if r["status"] == "error") == ["broken", "truncated"]
    assert not list((out / "videos").glob(".*"))  # no attempt folder left behind


def test_resume_skips_finished_videos(dives, archived, local_ray) -> None:
    out, _ = archived
    stamps = {p: p.stat().st_mtime_ns for p in (out / "videos").glob("*/result.json")}
    again = run_archive([dives[0]], out, config(), local_ray, progress=False)
    assert {o["name"]: o["status"] for o in again.outcomes if o["status"] != "error"} == dict.fromkeys(
        ("cutA", "cutB", "sim__dive"), "skipped"
    )
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing rewritten
    # a changed configuration is a different result: replayed again, in place
    changed = replace(config(), extractor=replace(config().extractor, alpha=3.0))
    third = run_archive([dives[0] / "cutA.mp4"], out, changed, local_ray, progress=False)
    assert [o["status"] for o in third.outcomes] == ["done"]


def test_killed_worker_is_retried_and_nothing_is_lost_or_doubled(dives, local_ray, tmp_path) -> None:
    root, serial = dives
    killer = WorkerKiller(tmp_path, set(serial))
    killer.start()
    try:
        summary = run_archive([root], tmp_path, config(), local_ray, progress=False)
    finally:
        killer.stop()
    assert killer.killed is not None, "no worker was killed"
    victim = killer.killed[0].removeprefix(".tmp-").rsplit("-", 1)[0]
    assert {o["name"]: o["status"] for o in summary.outcomes}[victim] == "done"
    n = assert_equal_to_serial(tmp_path, serial)
    assert sorted(p.name for p in (tmp_path / "videos").iterdir()) == sorted(serial)  # once each, no leftovers
    doc = json.loads((tmp_path / "archive.json").read_text())
    assert sum(len(v.get("triggers", [])) for v in doc["videos"]) == n


def _annotated(root: Path, dst: Path) -> Path:
    """The bench's layout: NAME.mp4 + NAME.annotations.json (one reviewer's interval at the cut)."""
    dst.mkdir()
    for name, cut_s in (("cutA", 3.33), ("cutB", 2.8)):
        (dst / f"{name}.mp4").symlink_to(root / f"{name}.mp4")
        ann = {"phase1": [{"reviewer": "r1", "start_s": cut_s - 0.2, "end_s": cut_s + 0.5, "category": "spatial"}]}
        (dst / f"{name}.annotations.json").write_text(json.dumps(ann))
    return dst


def test_bench_on_ray_equals_bench_in_process(dives, local_ray, tmp_path) -> None:
    data = _annotated(dives[0], tmp_path / "data")
    base = BenchConfig(data, tmp_path / "serial", config(), scenedetect=False, progress=False)
    serial = run(replace(base, executor=SerialExecutor()))
    on_ray = run(replace(base, out_dir=tmp_path / "ray", executor=local_ray))
    assert on_ray == serial
    assert len(serial["videos"]) == 2 and serial["pooled"]
    # both replayed (neither read the other's cache)
    assert len(list((tmp_path / "ray" / "cache").iterdir())) == len(list((tmp_path / "serial" / "cache").iterdir()))
