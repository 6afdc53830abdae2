"""MAVLink edge checks, source control, drop counts, peer set and signing keys (pure parts)."""

from __future__ import annotations

import hashlib
import math

import pytest
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.mavlink import signing, validate
from dino_explorer.companion.mavlink.guard import DropCounts, Sources, frame_reason
from dino_explorer.companion.mavlink.peers import PeerSet
from dino_explorer.companion.mavlink.telemetry import AttitudeBuffer

OURS = (1, 192)
NAN, INF = math.nan, math.inf


def wire(msg, src=(1, 1)):
    """Pack and parse ``msg`` as sent by ``src``: the fields as the daemon receives them."""
    enc = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    dec = mav.MAVLink(None)
    return dec.parse_char(msg.pack(enc))


def att(roll=0.1, pitch=0.0, yaw=0.0, rates=(0.1, 0.0, -0.1), t=1000):
    return wire(mav.MAVLink_attitude_message(t, roll, pitch, yaw, *rates))


def req(p1, p2=0.0, tc=192, ts=1):
    return wire(
        mav.MAVLink_command_long_message(ts, tc, mav.MAV_CMD_REQUEST_MESSAGE, 0, p1, p2, 0, 0, 0, 0, 0), (255, 190)
    )


def test_attitude_fields() -> None:
    assert validate.check(att(), OURS) is None
    assert validate.check(att(yaw=6.0), OURS) is None  # 0..2 pi yaw of some stacks
    for bad in (
        att(roll=NAN),
        att(pitch=INF),
        att(yaw=7.0),
        att(rates=(NAN, 0, 0)),
        att(rates=(0, -INF, 0)),
        att(rates=(0, 0, 41.0)),
        att(rates=(1e30, 0, 0)),
    ):
        assert validate.check(bad, OURS) is not None
    # +-2000 deg/s (the largest MEMS gyro range) is still a rate
    assert validate.check(att(rates=(math.radians(2000), 0, 0)), OURS) is None


def test_position_fields() -> None:
    def pos(lat=473977420, lon=85455940, alt=-5000, rel=-5000):
        return wire(mav.MAVLink_global_position_int_message(0, lat, lon, alt, rel, 0, 0, 0, 0))

    assert validate.check(pos(), OURS) is None
    assert validate.check(pos(lat=-900_000_000, lon=1_800_000_000), OURS) is None
    for bad in (
        pos(lat=900_000_001),
        pos(lon=-1_800_000_001),
        pos(lat=2**31 - 1),
        pos(alt=-(2**31)),
        pos(rel=100_000_001),
    ):
        assert validate.check(bad, OURS) is not None


def test_heartbeat_and_servo_fields() -> None:
    hb = wire(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3))
    assert validate.check(hb, OURS) is None
    assert validate.check(wire(mav.MAVLink_heartbeat_message(200, 3, 0, 0, 4, 3)), OURS) is not None
    assert validate.check(wire(mav.MAVLink_heartbeat_message(12, 99, 0, 0, 4, 3)), OURS) is not None
    servo = wire(mav.MAVLink_servo_output_raw_message(5, 0, *([1500] * 8)))
    assert validate.check(servo, OURS) is None
    assert validate.check(wire(mav.MAVLink_servo_output_raw_message(5, 16, *([1500] * 8))), OURS) is not None


def test_request_message_params() -> None:
    assert validate.request_message_args(req(262)) == (262, 0)
    assert validate.request_message_args(req(263, 5)) == (263, 5)
    assert validate.request_message_args(req(22, NAN)) == (22, 0)  # param2 unused: not read
    for p1, p2 in (
        (NAN, 0),
        (INF, 0),
        (-INF, 0),
        (-262, 0),
        (0, 0),
        (2**24, 0),
        (262.5, 0),
        (1e30, 0),
        (263, NAN),
        (263, INF),
        (263, -1),
        (263, 2.5),
        (263, 2**31),
        (263, -1e30),
    ):
        got = validate.request_message_args(req(p1, p2))
        assert isinstance(got, str), (p1, p2, got)
        assert validate.check(req(p1, p2), OURS) is not None
    # addressed to another component: its parameters are not ours to judge
    assert validate.check(req(263, NAN, tc=1), OURS) is None
    assert validate.check(req(263, NAN, tc=0), OURS) is not None  # broadcast: ours too


