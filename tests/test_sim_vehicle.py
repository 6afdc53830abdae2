"""The ArduSub-like vehicle: heartbeat, requested message rates, ATTITUDE = the world's pose log,
router behaviour, fault injection, thruster mixing and the RTP camera (loopback, bounded)."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.sim import thrusters
from dino_explorer.sim.mav import connect, drain, mavlink
from dino_explorer.sim.telemetry import wrap_pi
from dino_explorer.sim.vehicle import Vehicle, VehicleConfig
from dino_explorer.sim.world import World, load_scenario
from tests.ports import free_rtp_port, free_udp_ports, udp_bound
from tests.waiting import pace, wait_until


@pytest.fixture(scope="module")
def world() -> World:
    return World(seed=4, minutes=0.12, scenario=load_scenario(None), width=160, height=96, fps=30.0)


def collect(conn, seconds: float, sink: list, until=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for m in drain(conn):
            sink.append((time.monotonic(), m))
            if until is not None and until(m):
                return
        pace(0.002)  # drain() does not block: poll the socket


class Running:
    def __init__(self, cfg: VehicleConfig, world: World) -> None:
        self.v = Vehicle(cfg, world)
        self.stop = threading.Event()
        self.v.start()
        self.thread = threading.Thread(target=self.v.run, args=(self.stop,), daemon=True)

    def __enter__(self) -> Vehicle:
        self.thread.start()
        return self.v

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(10)
        self.v.close()
        assert not self.thread.is_alive()


@pytest.mark.integration  # real-time rates over loopback UDP: 2.9 s
def test_heartbeat_rates_and_attitude_match_pose_log(world: World) -> None:
    gcs_port, comp_port = free_udp_ports(2)
    cfg = VehicleConfig(
        gcs_url=f"udpout:127.0.0.1:{gcs_port}",
        companion_url=f"udpout:127.0.0.1:{comp_port}",
        video_port=free_rtp_port(),
        sdp_path=None,
        linger_s=0.2,
    )
    gcs = connect(f"udpin:127.0.0.1:{gcs_port}", 255, 190)
    try:
        with Running(cfg, world) as v:
            got: list = []
            collect(gcs, 5.0, got, until=lambda m: m.get_type() == "HEARTBEAT")
            hb = [m for _, m in got if m.get_type() == "HEARTBEAT"]
            assert hb, "no HEARTBEAT within 5 s"
            h = hb[0]
            assert (h.type, h.autopilot) == (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
            assert (h.get_srcSystem(), h.get_srcComponent()) == (1, 1)
            assert h.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame
            # ask: ATTITUDE 25 Hz, GLOBAL_POSITION_INT 2 Hz, SYSTEM_TIME off, an unknown id
            asks = [
                (mavlink.MAVLINK_MSG_ID_ATTITUDE, 40_000),
                (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000),
                (mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, -1),
                (9999, 100_000),
            ]
            for mid, us in asks:
                gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, us, 0, 0, 0, 0, 0)
            gcs.mav.command_long_send(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
            )
            acks: list = []
            collect(gcs, 3.0, acks, until=lambda m: m.get_type() == "AUTOPILOT_VERSION")
            results = [
                m.result
                for _, m in acks
                if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            ]
            assert results == [mavlink.MAV_RESULT_ACCEPTED] * 3 + [mavlink.MAV_RESULT_DENIED]
            assert any(m.get_type() == "AUTOPILOT_VERSION" for _, m in acks)
            # one vehicle loop sends in order: what came before AUTOPILOT_VERSION is in the socket
            drain(gcs, 100000)
            window: list = []
            collect(gcs, 2.5, window)
            offset, fps = v.camera_offset_s, v.fps
    finally:
        gcs.close()
    span = window[-1][0] - window[0][0]
    count = lambda name: sum(1 for _, m in window if m.get_type() == name)  # noqa: E731
    assert count("ATTITUDE") / span == pytest.approx(25.0, rel=0.2)
    assert count("GLOBAL_POSITION_INT") / span == pytest.approx(2.0, abs=0.8)
    assert count("SYSTEM_TIME") == 0
    assert count("HEARTBEAT") >= 2  # untouched default, 1 Hz
    # ATTITUDE carries the pose of the frame on screen at its time_boot_ms
    atts = [m for _, m in window if m.get_type() == "ATTITUDE"]
    checked = 0
    for a in atts:
        i = round((a.time_boot_ms / 1000.0 - offset) * fps)
        if not 0 <= i < world.n_frames:
            continue
        p = world.pose(i)
        assert a.roll == pytest.approx(p.roll, abs=1e-6)
        assert a.pitch == pytest.approx(p.pitch, abs=1e-6)
        assert math.cos(a.yaw - p.yaw) == pytest.approx(1.0, abs=1e-9)
        assert -math.pi <= a.yaw < math.pi
        assert (a.rollspeed, a.pitchspeed, a.yawspeed) == pytest.approx(
            (p.rollspeed, p.pitchspeed, p.yawspeed), abs=1e-6
        )
        checked += 1
    assert checked >= 20
    # the autopilot clock runs in real time
    wall = window[-1][0] - window[0][0]
    boot = (atts[-1].time_boot_ms - atts[0].time_boot_ms) / 1000.0
    assert boot == pytest.approx(wall, abs=0.25)
    servo = next(m for _, m in window if m.get_type() == "SERVO_OUTPUT_RAW")
    pwm = [getattr(servo, f"servo{k}_raw") for k in range(1, 9)]
    assert all(1100 <= x <= 1900 for x in pwm)


@pytest.mark.integration  # loopback UDP router, real time: 2.1 s
def test_router_forwards_both_ways_and_drops_injected_index(world: World) -> None:
    b, b1, b2 = free_udp_ports(3)
    cfg = VehicleConfig(
        gcs_url=f"udpout:127.0.0.1:{b}",
        companion_url=f"udpout:127.0.0.1:{b1}",
        extra_gcs=(("127.0.0.1", b2),),
        video_port=free_rtp_port(),
        sdp_path=None,
        drop_image_indices=(0,),
        linger_s=0.2,
    )
    gcs = connect(f"udpin:127.0.0.1:{b}", 255, 190)
    comp = connect(f"udpin:127.0.0.1:{b1}", 1, 192)
    extra = connect(f"udpin:127.0.0.1:{b2}", 255, 191)
    try:
        with Running(cfg, world):
            seen: list = []
            collect(comp, 5.0, seen, until=lambda m: m.get_type() == "HEARTBEAT")
            assert seen, "companion link got nothing from the vehicle"
            for _ in range(2):  # the first copy of index 0 is dropped on purpose, the second passes
                comp.mav.camera_image_captured_send(1234, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 1, b"http://x/a.mp4")
            comp.mav.named_value_float_send(1000, b"SURPRISE", 0.5)
            at_gcs: list = []
            collect(gcs, 3.0, at_gcs, until=lambda m: m.get_type() == "NAMED_VALUE_FLOAT")
            caps = [m for _, m in at_gcs if m.get_type() == "CAMERA_IMAGE_CAPTURED"]
            assert len(caps) == 1 and caps[0].get_srcComponent() == 192
            # a command for the companion goes to the companion only, the vehicle does not ACK it
            gcs.mav.command_long_send(1, 192, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 263, 0, 0, 0, 0, 0, 0)
            at_comp: list = []
            collect(comp, 3.0, at_comp, until=lambda m: m.get_type() == "COMMAND_LONG")
            cmds = [m for _, m in at_comp if m.get_type() == "COMMAND_LONG"]
            assert cmds and cmds[0].target_component == 192 and cmds[0].get_srcSystem() == 255
            late: list = []
            collect(gcs, 0.5, late)
            assert not any(m.get_type() == "COMMAND_ACK" and m.command == 512 for _, m in late)
            # the extra GCS gets the whole stream, the companion's messages included
            got_extra: list = []
            collect(extra, 1.5, got_extra)
            names = {m.get_type() for _, m in got_extra}
    finally:
        for c in (gcs, comp, extra):
            c.close()
    # the extra GCS socket queued everything since it was bound: telemetry and the companion's
    assert {"ATTITUDE", "HEARTBEAT", "NAMED_VALUE_FLOAT", "CAMERA_IMAGE_CAPTURED"} <= names


def test_thruster_mixing_matches_ardusub_vectored_6dof() -> None:
    # pure forward: motors 1, 2 (front) reverse, 3, 4 forward; verticals idle (AP_Motors6DOF)
    out = thrusters.mix(thrusters.demands(0.5, 0, 0, 0, 0, 0))
    assert out.tolist() == pytest.approx([-0.5, -0.5, 0.5, 0.5, 0, 0, 0, 0])
    # pure yaw right: 1 and 4 +, 2 and 3 -
    out = thrusters.mix(thrusters.demands(0, 0, 0, 0, 0, thrusters.MAX_YAW_RADS / 2))
    assert out.tolist() == pytest.approx([0.5, -0.5, -0.5, 0.5, 0, 0, 0, 0])
    # going up (negative down velocity) drives the four verticals together with factor -1
    out = thrusters.mix(thrusters.demands(0, 0, -thrusters.MAX_HEAVE_MS / 2, 0, 0, 0))
    assert out.tolist() == pytest.approx([0, 0, 0, 0, -0.5, -0.5, -0.5, -0.5])
    # saturation scales everything down together
    out = thrusters.mix(thrusters.demands(1.0, 0.7, 0, 0, 0, thrusters.MAX_YAW_RADS))
    assert max(abs(out)) == pytest.approx(1.0)
    assert thrusters.pwm([-1, 0, 1, 0.25]) == [1100, 1500, 1900, 1600]
    assert thrusters.body_velocity(0.0, 1.0, math.pi / 2) == pytest.approx((1.0, 0.0))
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


@pytest.mark.integration  # real-time camera over loopback: 2.1 s
def test_camera_serves_the_world_in_real_time(world: World, tmp_path: Path) -> None:
    b, b1 = free_udp_ports(2)
    video_port = free_rtp_port()
    sdp = tmp_path / "cam.sdp"
    cfg = VehicleConfig(
        gcs_url=f"udpout:127.0.0.1:{b}",
        companion_url=f"udpout:127.0.0.1:{b1}",
        video_port=video_port,
        sdp_path=sdp,
        auto_camera=False,
        linger_s=0.2,
    )
    frames: list[tuple[float, int, np.ndarray]] = []
    errors: list[BaseException] = []

    def receive() -> None:
        try:
            with av.open(
                str(sdp), format="sdp", options={"protocol_whitelist": "file,rtp,udp"}, timeout=(15.0, 3.0)
            ) as c:
                for f in c.decode(video=0):
                    frames.append((time.monotonic(), f.pts, f.to_ndarray(format="rgb24")))
                    if len(frames) >= 45:
                        return
        except BaseException as exc:
            errors.append(exc)

    run = Running(cfg, world)
    rx = threading.Thread(target=receive, daemon=True)
    with run as v:
        rx.start()
        wait_until(lambda: udp_bound(video_port) or errors or not rx.is_alive(), 15.0, "the receiver bound the port")
        v.start_camera()
        cam_t0 = [v.camera_t0]
        rx.join(20)
    assert not errors, errors
    assert len(frames) >= 40
    timed = [(w, p, img) for w, p, img in frames if p is not None]
    # FFmpeg's RTP demuxer counts pts from the RTP timestamp of the first RTCP sender report,
    # which the muxer derives from the wall time elapsed since it wrote its header (at the first
    # packet): frame i's pts is i * 3000 - d (90 kHz, 30 FPS) with one d >= 0 for the whole
    # stream, usually 0 and 90 (1 ms) when that first mux call was held up; measured: a 50 ms
    # pause between header and first packet gives d = 7290. Below half a frame, i is unambiguous.
    tick = round(90000 / world.fps)
    assert tick == 90000 / world.fps
    d = -timed[0][1] % tick
    assert d < tick // 2, f"the stream's pts offset {d} ticks is not a small lag"
    diffs = []
    for _w, pts, img in timed:
        assert (pts + d) % tick == 0, f"pts {pts} is not frame-aligned with the stream's offset {d}"
        i = (pts + d) // tick
        diffs.append(np.abs(img.astype(int) - world.render(i).astype(int)).mean())
    assert max(diffs) < 12.0  # H.264 at 4 Mbit/s: small residual only
    # a wrong index would be much further off: frame 0 vs a later frame differ by more
    other = np.abs(timed[-1][2].astype(int) - world.render(0).astype(int)).mean()
    assert other > max(diffs) or len(timed) < 30
    # paced in real time: no frame arrives before t0 + i / fps, the last one not long after it
    t0 = cam_t0[0]
    for w, pts, _img in timed:
        assert w >= t0 + (pts + d) / 90000 - 0.02
    w_last, p_last, _ = timed[-1]
    assert w_last - (t0 + (p_last + d) / 90000) < 0.5
