"""Chunked archive replays: the overlap arithmetic, the chunk plan, seeking, and (on a real local
Ray runtime) a chunked long dive equal to its single-pass replay, a too-short overlap caught at
the seams where the window arithmetic says, resume per chunk and a chunk whose worker is killed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.archive.chunk_task import ChunkJob, chunks_dir, plan_video, process_chunk
from dino_explorer.companion.archive.chunks import ChunkSpec, detector_memory, plan_chunks
from dino_explorer.companion.archive.executor import SerialExecutor
from dino_explorer.companion.archive.runner import run_archive
from dino_explorer.companion.archive.sources import VideoJob
from dino_explorer.companion.archive.task import ArchiveOptions, archive_config_hash
from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.video import analysis_samples, frame_pts, iter_analysis_frames, iter_analysis_frames_from
from tests.archive_support import CLI, WorkerKiller
from tests.conftest import textured

# short windows so that a 60 s dive is four chunks with a 3.5 s overlap: region median 3 s (30
# steps), slow lag 0.5 s (5), hence exact from local step max(30, 5 + 30 - 1) = 34, overlap 35
SMALL = {
    "extractor": {"warmup": 20, "window_sec": 3.0},
    "surprise": {"region": {"scale_s": 3.0, "slow_s": 0.5}, "excess": {"memory_s": 2.0, "cruise_s": 3.0, "warmup": 10}},
}
SMALL_TOML = """[extractor]
warmup = 20
window_sec = 3.0
[surprise.region]
scale_s = 3.0
slow_s = 0.5
[surprise.excess]
memory_s = 2.0
cruise_s = 3.0
warmup = 10
"""
CHUNK_MIN = 0.25  # 150 samples at 10 Hz


def test_default_overlap_is_the_region_windows() -> None:
    # 30 s median at 10 Hz = 300 steps, slow lag 2 s = 20: exact from 20 + 300 - 1 = 319, plus the seam sample
    m = detector_memory(config_from_dict({}))
    assert (m.exact_steps, m.overlap_steps, m.overlap_s) == (319, 320, 32.0)
    assert detector_memory(config_from_dict({"surprise": {"region": {"slow_s": 0.0}}})).exact_steps == 300
    assert detector_memory(config_from_dict({"analysis": {"rate_hz": 5.0}})).exact_steps == 150 + 10 - 1
    assert detector_memory(config_from_dict(SMALL)).overlap_steps == 35


@pytest.mark.parametrize(
    ("cfg", "says"),
    [
        ({"surprise": {"detector": "paper"}}, 'detector = "paper" steps a GRU'),
        ({"surprise": {"detector": "pooled"}}, 'detector = "pooled" steps a GRU'),
        ({"predictor": {"naive": "on"}}, "naive GRU"),
        ({"surprise": {"onset": {"ref_s": 10.0}}}, "[surprise.onset]"),
    ],
)
def test_unbounded_state_is_refused_in_one_line(cfg: dict, says: str, tmp_path: Path) -> None:
    with pytest.raises(UserError) as err:
        detector_memory(config_from_dict(cfg))
    assert says in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(UserError, match="cannot split videos into chunks"):  # before any video is looked at
        run_archive(
            [tmp_path / "absent"],
            tmp_path / "out",
            config_from_dict(cfg),
            SerialExecutor(),
            ArchiveOptions(chunk_minutes=1.0),
        )
    assert not (tmp_path / "out").exists()


def test_cli_refuses_chunks_for_the_paper_detector_before_ray(tmp_path: Path, capsys) -> None:
    from dino_explorer.companion.cli import main

    cfg = tmp_path / "paper.toml"
    cfg.write_text('[surprise]\ndetector = "paper"\n')
    argv = ["archive", str(tmp_path), "--out", str(tmp_path / "out"), "--config", str(cfg), "--chunk-minutes", "5"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(
        'cannot split videos into chunks: [surprise] detector = "paper" steps a GRU whose state '
        'carries the whole video; chunking needs the "region" detector'
    )
    assert "\n" not in err and not (tmp_path / "out").exists()


def test_chunk_options_are_checked_and_not_part_of_the_result_key() -> None:
    with pytest.raises(UserError, match="chunk-minutes"):
        ArchiveOptions(chunk_minutes=0.0)
    with pytest.raises(UserError, match="chunk-overlap"):
        ArchiveOptions(chunk_minutes=1.0, chunk_overlap_s=float("nan"))
    cfg = config_from_dict({})
    assert archive_config_hash(cfg, ArchiveOptions(chunk_minutes=5.0, chunk_overlap_s=40.0)) == archive_config_hash(cfg)


def test_plan_chunks_by_hand() -> None:
    frames = list(range(0, 3000, 3))  # 1000 samples: a 30 FPS file at 10 Hz
    specs = plan_chunks(frames, 10.0, 30.0, 5.0)  # 300-sample chunks, 50 samples of overlap
    # bounds 0, 300, 600, 900; the last piece (100 < 150) joins the third chunk
    assert specs == [
        ChunkSpec(0, 0, 0, 300, 0, 0, 900),
        ChunkSpec(1, 250, 300, 600, 750, 900, 1800),
        ChunkSpec(2, 550, 600, 1000, 1650, 1800, None),
    ]
    assert [s.end - s.own for s in plan_chunks(frames, 10.0, 25.0, 0.0)] == [250] * 4
    assert plan_chunks(frames, 10.0, 1000.0, 32.0) == [ChunkSpec(0, 0, 0, 1000, 0, 0, None)]
    with pytest.raises(UserError, match="overlap"):
        plan_chunks(frames, 10.0, 30.0, -1.0)


def _gop_clip(path: Path, n: int = 120) -> Path:
    """A 30 FPS clip with a keyframe every 12 frames and B-frames, so that seeking lands on a
    keyframe before the wanted frame and the decoder reorders."""
    tex = textured(3, 96, 160 + n, (0.4, 0.7, 0.9))
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 160, 96, "yuv420p"
        s.options = {"preset": "fast", "g": "12", "bf": "2", "crf": "20"}
        for i in range(n):
            frame = np.ascontiguousarray(tex[:, i : i + 160])
            for pkt in s.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def test_seeking_decode_gives_the_whole_pass_frames(tmp_path: Path) -> None:
    clip = _gop_clip(tmp_path / "gop.mp4")
    whole = list(iter_analysis_frames(clip, 10.0))
    pts, tb = frame_pts(clip)
    assert len(pts) == 120
    assert analysis_samples(pts, tb, 10.0) == [(i, t) for i, t, _ in whole]
    for k in (1, 13, 25, len(whole) - 1):  # after a keyframe, between two, the last sample
        stop = whole[k + 3][0] if k + 3 < len(whole) else None
        got = list(iter_analysis_frames_from(clip, 10.0, pts, whole[k][0], stop))
        assert [(i, t) for i, t, _ in got] == [(i, t) for i, t, _ in whole[k : k + 3]]
        for (_i, _t, a), (_j, _u, b) in zip(got, whole[k:], strict=False):
            np.testing.assert_array_equal(a, b)


# --- on a real local Ray runtime ---------------------------------------------------------------


@pytest.fixture(scope="module")
def dive(tmp_path_factory) -> tuple[Path, Path]:
    """A 60 s simulator dive (128 x 72, 10 FPS) and its single-pass replay, made as
    ``dino-explorer replay`` makes it with one BLAS thread (as in a 1-CPU Ray task)."""
    from dino_explorer.sim.world import World

    root = tmp_path_factory.mktemp("long")
    world = World(seed=5, minutes=1.0, width=128, height=72, fps=10.0)
    world.write(root / "src", progress=False)
    world.close()
    (root / "small.toml").write_text(SMALL_TOML)
    ref = root / "single"
    cmd = [sys.executable, "-c", CLI, "replay", str(root / "src" / "dive.mp4"), "--out", str(ref)]
    cmd += ["--config", str(root / "small.toml"), "--no-progress"]
    subprocess.run(cmd, env=os.environ | {"OMP_NUM_THREADS": "1"}, check=True, timeout=300, capture_output=True)
    return root / "src", ref


@pytest.fixture(scope="module")
def local_ray():
    pytest.importorskip("ray")
    from dino_explorer.companion.archive.executor import RayExecutor

    ex = RayExecutor(num_cpus=2, max_retries=3)
    yield ex
    ex.close()


def _signals(folder: Path) -> np.ndarray:
    return np.genfromtxt(folder / "signals.csv", delimiter=",", names=True)


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_chunked_archive_equals_the_single_pass_and_resumes(dive, local_ray, tmp_path: Path) -> None:
    src, ref = dive
    cfg = config_from_dict(SMALL)
    s = run_archive([src], tmp_path, cfg, local_ray, ArchiveOptions(chunk_minutes=CHUNK_MIN), progress=False)
    (o,) = s.outcomes
    assert o["status"] == "done", o.get("error")
    assert o["chunks"]["spans"] == [[0, 150], [150, 300], [300, 450], [450, 600]]
    assert o["chunks"]["overlap_s"] == 3.5 and o["chunks"]["seam_rel_diff"] == [0.0, 0.0, 0.0]
    assert o["chunks"]["replayed"] == [True] * 4 and o["warning"] is None
    got = tmp_path / "videos" / "dive"
    # every file the replay writes is the single pass's, byte for byte
    for name in ("signals.csv", "latents.npy", "regions.npy"):
        assert (got / name).read_bytes() == (ref / name).read_bytes(), name
    want = json.loads((ref / "triggers.json").read_text())
    assert json.loads((got / "triggers.json").read_text()) == want
    indices = [t["index"] for t in want["variants"]["comp"]["triggers"]]
    assert indices and [t["index"] for t in o["triggers"]] == indices
    assert not chunks_dir(tmp_path).exists()  # merged: the chunk folders are gone
    stamp = (got / "result.json").stat().st_mtime_ns
    again = run_archive([src], tmp_path, cfg, local_ray, ArchiveOptions(chunk_minutes=CHUNK_MIN), progress=False)
    assert [x["status"] for x in again.outcomes] == ["skipped"]
    assert (got / "result.json").stat().st_mtime_ns == stamp


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_too_short_overlap_differs_where_the_windows_say(dive, local_ray, tmp_path: Path) -> None:
    src, ref = dive
    options = ArchiveOptions(chunk_minutes=CHUNK_MIN, chunk_overlap_s=2.0)  # 20 steps, 15 short of 35
    (o,) = run_archive([src], tmp_path, config_from_dict(SMALL), local_ray, options, progress=False).outcomes
    assert o["status"] == "done", o.get("error")
    assert "3 chunk seam(s) not exact, the first at sample 150" in o["warning"]
    assert all(d > 0 for d in o["chunks"]["seam_rel_diff"])
    a, b = _signals(ref), _signals(tmp_path / "videos" / "dive")
    # a chunk's first own sample is its local step 20: the one-step median holds real errors
    # from step 30, the slow one from 5 + 30 - 1 = 34; after that they never differ. Before, they
    # may (a median of a window holding a few wrong entries can still be the right one, so not
    # every such sample differs), and the first own sample of every chunk does
    seams = {150, 300, 450}
    fast = {own + j for own in seams for j in range(30 - 20)}
    slow = {own + j for own in seams for j in range(34 - 20)}
    for column, window in (("raw_region", fast), ("raw_region_slow", slow)):
        differ = set(np.flatnonzero(a[column] != b[column]).tolist())
        assert seams <= differ <= window, (column, sorted(differ - window), sorted(seams - differ))
    np.testing.assert_array_equal(a["a_tx"], b["a_tx"])  # the flow is one step deep: exact


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_published_chunk_is_kept_and_a_killed_chunk_is_redone(dive, local_ray, tmp_path: Path) -> None:
    src, ref = dive
    cfg = config_from_dict(SMALL)
    options = ArchiveOptions(chunk_minutes=CHUNK_MIN)
    job = VideoJob("dive", src / "dive.mp4")
    plan = plan_video(job, tmp_path, cfg, options, 3.5)
    specs = [ChunkSpec(**c) for c in plan["chunks"]]
    first = process_chunk(ChunkJob(job, specs[0], plan["video_sha256"], 3.5), tmp_path, cfg, options)
    assert first == {"status": "chunk", "k": 0, "replayed": True}  # an earlier run that stopped here
    killer = WorkerKiller(tmp_path, {specs[2].key}, pattern="chunks/*/.tmp-*/attempt.json")
    killer.start()
    try:
        (o,) = run_archive([src], tmp_path, cfg, local_ray, options, progress=False).outcomes
    finally:
        killer.stop()
    assert killer.killed is not None and killer.killed[0].startswith(f".tmp-{specs[2].key}-")
    assert o["status"] == "done", o.get("error")
    assert o["chunks"]["replayed"] == [False, True, True, True]
    assert (tmp_path / "videos" / "dive" / "signals.csv").read_bytes() == (ref / "signals.csv").read_bytes()
    assert not list(tmp_path.glob("**/.tmp-*")) and not chunks_dir(tmp_path).exists()