def test_time_order() -> None:
    order = validate.TimeOrder(restart_ms=10_000)
    assert order.check("ATTITUDE", 50_000) is None
    assert order.check("ATTITUDE", 50_000) is not None  # repeat
    assert order.check("ATTITUDE", 45_000) is not None  # 5 s back: stale
    assert order.check("GLOBAL_POSITION_INT", 45_000) is None  # per type
    assert order.check("ATTITUDE", 50_020) is None
    assert order.check("ATTITUDE", 900) is None  # 49 s back: the autopilot restarted
    assert order.check("ATTITUDE", 950) is None
    servo = wire(mav.MAVLink_servo_output_raw_message(2_500_000, 0, *([1500] * 8)))
    assert validate.boot_ms(servo) == 2500 and validate.boot_ms(att(t=777)) == 777


def test_sources_lock_and_command_senders() -> None:
    def hb(src, typ=mav.MAV_TYPE_SUBMARINE, ap=mav.MAV_AUTOPILOT_ARDUPILOTMEGA):
        return wire(mav.MAVLink_heartbeat_message(typ, ap, 0, 0, 4, 3), src)

    s = Sources()
    a7 = wire(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0), (7, 1))
    assert not s.accepts(a7)  # no vehicle yet: no telemetry
    assert s.command_sender(255) and not s.command_sender(7)
    assert s.lock(hb((7, 1))) == "locked" and s.vehicle == (7, 1)
    assert s.lock(hb((7, 1))) == "vehicle"
    assert s.lock(hb((7, 2))) == "foreign" and s.lock(hb((99, 1))) == "foreign"
    assert s.accepts(a7)
    assert not s.accepts(wire(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0), (99, 1)))
    assert not s.accepts(wire(mav.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0), (7, 2)))
    cmd = mav.MAVLink_command_long_message(7, 192, 512, 0, 262, 0, 0, 0, 0, 0, 0)
    assert s.accepts(wire(cmd, (255, 190))) and s.accepts(wire(cmd, (7, 194)))
    assert not s.accepts(wire(cmd, (99, 190))) and not s.accepts(wire(cmd, (254, 190)))
    assert s.accepts(hb((255, 190), mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID))
    assert not s.accepts(hb((42, 1), mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID))

    only = Sources(allowed_sysids=(200,), vehicle_sysid=3)
    assert only.lock(hb((7, 1))) == "foreign" and only.vehicle is None  # not system 3
    assert only.lock(hb((3, 1))) == "locked"
    assert only.accepts(wire(cmd, (200, 1)))
    assert not only.accepts(wire(cmd, (255, 190))) and not only.accepts(wire(cmd, (3, 1)))


def test_allowed_sysids_config() -> None:
    cfg = config_from_dict({"mavlink": {"allowed_sysids": [1, 255]}}, env={})
    assert cfg.mavlink.allowed_sysids == (1, 255)
    env = config_from_dict({}, env={"DINO_EXPLORER_MAVLINK_ALLOWED_SYSIDS": "3, 250"})
    assert env.mavlink.allowed_sysids == (3, 250)
    assert config_from_dict({}, env={}).mavlink.allowed_sysids == ()
    for bad in ([0], [256], [1, -3]):
        with pytest.raises(UserError, match="allowed_sysids"):
            config_from_dict({"mavlink": {"allowed_sysids": bad}}, env={})
    with pytest.raises(UserError, match="integer"):
        config_from_dict({"mavlink": {"allowed_sysids": ["gcs"]}}, env={})


def test_drop_counts_and_frame_reasons() -> None:
    d = DropCounts()
    assert d.summary() == "0" and d.total == 0
    for _ in range(3):
        d.add("bad", "ATTITUDE")
    assert d.add("junk") == 1 and d.add("junk") == 2
    for k in ("crc", "unsigned", "badsig", "foreign.HEARTBEAT"):
        d.add(k)
    assert d.total == 9 and d.get("bad.ATTITUDE") == 3
    assert d.summary(top=2) == "9(bad.ATTITUDE:3,junk:2,+4)"
    bad = mav.MAVLink_bad_data
    assert frame_reason(bad(bytearray(b"\x01\x02"), "Bad prefix")) == "junk"
    assert frame_reason(bad(bytearray(b"\xfd\x09\x00"), "invalid MAVLink CRC in msgID 0")) == "crc"
    assert frame_reason(bad(bytearray(b"\xfd\x09\x01"), "Invalid signature")) == "badsig"
    assert frame_reason(bad(bytearray(b"\xfd\x09\x00"), "Invalid signature")) == "unsigned"
    assert frame_reason(bad(bytearray(b"\xfd"), "truncated frame")) == "truncated"


