"""Benchmark: discovery, replay cache keyed by video + config, pooled and per-video outputs."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.config import Config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eval.report import markdown_table, operating_points, pct
from dino_explorer.companion.eval.score_videos import BenchConfig, config_hash, find_videos, run
from dino_explorer.companion.replay import SIGNAL_COLUMNS, write_signals

RATE = 10.0


def _video(path: Path, seconds: float, fps: int = 30) -> Path:
    with av.open(str(path), "w") as c:
        s = c.add_stream("mpeg4", rate=fps)
        s.width, s.height, s.pix_fmt = 32, 32, "yuv420p"
        for i in range(int(seconds * fps)):
            img = np.full((32, 32, 3), (i * 3) % 256, np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


class FakeReplay:
    """Stands in for run_replay: writes the replay's files with spikes at chosen times."""

    def __init__(self, spikes: dict[str, dict[str, list[float]]]) -> None:
        self.spikes = spikes
        self.calls: list[str] = []

    def __call__(
        self, video: Path, out_dir: Path, config: Config, progress: bool = True, baselines: tuple[str, ...] = ()
    ) -> None:
        self.calls.append(video.stem)
        n = int(round(60 * RATE))
        t = np.arange(n) / RATE
        arr = np.zeros((n, len(SIGNAL_COLUMNS)))
        arr[:, 0], arr[:, 1] = t, np.arange(n) * 3
        for col in ("s_comp", "s_naive", "s_direct"):
            x = np.full(n, 0.01)  # flat: sigma 0, tau = 0.01, no peak except the spikes
            for ts in self.spikes[video.stem][col]:
                x[int(ts * RATE)] += 1.0
            arr[:, SIGNAL_COLUMNS.index(col)] = x
            arr[:, SIGNAL_COLUMNS.index(col.replace("s_", "raw_"))] = x  # the prediction errors
        out_dir.mkdir(parents=True, exist_ok=True)
        write_signals(out_dir / "signals.csv", arr)
        z = np.ones((n, 4))
        z[300:, 1] = -1.0
        np.save(out_dir / "latents.npy", z)
        (out_dir / "triggers.json").write_text(json.dumps({"rate_hz": RATE, "variants": {}}))


