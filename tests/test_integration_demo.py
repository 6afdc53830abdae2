"""End to end on loopback: simulated vehicle + the real daemon + the ground station.

One CAMERA_IMAGE_CAPTURED (image_index 0) is dropped on purpose in the vehicle's router; the
ground station must notice the gap and get it back, so that it ends with every trigger. The BSR it
measures from the video frames it received (RTP uplink + clips) must agree within 1 percentage
point with the replay BSR of the same dive: ``run_replay`` (same configuration) on what the daemon
captured (recorded losslessly by :class:`dino_explorer.sim.capture_tap.CaptureTap`), scored with the eval
metric over the captured footage's duration (within 2 points over the dive's nominal duration). The
predictor is kept small so the daemon keeps real time on two shared cores; the telemetry cue is off
because replay has no telemetry.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from dino_explorer.companion.eval.metrics import bandwidth
from dino_explorer.companion.replay import run_replay
from dino_explorer.companion.video import iter_frames
from dino_explorer.ground.station import analysis_span
from dino_explorer.sim.demo import summarise, table
from dino_explorer.sim.loopback import LoopbackConfig, run_loopback

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

SCENARIO = """
[dive]
calm_s = 12.0
tail_s = 6.0
[events]
rate_per_min = 5.0
min_gap_s = 4.0
[events.weights]
habitat = 1.0
object = 0.3
animal = 0.3
plume = 1.0
light = 1.0
fish_turn = 0.3
[maneuvers]
rate_per_min = 2.0
"""
SEED = 4  # two events; the untrained GRU (it learns online from zero) triggers in the second

DAEMON = {
    "predictor": {"hidden": 32, "layers": 1, "window": 16, "lr": 0.01},
    "models": {"flow_width": 160},
    "extractor": {"warmup": 100},
    "mavlink": {"telemetry": False},
    "camera": {"queue_size": 256},  # analysis does not skip (record_capture): absorb stalls
}


def test_vehicle_daemon_ground_end_to_end(tmp_path: Path) -> None:
    scn = tmp_path / "scenario.toml"
    scn.write_text(SCENARIO)
    cfg = LoopbackConfig(
        out_dir=tmp_path / "demo",
        seed=SEED,
        minutes=50 / 60,
        scenario=scn,
        width=160,
        height=96,
        daemon=DAEMON,
        drop_image_indices=(0,),
        port_base=47700,
        record_capture=True,
        progress=False,
    )
    res = run_loopback(cfg)
    g = res.ground
    print(table(summarise(res)))
    # every trigger arrived, the dropped one by request
    assert res.vehicle.dropped_image_indices == [0]
    assert len(g.triggers) >= 1
    assert [t.index for t in g.triggers] == list(range(len(g.triggers)))
    assert g.missing == () and g.lost == ()
    assert 0 in g.recovered
    assert all(t.file_url.startswith("http://127.0.0.1:") for t in g.triggers)
    # a clip is written once its window has passed; for a trigger within 3 s of the end of the
    # dive that happens only at the daemon's shutdown, when its clip server stops too
    due = [t for t in g.triggers if t.t_s - res.dive_offset_s + 3.0 < res.duration_s - 1.0]
    names = {p.name for p in g.clips}
    assert all(t.file_url.rsplit("/", 1)[-1] in names for t in due)
    # BSR counted from received frames vs the replay of what the daemon captured (recorded
    # losslessly at the daemon's frame times by the capture tap), scored with the eval metric
    fc = g.frames
    assert fc is not None and fc.bsr is not None and fc.unaligned_clips == 0
    assert res.captured is not None
    rep = run_replay(res.captured, tmp_path / "replay", res.daemon_config, progress=False)
    times = [t for _i, t, _rgb in iter_frames(res.captured)]
    span = analysis_span(times)  # the daemon clock's span of the capture (see dino_explorer.ground.station)
    captured_s = span[1] - span[0] + 1 / 30
    replay_trig = [t.t_s for t in rep.triggers["comp"]]
    replay_bsr = bandwidth(captured_s, replay_trig).bsr
    live_trig = sorted(t.t_s for t in g.triggers)
    dive_bsr = bandwidth(res.duration_s, [t - res.dive_offset_s for t in replay_trig]).bsr
    print(f"live triggers {[round(t, 2) for t in live_trig]}; replay {[round(t, 2) for t in replay_trig]}")
    print(
        f"BSR measured {fc.bsr:.4f} ({fc.received} of {fc.produced}); replay {replay_bsr:.4f} over the "
        f"captured {captured_s:.2f} s; over the dive's {res.duration_s:.0f} s {dive_bsr:.4f}; "
        f"daemon ledger {res.daemon_ledger}"
    )
    # the live run is the run the replay repeats: same triggers (time_boot_ms has ms resolution)
    assert live_trig == pytest.approx(replay_trig, abs=2e-3)
    assert fc.produced == pytest.approx(round(captured_s * 30), abs=3)
    assert fc.bsr == pytest.approx(replay_bsr, abs=0.01)
    # the capture's clock runs ~1 s short of the dive (its first second arrives in one burst after
    # OpenCV's stream probing), which moves the dive-level BSR by about (1 - BSR) * 2 %
    assert fc.bsr == pytest.approx(dive_bsr, abs=0.02)
