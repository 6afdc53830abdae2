"""The daemon and the project's ground station through the real ArduSub SITL autopilot.

ArduSub (ArduPilot's firmware for the SITL board, ``../shared/ardusub`` or
``$DINO_EXPLORER_ARDUSUB``; skipped when absent) runs as a subprocess: the daemon on its SERIAL1
(TCP 5762 + 10 N), :class:`dino_explorer.ground.station.GroundStation` on SERIAL0 (TCP 5760 + 10 N). Every message
between them is routed by the autopilot's own MAVLink routing. One run (module fixture, ~50 s)
feeds the tests below:

- a 30 s video with a scene change every 4 s: triggers (STATUSTEXT, CAMERA_IMAGE_CAPTURED) and
  SURPRISE reach the ground station from 1/192;
- the ground station drops the first copy of ``image_index`` 1 on purpose: it must notice the gap
  and get it back with MAV_CMD_REQUEST_MESSAGE, routed by the autopilot both ways;
- the daemon asks the autopilot for ATTITUDE (it streams nothing unasked); the cue the analysis
  worker receives must be the autopilot's rates interpolated at the frame time and scaled, as
  computed here from the ATTITUDE messages themselves;
- the autopilot is stopped 12 s into the video and started again 4 s later (longer than the
  daemon's 3 s link timeout): the daemon's link must go down and come back, its stream requests
  must be answered again by the new autopilot process (ATTITUDE flows again; without a new
  request it would not), and at the end the ground station must hold every trigger of the
  daemon's event log, those announced while the autopilot was down included.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dino_explorer.sim.ardusub import ArduSub, find_binary
from tests.daemon_support import daemon_config, make_video
from tests.waiting import pace, wait_until

BINARY, WHY = find_binary()
pytestmark = [pytest.mark.integration, pytest.mark.timeout(240), pytest.mark.skipif(BINARY is None, reason=WHY)]

VIDEO_S = 30.0
FPS = 15
RESTART_AT_S = 12.0  # camera time of the autopilot's restart
DOWN_S = 4.0
DROP_INDEX = 1
SITL_HOME = (-35.363, 149.165)  # ArduPilot's default SITL home
SCENARIO = """
[dive]
calm_s = 8.0
tail_s = 3.0
[events]
rate_per_min = 8.0
min_gap_s = 4.0
[maneuvers]
rate_per_min = 0.0
"""
MAX_GAP_S = 1.0  # AttitudeBuffer: no ATTITUDE within 1 s of the frame -> zero cue


@dataclass
class Run:
    daemon: Any
    ground: Any
    result: Any
    sitl: ArduSub
    restart_t: float  # daemon clock when the autopilot was stopped
    back_t: float  # daemon clock when it listened again
    states: list[tuple[float, str]] = field(default_factory=list)
    attitude: list[tuple[float, int, int, float, float, float]] = field(default_factory=list)
    acks: list[tuple[float, int, int, int, int]] = field(default_factory=list)  # t, src sys/comp, cmd, result
    cues: list[tuple[float, np.ndarray, int, int]] = field(default_factory=list)  # t, cue, ATTITUDE seen before/after
    dropped: list[int] = field(default_factory=list)
    ground_jsonl: Path = Path()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.ground.station import GroundConfig, GroundStation

    tmp = tmp_path_factory.mktemp("ardusub")
    video = make_video(tmp / "dive.mp4", seconds=VIDEO_S, fps=FPS, size=(96, 64), change_every_s=4.0)
    sitl = ArduSub(BINARY, tmp / "sitl")  # type: ignore[arg-type]
    sitl.start()
    dropped: list[int] = []

    class DroppingGround(GroundStation):
        """The project's ground station, losing the first copy of one trigger on purpose."""

        def handle(self, msg: Any, now: float) -> None:
            if msg.get_type() == "CAMERA_IMAGE_CAPTURED" and int(msg.image_index) == DROP_INDEX and not dropped:
                dropped.append(DROP_INDEX)
                return
            super().handle(msg, now)

    jsonl = tmp / "ground.jsonl"
    ground = DroppingGround(
        GroundConfig(
            mavlink_url=f"tcp:127.0.0.1:{sitl.gcs_port}",
            jsonl_path=jsonl,
            window_s=None,
            max_tries=8,
            retry_s=1.0,
            view=False,
        )
    )
    cfg = daemon_config(
        tmp,
        video,
        camera={"realtime": True},
        # no online SGD: the zero-initialised GRU then predicts z_t = z_{t-1}, so every scene change
        # triggers whatever the machine's load (an adapting GRU learns the rhythm of the changes)
        predictor={"adapt": False},
        extractor={"window_sec": 3.0},  # shorter than the 4 s between changes: each spike stands alone
        surprise={"detector": "paper"},  # the paper's extractor on the raw S_t (refractory 1 s, not 5 s)
        mavlink={
            "enabled": True,
            "connection": f"tcp:127.0.0.1:{sitl.companion_port}",
            "wait_vehicle_s": 20.0,
            "attitude_hz": 10.0,
            "position_hz": 2.0,
            "servo_hz": 0.0,
        },
        clips={"enabled": False},
    )
    daemon = Daemon(cfg)
    rec = Run(daemon, ground, None, sitl, math.nan, math.nan, dropped=dropped, ground_jsonl=jsonl)
    worker = daemon.services.worker
    real_cue = worker.telemetry

    def cue(t_s: float) -> Any:
        before = len(rec.attitude)
        values = real_cue(t_s)
        rec.cues.append((t_s, np.array(values, np.float64), before, len(rec.attitude)))
        return values

    worker.telemetry = cue  # the analysis thread calls it at each step
    stop_ground, stop_daemon, done = threading.Event(), threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def guarded(fn: Any) -> Any:
        def body() -> None:
            try:
                fn()
            except BaseException as exc:
                errors.append(exc)

        return body

    ground.start()
    g_thread = threading.Thread(target=guarded(lambda: ground.run(stop_ground)), name="ardusub-ground")
    d_thread = threading.Thread(target=guarded(lambda: daemon.run(stop_daemon)), name="ardusub-daemon")
    g_thread.start()
    d_thread.start()

    def sample_states() -> None:
        hooked = False
        while not done.is_set():
            link = daemon.services.vehicle.link
            if link is not None:
                if not hooked:
                    link.on(
                        "ATTITUDE",
                        lambda m, t: rec.attitude.append(
                            (t, m.get_srcSystem(), m.get_srcComponent(), m.rollspeed, m.pitchspeed, m.yawspeed)
                        ),
                    )
                    link.on(
                        "COMMAND_ACK",
                        lambda m, t: rec.acks.append((t, m.get_srcSystem(), m.get_srcComponent(), m.command, m.result)),
                    )
                    hooked = True
                if not rec.states or rec.states[-1][1] != link.state:
                    rec.states.append((daemon.clock(), link.state))
            pace(0.05)  # the link's state is sampled at 20 Hz: a down or up lasts seconds

    s_thread = threading.Thread(target=sample_states, name="ardusub-states")
    s_thread.start()
    try:
        wait_until(
            lambda: errors or (daemon.frames and daemon.services.vehicle.link.link_up),
            60.0,
            "the daemon's first frame on the autopilot's link",
        )
        assert not errors, f"daemon did not start on the autopilot: {errors}"
        # the restart at RESTART_AT_S of camera time: the frames read from the file, over FPS
        camera = daemon.services.camera
        wait_until(lambda: errors or camera.captured >= RESTART_AT_S * FPS, RESTART_AT_S + 60.0, "the restart's frame")
        rec.restart_t = daemon.clock()
        sitl.restart(down_s=DOWN_S)
        rec.back_t = daemon.clock()
        d_thread.join(VIDEO_S + 60.0)  # the daemon stops at the end of the video
        assert not d_thread.is_alive(), "daemon did not finish its video"
        ground.settle(20.0)  # ask for whatever is still missing (the daemon has stopped: nothing more comes)
    finally:
        stop_daemon.set()
        d_thread.join(20.0)
        stop_ground.set()
        g_thread.join(20.0)
        done.set()
        s_thread.join(5.0)
        rec.result = ground.result()
        ground.close()
        sitl.stop()
    if errors:
        raise errors[0]
    return rec