def test_peer_set_bounded_and_expiring() -> None:
    now = [0.0]
    p = PeerSet(max_peers=3, timeout_s=10.0, clock=lambda: now[0])
    for port in (1, 2, 3):
        assert p.heard(("127.0.0.1", port))
        now[0] += 1.0
    assert not p.heard(("127.0.0.1", 1))  # refreshed at t=3: now the most recent
    assert p.heard(("127.0.0.1", 4))  # full: the least recently heard (port 2) goes
    assert p.active() == [("127.0.0.1", 3), ("127.0.0.1", 1), ("127.0.0.1", 4)] and p.evicted == 1
    now[0] = 12.5  # port 3 last heard at 2.0, port 1 at 3.0, port 4 at 3.0
    assert p.active() == [("127.0.0.1", 1), ("127.0.0.1", 4)] and p.expired == 1
    now[0] = 13.01
    assert p.active() == [] and p.expired == 3
    with pytest.raises(ValueError):
        PeerSet(0, 1.0)


def test_peer_set_keeps_the_vehicle_under_a_flood_of_new_peers() -> None:
    now = [0.0]
    p = PeerSet(max_peers=3, timeout_s=10.0, clock=lambda: now[0])
    router = ("127.0.0.1", 14550)
    p.heard(router, vehicle=True)
    for port in range(1000, 1100):  # spoofed GCS heartbeats from 100 new ports
        now[0] += 0.01
        p.heard(("127.0.0.1", port))
    assert p.active() == [router, ("127.0.0.1", 1098), ("127.0.0.1", 1099)] and p.evicted == 98
    now[0] = 11.0  # ... but the vehicle's address still expires when it falls silent
    assert router not in p.active()
    solo = PeerSet(max_peers=1, timeout_s=10.0, clock=lambda: now[0])
    solo.heard(router, vehicle=True)
    solo.heard(("127.0.0.1", 1))
    assert solo.active() == [("127.0.0.1", 1)]


def test_signing_key_file(tmp_path) -> None:
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    assert signing.load_key(tmp_path / "raw") == raw
    (tmp_path / "pass").write_text("deep-sea-secret\n")
    key = signing.load_key(tmp_path / "pass")
    assert key == hashlib.sha256(b"deep-sea-secret").digest()
    mavproxy = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    assert key == mavproxy.SigningModule.passphrase_to_key(None, "deep-sea-secret")  # MAVProxy's own
    for name, data, word in (
        ("empty", b"\n", "empty"),
        ("two", b"two words\n", "one word"),
        ("bin", b"\xff\xfe" * 20, "ASCII"),
    ):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(UserError, match=word):
            signing.load_key(tmp_path / name)
    with pytest.raises(UserError, match="no such file"):
        signing.load_key(tmp_path / "absent")


def test_allow_unsigned_policy() -> None:
    assert signing.allow_unsigned(None, mav.MAVLINK_MSG_ID_RADIO_STATUS)
    assert signing.allow_unsigned(None, 166)  # RADIO
    for mid in (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_ATTITUDE):
        assert not signing.allow_unsigned(None, mid)


def test_attitude_buffer_ignores_non_finite() -> None:
    buf = AttitudeBuffer(rate_scale_rad_s=1.0)
    buf.push_attitude(1.0, 0, 0, 0, NAN, 0, 0)
    buf.push_attitude(1.1, 0, 0, INF, 0, 0, 0)
    assert not buf.cue(1.0).valid
    buf.push_attitude(1.2, 0, 0, 0, 0.5, 0, 0)
    assert buf.cue(1.2).valid and buf.cue(1.2).values.tolist() == [0.5, 0, 0]


def test_daemon_rejects_an_unusable_signing_key_before_loading_models(tmp_path, monkeypatch) -> None:
    from dino_explorer.companion.daemon import Daemon
    from tests.daemon_support import daemon_config

    cfg = daemon_config(
        tmp_path, tmp_path / "no-video.mp4", mavlink={"enabled": True, "signing_key_file": str(tmp_path / "absent.key")}
    )

    def no_models(*_args, **_kw):
        raise AssertionError("the models were loaded before the signing key was checked")

    monkeypatch.setattr("dino_explorer.companion.daemon.Engine.from_config", no_models)
    with pytest.raises(UserError, match=r"signing_key_file .*absent\.key: no such file"):
        Daemon(cfg)
