"""The MAVLink camera component (dino_explorer/companion/mavlink/camera.py), asked what QGroundControl asks.

The request sequence is QGroundControl's (src/Camera/CameraDiscoveryStateMachine.cc and
VehicleCameraControl.cc: CAMERA_INFORMATION on the first heartbeat, then CAMERA_SETTINGS,
VIDEO_STREAM_INFORMATION for stream 0, CAMERA_CAPTURE_STATUS, STORAGE_INFORMATION, and
VIDEO_STREAM_STATUS; each as MAV_CMD_REQUEST_MESSAGE first and as the legacy
MAV_CMD_REQUEST_* command on every other retry). Every message goes through pymavlink's
encoder and parser, as on the wire.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.eventlog import EventLog, EventRecord
from dino_explorer.companion.mavlink.camera import CameraComponent, Storage, StreamInfo

SYSID, CAM = 1, 101
GCS = (255, 190)
STREAM = StreamInfo(port=5600, width=640, height=360, fps=30.0, bitrate=2_000_000)
STORAGE = Storage(total_mib=1000.0, used_mib=250.0, available_mib=750.0)


def wire(msg, src: tuple[int, int] = GCS):
    """Pack with pymavlink as ``src`` and parse it back, as a peer would receive it."""
    tx = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = msg.pack(tx)
    return mav.MAVLink(None).decode(bytearray(buf))


def command(cmd: int, p1: float = 0.0, p2: float = 0.0, target: tuple[int, int] = (SYSID, CAM)):
    return wire(mav.MAVLink_command_long_message(target[0], target[1], cmd, 0, p1, p2, 0, 0, 0, 0, 0))


def record(seq: int, clips: Path) -> EventRecord:
    clip = clips / f"event_{seq:06d}.mp4"
    clip.write_bytes(b"clip")  # on disk: the log re-announces its file_url
    return EventRecord(
        seq=seq,
        t_s=10.0 + seq,
        time_boot_ms=10_000 + 1000 * seq,
        time_utc_us=1_700_000_000_000_000,
        score=3.5,
        raw=0.2,
        threshold=2.0,
        sample_index=100 + seq,
        confirmed_t_s=10.5 + seq,
        lat=473977420,
        lon=85455940,
        alt_mm=-5000,
        relative_alt_mm=-5000,
        q=(1.0, 0.0, 0.0, 0.0),
        clip=str(clip),
        file_url=f"http://127.0.0.1:8090/event_{seq:06d}.mp4",
    )


@pytest.fixture()
def component(tmp_path: Path):
    events = EventLog(tmp_path / "events.jsonl")
    for i in range(3):
        events.append(record(i, tmp_path))
    cam = CameraComponent(events, lambda: (SYSID, CAM), lambda: 4321, lambda: STREAM, lambda: STORAGE)
    yield cam
    events.close()


def answer(cam: CameraComponent, msg) -> tuple[int, list]:
    """(ACK result, the messages after the ACK), each through the wire; the ACK must come first."""
    out = [wire(m, (SYSID, CAM)) for m in cam.handle(msg)]
    assert out and out[0].get_type() == "COMMAND_ACK", out
    ack = out[0]
    assert ack.command == msg.command and (ack.target_system, ack.target_component) == GCS
    return ack.result, out[1:]


def test_heartbeat_is_a_camera_qgc_discovers(component: CameraComponent) -> None:
    hb = wire(component.heartbeat(), (SYSID, CAM))
    # QGCCameraManager::_handleHeartbeat: compid in [MAV_COMP_ID_CAMERA, CAMERA6], or
    # autopilot INVALID with type CAMERA
    assert mav.MAV_COMP_ID_CAMERA <= hb.get_srcComponent() <= mav.MAV_COMP_ID_CAMERA6
    assert hb.type == mav.MAV_TYPE_CAMERA and hb.autopilot == mav.MAV_AUTOPILOT_INVALID


def test_qgc_discovery_sequence_request_message_form(component: CameraComponent) -> None:
    res, [info] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION))
    assert res == mav.MAV_RESULT_ACCEPTED and info.get_type() == "CAMERA_INFORMATION"
    assert bytes(info.vendor_name).rstrip(b"\0") == b"DINO-Explorer"
    assert info.flags & mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM and info.flags & mav.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
    assert info.cam_definition_uri == ""  # basic camera: QGC asks for no parameters
    assert (info.resolution_h, info.resolution_v) == (640, 360) and math.isnan(info.focal_length)

    res, [st] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_SETTINGS))
    assert res == mav.MAV_RESULT_ACCEPTED and st.mode_id == mav.CAMERA_MODE_IMAGE and math.isnan(st.zoomLevel)

    res, [vs] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, 0))
    assert res == mav.MAV_RESULT_ACCEPTED
    assert vs.type == mav.VIDEO_STREAM_TYPE_RTPUDP and vs.encoding == mav.VIDEO_STREAM_ENCODING_H264
    # VideoManager: a bare port for RTPUDP becomes udp://0.0.0.0:<port> in every QGC version
    assert vs.uri == "5600" and vs.stream_id == 1 and vs.count == 1
    assert vs.flags & mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING
    assert (vs.resolution_h, vs.resolution_v, vs.bitrate) == (640, 360, 2_000_000) and vs.framerate == 30.0

    res, [cs] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS))
    assert res == mav.MAV_RESULT_ACCEPTED and cs.image_count == 3 and cs.available_capacity == 750.0
    assert cs.image_status == 0 and cs.video_status == 0  # idle: QGC lets the shutter alone

    res, [si] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_STORAGE_INFORMATION, 0))
    assert res == mav.MAV_RESULT_ACCEPTED and si.status == mav.STORAGE_STATUS_READY
    assert (si.total_capacity, si.used_capacity, si.available_capacity) == (1000.0, 250.0, 750.0)

    res, [ss] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_VIDEO_STREAM_STATUS, 1))
    assert res == mav.MAV_RESULT_ACCEPTED and ss.stream_id == 1 and ss.flags & mav.VIDEO_STREAM_STATUS_FLAGS_RUNNING


def test_qgc_legacy_retry_commands(component: CameraComponent) -> None:
    cases = [  # (command, param1, param2, expected message) as QGC sends them on retries
        (mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1, 0, "CAMERA_INFORMATION"),
        (mav.MAV_CMD_REQUEST_CAMERA_SETTINGS, 1, 0, "CAMERA_SETTINGS"),
        (mav.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION, 0, 0, "VIDEO_STREAM_INFORMATION"),
        (mav.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS, 1, 0, "CAMERA_CAPTURE_STATUS"),
        (mav.MAV_CMD_REQUEST_STORAGE_INFORMATION, 0, 1, "STORAGE_INFORMATION"),
        (mav.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS, 1, 0, "VIDEO_STREAM_STATUS"),
    ]
    for cmd, p1, p2, name in cases:
        res, out = answer(component, command(cmd, p1, p2))
        assert res == mav.MAV_RESULT_ACCEPTED and [m.get_type() for m in out] == [name], (cmd, out)
    # param1 = 0 is "no action": accepted, nothing sent
    res, out = answer(component, command(mav.MAV_CMD_REQUEST_CAMERA_INFORMATION, 0))
    assert res == mav.MAV_RESULT_ACCEPTED and out == []


def test_image_captured_by_index_and_hostile_parameters(component: CameraComponent) -> None:
    res, [cap] = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 1))
    assert res == mav.MAV_RESULT_ACCEPTED and cap.image_index == 1 and cap.time_boot_ms == 11_000
    assert cap.file_url == "http://127.0.0.1:8090/event_000001.mp4" and cap.capture_result == 1
    for p1, p2 in [
        (mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 3),  # not (yet) in the log
        (mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, -1),
        (mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, math.nan),
        (mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, 1.5),
        (mav.MAVLINK_MSG_ID_CAMERA_IMAGE_CAPTURED, math.inf),
        (mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, 2),  # there is one stream
        (mav.MAVLINK_MSG_ID_STORAGE_INFORMATION, 7),
        (math.nan, 0),
        (-5, 0),
        (1e30, 0),
    ]:
        res, out = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, p1, p2))
        assert res == mav.MAV_RESULT_DENIED and out == [], (p1, p2)
    res, out = answer(component, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_ATTITUDE))
    assert res == mav.MAV_RESULT_UNSUPPORTED and out == []
    res, out = answer(component, command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500))
    assert res == mav.MAV_RESULT_UNSUPPORTED and out == []
    # a manual shutter or stopping the uplink is refused: both follow the surprise triggers
    for cmd in (mav.MAV_CMD_IMAGE_START_CAPTURE, mav.MAV_CMD_VIDEO_STOP_STREAMING):
        res, out = answer(component, command(cmd, 0, 0))
        assert res == mav.MAV_RESULT_DENIED and out == []
    res, out = answer(component, command(mav.MAV_CMD_VIDEO_START_STREAMING, 1))
    assert res == mav.MAV_RESULT_ACCEPTED and out == []
    assert component.denied == 12  # the ten above and the two refusals


def test_commands_for_others_and_broadcasts_are_left_alone(component: CameraComponent) -> None:
    req = (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    for target in [(SYSID, 192), (SYSID, 100), (2, CAM), (SYSID, 0)]:
        assert component.handle(command(*req, target=target)) == []
    assert component.handle(command(*req, target=(0, CAM)))  # any-system, our component: ours
    assert component.handle(wire(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))) == []


def test_without_uplink_no_stream_is_advertised(tmp_path: Path) -> None:
    events = EventLog(tmp_path / "e.jsonl")
    cam = CameraComponent(events, lambda: (SYSID, CAM), lambda: 0, lambda: None, lambda: STORAGE)
    try:
        res, [info] = answer(cam, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_CAMERA_INFORMATION))
        assert res == mav.MAV_RESULT_ACCEPTED and not info.flags & mav.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
        res, out = answer(cam, command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, 0))
        assert res == mav.MAV_RESULT_DENIED and out == []
    finally:
        events.close()


def test_send_as_signs_with_the_link_and_numbers_its_own_sequence(tmp_path: Path) -> None:
    """The camera component's frames over a signed link: signed with the link's key, signing
    timestamps increasing across both components, sequence numbers per component."""
    from dino_explorer.companion.mavlink import messages
    from dino_explorer.companion.mavlink.camera import heartbeat
    from tests.test_mavlink_link import KEY, Peer, hb, start_link, wait

    key_file = tmp_path / "signing.key"
    key_file.write_text("deep-sea-secret\n")
    key_file.chmod(0o600)
    link, port = start_link(signing_key_file=str(key_file))
    peer = Peer(port, key=KEY, link_id=1)
    try:
        peer.send(hb())
        assert wait(lambda: link.link_up)
        peer.received(0.2, key=KEY)  # what was sent before
        for _ in range(3):
            assert link.send_as(heartbeat(), CAM)
            assert link.send(messages.heartbeat())
        got = [m for m in peer.received(0.5, key=KEY) if m.get_type() == "HEARTBEAT"]
        cams = [m for m in got if m.get_srcComponent() == CAM]
        own = [m for m in got if m.get_srcComponent() == 192]
        assert len(cams) == 3 and len(own) >= 3 and all(m.get_signed() for m in got)
        assert all(m.type == mav.MAV_TYPE_CAMERA for m in cams) and {m.get_srcSystem() for m in got} == {7}
        seqs = [m.get_seq() for m in cams]
        assert [(b - a) % 256 for a, b in itertools.pairwise(seqs)] == [1, 1]  # no gaps: its own counter

        def stamp(m) -> int:
            return int.from_bytes(m.get_msgbuf()[-12:-6], "little")  # link id, timestamp (6), signature (6)

        stamps = [stamp(m) for m in got]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        link.check()
    finally:
        link.stop()
        peer.close()


def test_each_capture_goes_out_once_from_the_component_that_owns_it(tmp_path: Path) -> None:
    from dino_explorer.companion.announce import Announcer

    for with_camera in (False, True):
        events = EventLog(tmp_path / f"events_{with_camera}.jsonl")
        cam = CameraComponent(events, lambda: (SYSID, CAM), lambda: 0, lambda: STREAM, lambda: STORAGE)
        own: list = []
        camera: list = []

        def to_camera(rec, cam=cam, camera=camera) -> None:
            camera.extend(cam.captured(rec))

        ann = Announcer(events, own.append, to_camera if with_camera else None)
        ann.announce(record(0, tmp_path))
        assert events.count == 1  # logged before it is announced
        kinds_own = [m.get_type() for m in own]
        kinds_cam = [m.get_type() for m in camera]
        if with_camera:  # STATUSTEXT stays with the daemon's component, the capture is the camera's
            assert kinds_own == ["STATUSTEXT"] and kinds_cam == ["CAMERA_IMAGE_CAPTURED"]
        else:
            assert kinds_own == ["STATUSTEXT", "CAMERA_IMAGE_CAPTURED"] and kinds_cam == []
        events.close()