def _daemon_ids(r: Run) -> set[tuple[int, int]]:
    """The daemon's (system, component) pairs: its own and its MAVLink camera component's."""
    m = r.daemon.cfg.mavlink
    return {(1, m.component_id), (1, getattr(m, "camera_component_id", 0) or m.component_id)}


def _ground_messages(r: Run, mtype: str) -> list[dict[str, Any]]:
    out = []
    for line in r.ground_jsonl.read_text().splitlines():
        d = json.loads(line)
        if d.get("mavpackettype") == mtype:
            out.append(d)
    return out


def test_triggers_and_surprise_routed_by_the_autopilot(run: Run) -> None:
    n = run.daemon.services.events.count
    assert n >= 5, f"only {n} triggers in the daemon's event log"
    caps = _ground_messages(run, "CAMERA_IMAGE_CAPTURED")
    assert caps and all(tuple(c["_src"]) in _daemon_ids(run) for c in caps)  # system id taken from the autopilot
    texts = [d["text"] for d in _ground_messages(run, "STATUSTEXT") if tuple(d["_src"]) == (1, 192)]
    assert sum(t.startswith("DINO trigger #") for t in texts) >= n - 2  # a few fell into the outage
    surprise = [d for d in _ground_messages(run, "NAMED_VALUE_FLOAT") if d["name"] == "SURPRISE"]
    assert len(surprise) > 50 and all(tuple(d["_src"]) == (1, 192) for d in surprise)
    vehicle_hb = [d for d in _ground_messages(run, "HEARTBEAT") if tuple(d["_src"]) == (1, 1)]
    assert vehicle_hb and all(d["type"] == 12 and d["autopilot"] == 3 for d in vehicle_hb)  # submarine, ArduPilot


