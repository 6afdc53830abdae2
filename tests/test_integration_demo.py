"""End to end on loopback: simulated vehicle + the real daemon + the ground station.

One CAMERA_IMAGE_CAPTURED (image_index 0) is dropped on purpose in the vehicle's router; the
ground station must notice the gap and get it back, so that it ends with every trigger. The BSR it
measures from the video frames it received (RTP uplink + clips) must agree within 1 percentage
point with the replay BSR of the same dive: ``run_replay`` (same configuration) on what the daemon
captured (recorded losslessly by :class:`sim.capture_tap.CaptureTap`), scored with the eval metric. The predictor is kept small so the daemon keeps real time on two
shared cores; the telemetry cue is off because replay has no telemetry.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.eval.metrics import bandwidth
from companion.replay import run_replay
from sim.demo import summarise, table
from sim.loopback import LoopbackConfig, run_loopback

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
    cfg = LoopbackConfig(out_dir=tmp_path / "demo", seed=SEED, minutes=50 / 60, scenario=scn, width=160,
                         height=96, daemon=DAEMON, drop_image_indices=(0,), port_base=47700, record_capture=True,
                         progress=False)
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
    assert len(g.clips) == len(g.triggers)
    # BSR counted from received frames vs the replay of the same dive
    fc = g.frames
    assert fc is not None and fc.bsr is not None and fc.unaligned_clips == 0
    assert fc.produced == pytest.approx(round(res.duration_s * 30), rel=0.03)
    # replay what the daemon captured (recorded losslessly at the daemon's frame times)
    assert res.captured is not None
    rep = run_replay(res.captured, tmp_path / "replay", res.daemon_config, progress=False)
    replay_trig = [t.t_s - res.dive_offset_s for t in rep.triggers["comp"]]
    replay_bsr = bandwidth(res.duration_s, replay_trig).bsr
    live_trig = sorted(t.t_s - res.dive_offset_s for t in g.triggers)
    print(f"live triggers (dive clock) {[round(t, 2) for t in live_trig]}; replay {[round(t, 2) for t in replay_trig]}")
    print(f"BSR measured {fc.bsr:.4f}, replay {replay_bsr:.4f}, daemon ledger {res.daemon_ledger}")
    assert fc.bsr == pytest.approx(replay_bsr, abs=0.01)