def _dataset(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    (data / "dive2").mkdir(parents=True)
    _video(data / "one.mp4", 60)
    (data / "one.annotations.json").write_text(
        json.dumps(
            {
                "phase1": [{"reviewer": r, "start_s": 29, "end_s": 31, "category": "spatial"} for r in "ab"],
                "maneuvers": [{"start_s": 40, "end_s": 45, "kind": "yaw"}],
            }
        )
    )
    _video(data / "dive2" / "dive.mp4", 60)  # the simulator's layout
    (data / "dive2" / "annotations.json").write_text(
        json.dumps({"phase1": [{"reviewer": "a", "start_s": 49, "end_s": 52, "category": "behavior"}]})
    )
    _video(data / "orphan.mp4", 1)  # no annotations: skipped
    return data


SPIKES = {
    "one": {"s_comp": [30.0], "s_naive": [30.0, 42.0], "s_direct": [30.0, 42.0, 55.0]},
    "dive": {"s_comp": [50.0], "s_naive": [50.0], "s_direct": [35.0]},
}


@pytest.mark.slow  # replays two clips: 3.1 s on the 2-core box (load 2.3)
def test_bench_pooled_per_video_and_cache(tmp_path) -> None:
    data = _dataset(tmp_path)
    assert [(i.name, i.annotations.name) for i in find_videos(data)] == [
        ("one", "one.annotations.json"),
        ("dive2_dive", "annotations.json"),
    ]
    fake = FakeReplay(SPIKES)
    cfg = Config()
    # the fake replay writes the pooled errors only (its raw_region columns are zeros)
    cfg = replace(cfg, extractor=replace(cfg.extractor, warmup=20), surprise=replace(cfg.surprise, detector="pooled"))
    bench = BenchConfig(
        data, tmp_path / "out", cfg, alphas=(2.5,), periods=(10.0, 30.0), scenedetect=False, progress=False, replay=fake
    )
    doc = run(bench)
    assert sorted(fake.calls) == ["dive", "one"]
    pooled = {(r["method"], r["value"]): r for r in doc["pooled"]}
    comp, naive, direct = pooled[("comp", 2.5)], pooled[("naive", 2.5)], pooled[("direct", 2.5)]
    # comp: 30 hits [29,31], 50 hits [49,52] -> everything 100 %
    assert (comp["n_triggers"], comp["spcr_p1"], comp["tcr_p1"], comp["peak_f1"]) == (2, 1.0, 1.0, 1.0)
    # naive: 42 is a false alarm during the yaw maneuver [40,45]
    assert (naive["n_false"], naive["n_false_maneuver"], naive["tcr_p1"]) == (1, 1, pytest.approx(2 / 3))
    # direct: 42 and 55 false in 'one', 35 false in 'dive'; events hit 1 of 2
    assert (direct["n_false"], direct["spcr_p1"]) == (3, 0.5)
    # BSR: 'one' comp: window [27,33] = 181 frames + base frames outside (60 - 7) -> 234 of 1800
    per_one = {(r["method"], r["value"]): r for r in doc["per_video"]["one"]}
    assert per_one[("comp", 2.5)]["n_tx"] == 181 + 53
    assert comp["n_raw"] == 3600 and comp["bsr"] == pytest.approx(1 - (234 + 234) / 3600)
    # uniform Δt=30 in 60 s -> one trigger at 30: same BSR as comp, chosen as its budget match
    ops = operating_points(doc["pooled"], 2.5)
    assert [(r["method"], r["value"]) for r in ops] == [
        ("comp", 2.5),
        ("naive", 2.5),
        ("direct", 2.5),
        ("uniform", 30.0),
    ]
    cons = doc["consensus"]
    assert cons["fpsr"] == 1.0 and cons["fpsr_maneuver"] == 1.0 and cons["n_false_naive"] == 1
    out = tmp_path / "out"
    for name in ("results.json", "table.md", "table.json", "pareto.png"):
        assert (out / name).stat().st_size > 0
    md = (out / "table.md").read_text()
    assert "| S_comp (DINO-Explorer) | α=2.5 | 87.0 | 100.0 | 100.0 | 100.0 |" in md
    assert json.loads((out / "table.json").read_text())["operating_points"][0]["bsr"] == pytest.approx(1 - 468 / 3600)
    # second run: cache hit, no replay; a config change replays again
    run(bench)
    assert len(fake.calls) == 2
    cfg2 = replace(cfg, analysis=replace(cfg.analysis, rate_hz=5.0))
    assert config_hash(cfg2) != config_hash(cfg)
    run(replace(bench, config=cfg2))
    assert len(fake.calls) == 4


def test_bench_errors(tmp_path) -> None:
    with pytest.raises(UserError, match="is not a directory"):
        find_videos(tmp_path / "nope")
    (tmp_path / "x.mp4").write_bytes(b"")
    with pytest.raises(UserError, match="no video in"):
        find_videos(tmp_path)


def test_table_formatting() -> None:
    rows = [
        {
            "method": "comp",
            "label": "S_comp",
            "setting": "α=2.5",
            "value": 2.5,
            "bsr": 0.4823,
            "peak_f1": 0.6224,
            "spcr_p1": None,
            "tcr_p1": 0.118,
            "ler": 0.7081,
            "n_triggers": 7,
        }
    ]
    assert markdown_table(rows).splitlines()[2] == "| S_comp | α=2.5 | 48.2 | 62.2 | n/a | 11.8 | 70.8 | 7 |"
    assert pct(1.0) == "100.0" and pct(None) == "n/a"