def test_dropped_trigger_recovered_through_the_autopilot(run: Run) -> None:
    assert run.dropped == [DROP_INDEX]
    assert DROP_INDEX in run.result.recovered
    requests = [
        d for d in _ground_messages(run, "GROUND") if d.get("event") == "request" and d["image_index"] == DROP_INDEX
    ]
    assert requests, "the ground station never asked for the dropped index"
    acks = [
        d for d in _ground_messages(run, "COMMAND_ACK") if d["command"] == 512 and tuple(d["_src"]) in _daemon_ids(run)
    ]
    assert any(a["result"] == 0 for a in acks)  # MAV_RESULT_ACCEPTED from the daemon, via the autopilot
    rec = run.daemon.services.events.get(DROP_INDEX)
    again = [c for c in _ground_messages(run, "CAMERA_IMAGE_CAPTURED") if c["image_index"] == DROP_INDEX]
    assert again and again[-1]["time_boot_ms"] == rec.time_boot_ms


def test_no_trigger_lost_across_the_autopilot_restart(run: Run) -> None:
    n = run.daemon.services.events.count
    got = sorted(t.index for t in run.result.triggers)
    assert got == list(range(n)), f"ground has {got}, the daemon announced 0..{n - 1}"
    assert not run.result.missing and not run.result.lost
    # announced while the autopilot was down: the sends went nowhere, so the ground station can
    # only hold them because it asked for them (image_index gap / CAMERA_CAPTURE_STATUS count)
    down = [k for k in range(n) if run.restart_t + 0.2 <= run.daemon.services.events.get(k).confirmed_t_s <= run.back_t]
    assert down, "no trigger fell into the outage: the restart did not test recovery"
    assert set(down) <= set(run.result.recovered), f"announced in the outage {down}, recovered {run.result.recovered}"


def test_link_down_and_up_and_streams_requested_again(run: Run) -> None:
    states = run.states
    lost = [t for t, s in states if s in ("lost", "closed") and t >= run.restart_t]
    assert lost, f"the daemon's link never went down: {states}"
    up_again = [t for t, s in states if s == "up" and t > lost[0]]
    assert up_again, f"the daemon's link never came back: {states}"
    # SET_MESSAGE_INTERVAL (511) answered by the new autopilot process, and ATTITUDE flowing again:
    # ArduSub streams nothing unasked and forgets stream requests when it restarts.
    acks = [a for a in run.acks if a[3] == 511 and a[0] >= run.back_t and a[1:3] == (1, 1)]
    assert acks and all(a[4] == 0 for a in acks)
    after = [a for a in run.attitude if a[0] > up_again[0]]
    assert len(after) >= 20, f"{len(after)} ATTITUDE after the restart"


def test_autopilot_attitude_fused_into_the_cue(run: Run) -> None:
    """Each cue the analysis worker got = the autopilot's body rates received so far, interpolated
    at the frame time (held at the newest sample) and scaled by 1/pi, computed here from the
    ATTITUDE messages this test saw on the daemon's link."""
    att = run.attitude
    assert len(att) > 100 and all(a[1:3] == (1, 1) for a in att)
    assert run.daemon.services.engine.telemetry_dims == 3
    checked = 0
    for t, values, before, after in run.cues:
        # the daemon's buffer held what this test had seen by then, give or take the sample in
        # flight (this test's hook runs just after the daemon's own)
        candidates = []
        for n in range(before, after + 2):
            times = np.array([a[0] for a in att[:n]])
            if len(times) < 2 or t < times[0]:
                break  # before this test's first samples: nothing to compare with
            if np.min(np.abs(times - t)) > MAX_GAP_S:
                candidates.append(np.zeros(3))  # no sample near the frame (the outage): zeros
                continue
            rates = np.array([a[3:6] for a in att[:n]])
            candidates.append(np.clip(np.array([np.interp(t, times, rates[:, k]) for k in range(3)]) / math.pi, -1, 1))
        if not candidates:
            continue
        assert any(np.allclose(values, c, rtol=1e-5, atol=1e-12) for c in candidates), (t, values, candidates)
        checked += bool(np.any(values))
    assert checked > 0.5 * len(run.cues), f"{checked} of {len(run.cues)} cues came with autopilot attitude"
    assert max(np.abs(v).max() for _t, v, _b, _a in run.cues) > 0  # the autopilot's (noisy) rates, not zeros


def test_trigger_pose_from_the_autopilot(run: Run) -> None:
    """CAMERA_IMAGE_CAPTURED carries the autopilot's position once its EKF has one (~15 s after boot)."""
    caps = [c for c in _ground_messages(run, "CAMERA_IMAGE_CAPTURED") if c["lat"] != 0]
    assert caps, "no trigger carried a position"
    for c in caps:
        assert abs(c["lat"] / 1e7 - SITL_HOME[0]) < 0.01 and abs(c["lon"] / 1e7 - SITL_HOME[1]) < 0.01


def test_demo_with_the_real_autopilot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``dino-explorer demo --autopilot ardusub``: the loopback demo with ArduSub routing the MAVLink."""
    import argparse

    from dino_explorer.sim import demo

    daemon_toml = tmp_path / "daemon.toml"
    daemon_toml.write_text(
        "[predictor]\nhidden = 32\nlayers = 1\nwindow = 16\n[extractor]\nwarmup = 50\n[models]\nflow_width = 160\n"
    )
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(SCENARIO)
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(
        [
            "--autopilot",
            "ardusub",
            "--ardusub",
            str(BINARY),
            "--seconds",
            "25",
            "--seed",
            "4",
            "--width",
            "160",
            "--height",
            "96",
            "--no-view",
            "--out",
            str(tmp_path / "demo"),
            "--daemon-config",
            str(daemon_toml),
            "--scenario",
            str(scenario),
        ]
    )
    assert demo.main(args) == 0
    out = capsys.readouterr().out
    assert "autopilot: ArduSub SITL" in out and "SYNTHETIC" in out
    summary = json.loads((tmp_path / "demo" / "demo_result.json").read_text())
    msgs = [json.loads(x) for x in (tmp_path / "demo" / "ground.jsonl").read_text().splitlines()]
    hb = {tuple(d["_src"]): d for d in msgs if d["mavpackettype"] == "HEARTBEAT"}
    assert hb[(1, 1)]["type"] == 12 and hb[(1, 1)]["autopilot"] == 3  # submarine, ArduPilot
    # the simulator says so in its STATUSTEXT and sends no PARAM_VALUE; the firmware does
    texts = [d["text"] for d in msgs if d["mavpackettype"] == "STATUSTEXT" and tuple(d["_src"]) == (1, 1)]
    assert "ArduPilot Ready" in texts and not any("simulated ArduSub" in t for t in texts)
    assert any(d["mavpackettype"] == "PARAM_VALUE" and tuple(d["_src"]) == (1, 1) for d in msgs)
    assert sum(d["mavpackettype"] == "NAMED_VALUE_FLOAT" and tuple(d["_src"]) == (1, 192) for d in msgs) > 50
    from dino_explorer.companion.eventlog import EventLog

    log = EventLog(tmp_path / "demo" / "state" / "events.jsonl")
    n = log.count
    log.close()
    assert n >= 1 and summary["triggers_received"] == n and not summary["missing_indices"]
    assert (tmp_path / "demo" / "ardusub" / "ardusub.log").read_text().count("Starting sketch 'ArduSub'") == 1
