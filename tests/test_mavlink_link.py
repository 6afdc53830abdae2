"""The MAVLink link against hostile peers on loopback UDP: source control, bad fields, callbacks
that raise, junk frames, the bounded udpin peer set, and MAVLink 2 signing (signed, unsigned and
wrong-key peers)."""

from __future__ import annotations

import hashlib
import logging
import math
import os
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.config import MavlinkConfig
from dino_explorer.companion.mavlink import signing
from dino_explorer.companion.mavlink.link import MavLink
from tests.ports import free_udp_port
from tests.waiting import holds, wait_until

VEHICLE = (7, 1)
KEY = hashlib.sha256(b"deep-sea-secret").digest()
HEARTBEAT_HZ = 20.0  # start_link's: "nothing arrives" is checked over a few of its periods
QUIET_S = 4 / HEARTBEAT_HZ


class Peer:
    """One UDP socket speaking as any (sysid, compid), optionally signing with ``key``."""

    def __init__(self, port: int, key: bytes | None = None, link_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dest = ("127.0.0.1", port)
        self.key, self.link_id = key, link_id
        self._enc: dict[tuple[int, int], mav.MAVLink] = {}
        self.timestamp = int((time.time() - 1420070400) * 1e5)

    def frame(self, msg, src=VEHICLE, timestamp: int | None = None) -> bytes:
        enc = self._enc.get(src)
        if enc is None:
            enc = self._enc[src] = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
            if self.key is not None:
                enc.signing.secret_key, enc.signing.sign_outgoing = self.key, True
                enc.signing.link_id = self.link_id
        if self.key is not None:
            self.timestamp = max(self.timestamp + 1, timestamp or 0)
            enc.signing.timestamp = self.timestamp
        return msg.pack(enc)

    def send(self, msg, src=VEHICLE, timestamp: int | None = None) -> None:
        self.sock.sendto(self.frame(msg, src, timestamp), self.dest)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def received(self, seconds: float, key: bytes | None = None, until=None) -> list:
        """Messages the link sent us within ``seconds`` (parsed, signature checked with ``key``);
        sooner once ``until(messages so far)`` holds."""
        dec = mav.MAVLink(None)
        dec.robust_parsing = True
        if key is not None:
            dec.signing.secret_key = key
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end and not (until is not None and until(out)):
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            out += dec.parse_buffer(data) or []
        return out

    def drain(self) -> list:
        """What is waiting in the socket now (non-blocking), parsed; BAD_DATA left out."""
        dec = mav.MAVLink(None)
        dec.robust_parsing = True
        out = []
        self.sock.setblocking(False)
        try:
            while True:
                try:
                    out += dec.parse_buffer(self.sock.recv(65536)) or []
                except BlockingIOError:
                    break
        finally:
            self.sock.settimeout(0.05)
        return [m for m in out if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


def hb(typ=mav.MAV_TYPE_SUBMARINE, ap=mav.MAV_AUTOPILOT_ARDUPILOTMEGA):
    return mav.MAVLink_heartbeat_message(typ, ap, 0, 0, mav.MAV_STATE_ACTIVE, 3)


def gcs_hb():
    return hb(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID)


def attitude(t_ms: int, rate: float = 0.2):
    return mav.MAVLink_attitude_message(t_ms, 0.1, 0.0, 0.0, rate, 0.0, 0.0)


def request(p1: float, p2: float = 0.0):
    return mav.MAVLink_command_long_message(VEHICLE[0], 192, mav.MAV_CMD_REQUEST_MESSAGE, 0, p1, p2, 0, 0, 0, 0, 0)


def wait(pred, timeout: float = 5.0):
    return wait_until(pred, timeout)


def heartbeats(msgs: list) -> list:
    return [m for m in msgs if m.get_type() == "HEARTBEAT"]


class Recorder:
    def __init__(self, link: MavLink, *types: str) -> None:
        self.got: dict[str, list] = {t: [] for t in types}
        self.lock = threading.Lock()
        for t in types:
            link.on(t, self._cb(t))

    def _cb(self, t: str):
        def cb(msg, _t):
            with self.lock:
                self.got[t].append(msg)

        return cb

    def n(self, t: str) -> int:
        with self.lock:
            return len(self.got[t])


def start_link(**cfg) -> tuple[MavLink, int]:
    port = free_udp_port()
    link = MavLink(MavlinkConfig(connection=f"udpin:127.0.0.1:{port}", heartbeat_hz=HEARTBEAT_HZ, **cfg))
    link.start()
    return link, port


@pytest.mark.integration
def test_hostile_input_is_dropped_counted_and_never_ends_the_link(caplog) -> None:
    caplog.set_level(logging.INFO, logger="dino_explorer.companion.mavlink.link")
    link, port = start_link()
    rec = Recorder(link, "ATTITUDE", "COMMAND_LONG")

    def explode(msg, t):
        raise ZeroDivisionError("a bug in a callback")

    link.on("GLOBAL_POSITION_INT", explode)
    v, spoof = Peer(port), Peer(port)
    try:
        v.send(hb())
        assert wait(lambda: link.link_up) and link.vehicle_sysid == 7 and link.vehicle_compid == 1
        v.send(attitude(1000))
        assert wait(lambda: rec.n("ATTITUDE") == 1)
        # telemetry from anyone but the vehicle (other system, other component) is dropped
        spoof.send(attitude(2000), src=(99, 1))
        spoof.send(attitude(2000), src=(7, 2))
        spoof.send(mav.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0), src=(99, 1))
        spoof.send(hb(), src=(99, 1))  # a second autopilot does not take over
        spoof.send(hb(), src=(7, 2))
        # bad fields from the vehicle itself
        for bad in (attitude(3000, math.nan), attitude(3001, math.inf), attitude(3002, 1e9)):
            v.send(bad)
        v.send(attitude(900))  # older than the accepted 1000 ms: stale
        # commands: allowed from the GCS (255) and the vehicle's system, not from 99
        v.send(request(262), src=(255, 190))
        spoof.send(request(262), src=(99, 190))
        for p1, p2 in ((263, math.nan), (263, math.inf), (math.nan, 0), (263, -5), (1e30, 0), (263, 2**40)):
            v.send(request(p1, p2), src=(255, 190))
        for i in range(5):
            v.send(mav.MAVLink_global_position_int_message(100 + i, 1, 1, 0, 0, 0, 0, 0, 0))
        # junk: random bytes, a frame with a bad CRC, a truncated frame
        v.raw(os.urandom(64).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00"))
        good = v.frame(attitude(5000))
        v.raw(good[:-1] + bytes([good[-1] ^ 0xFF]))
        v.raw(good[:12])
        v.send(attitude(6000))
        assert wait(lambda: rec.n("ATTITUDE") == 2 and link.drops.get("truncated") == 1)
        assert [m.time_boot_ms for m in rec.got["ATTITUDE"]] == [1000, 6000]
        assert wait(lambda: rec.n("COMMAND_LONG") == 1)
        d = link.drops.as_dict()
        assert d == {
            "foreign.ATTITUDE": 2,
            "foreign.GLOBAL_POSITION_INT": 1,
            "foreign.HEARTBEAT": 2,
            "bad.ATTITUDE": 3,
            "stale.ATTITUDE": 1,
            "foreign.COMMAND_LONG": 1,
            "bad.COMMAND_LONG": 6,
            "error.GLOBAL_POSITION_INT": 5,
            "junk": 1,
            "crc": 1,
            "truncated": 1,
        }, d
        assert link.vehicle_sysid == 7 and link.vehicle_compid == 1
        failures = [r for r in caplog.records if "GLOBAL_POSITION_INT failed" in r.getMessage()]
        assert len(failures) == 1 and failures[0].exc_info is not None  # logged once, with traceback
        link.check()  # nothing for the caller to re-raise
        assert link.drop_summary().startswith(f"{sum(d.values())}(")
        hbs = heartbeats(v.received(5.0, until=lambda ms: len(heartbeats(ms)) >= 3))
        assert len(hbs) >= 3  # the heartbeat keeps coming (20 Hz)
    finally:
        link.stop()
        v.close()
        spoof.close()


@pytest.mark.integration
def test_udpin_sends_to_a_bounded_expiring_peer_set() -> None:
    link, port = start_link(udp_max_peers=3, udp_peer_timeout_s=1.0)
    v = Peer(port)
    junk = [Peer(port) for _ in range(20)]
    gcs = [Peer(port) for _ in range(4)]
    try:
        v.send(hb())
        assert wait(lambda: link.link_up)
        for i, p in enumerate(junk):
            if i % 2:
                p.raw(os.urandom(40))
            else:
                p.send(gcs_hb(), src=(42, 190))  # a source the daemon does not listen to
        for i, p in enumerate(gcs):  # allowed (255): admitted in turn; the oldest GCS ones are pushed out (max 3)
            t_last = time.monotonic()
            p.send(gcs_hb(), src=(255, 190))
            wait(lambda n=2 + i: link.peers.added == n)  # heard one after another: a strict order
        assert wait(lambda: link.peers.added == 5)
        everyone = [v, *gcs, *junk]
        for p in everyone:
            p.drain()  # what was sent before the last admission
        got: dict[int, list] = {id(p): [] for p in everyone}

        def admitted_heard_twice() -> bool:  # each heartbeat goes to every peer at once
            for p in everyone:
                got[id(p)] += p.drain()
            return all(len(got[id(p)]) >= 2 for p in (v, gcs[2], gcs[3]))

        wait_until(admitted_heard_twice, 5.0, "two messages at each admitted peer")
        assert all(not got[id(p)] for p in junk), "a peer that sent nothing acceptable received output"
        # the least recently heard GCS peers were dropped; the vehicle's address is kept
        assert not got[id(gcs[0])] and not got[id(gcs[1])]
        assert all(len(got[id(p)]) >= 2 for p in (v, gcs[2], gcs[3]))
        assert link.peers.evicted == 2
        # everyone silent for longer than udp_peer_timeout_s: all three expire, none before it
        wait(lambda: link.peers.active() == [] and link.peers.expired == 3)
        assert time.monotonic() - t_last >= 1.0
        assert link.peers.active() == [] and link.peers.expired == 3
        for p in everyone:
            p.drain()
        holds(lambda: all(not p.drain() for p in everyone), QUIET_S, "no output with no peer")
        assert link.peers.expired == 3
        v.send(hb())  # the vehicle speaks again: it is a peer again
        assert wait(lambda: len(link.peers.active()) == 1)
        assert wait(lambda: heartbeats(v.drain()))
    finally:
        link.stop()
        for p in [v, *junk, *gcs]:
            p.close()


@pytest.mark.integration
def test_signing_accepts_only_the_key(tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text("deep-sea-secret\n")
    key_file.chmod(0o600)
    link, port = start_link(signing_key_file=str(key_file))
    rec = Recorder(link, "ATTITUDE", "COMMAND_LONG")
    good = Peer(port, key=KEY, link_id=1)
    unsigned = Peer(port)
    wrong = Peer(port, key=hashlib.sha256(b"guess").digest(), link_id=1)
    try:
        assert link.signing
        unsigned.send(hb())  # claims to be the vehicle: not heard
        wrong.send(hb())
        assert wait(lambda: link.drops.get("unsigned") == 1 and link.drops.get("badsig") == 1)
        assert link.vehicle_sysid is None and not link.link_up
        good.send(hb())
        assert wait(lambda: link.link_up) and link.vehicle_sysid == 7
        good.send(attitude(1000))
        assert wait(lambda: rec.n("ATTITUDE") == 1)
        unsigned.send(attitude(2000))
        unsigned.send(request(262), src=(255, 190))
        # a forged frame naming the vehicle's stream with a far-future timestamp: pymavlink alone
        # would then reject every genuine frame of the stream as "old timestamp"
        wrong.send(attitude(2001), timestamp=2**47)
        wrong.send(request(262), src=(255, 190))
        good.send(attitude(3000))
        good.send(request(262), src=(255, 190))
        assert wait(lambda: rec.n("ATTITUDE") == 2 and rec.n("COMMAND_LONG") == 1)
        assert [m.time_boot_ms for m in rec.got["ATTITUDE"]] == [1000, 3000]
        assert wait(lambda: link.drops.get("unsigned") == 3 and link.drops.get("badsig") == 3)
        # what we send is signed with the key; only the signed peer was admitted
        out = good.received(5.0, key=KEY, until=lambda ms: len(heartbeats(ms)) >= 3)
        assert out and all(m.get_signed() for m in out if m.get_type() != "BAD_DATA")
        assert not unsigned.received(QUIET_S) and not wrong.received(QUIET_S)
        assert link.peers.active() == [good.sock.getsockname()]
        link.check()
    finally:
        link.stop()
        for p in (good, unsigned, wrong):
            p.close()


def test_stream_timestamp_guard_against_forged_frames() -> None:
    """Without the guard pymavlink's own check_signature lets one forged frame block the stream."""

    def parser(guard: bool) -> mav.MAVLink:
        p = mav.MAVLink(None)
        p.robust_parsing = True
        p.signing.secret_key, p.signing.allow_unsigned_callback = KEY, signing.allow_unsigned
        if guard:
            signing.guard_stream_timestamps(p)
        return p

    port = 1  # frames only, no socket traffic
    good, forger = Peer(port, key=KEY), Peer(port, key=hashlib.sha256(b"guess").digest())
    frames = [good.frame(attitude(1)), forger.frame(attitude(2), timestamp=2**47), good.frame(attitude(3))]
    good.close()
    forger.close()
    for guard, want in ((False, ["ATTITUDE", "BAD_DATA", "BAD_DATA"]), (True, ["ATTITUDE", "BAD_DATA", "ATTITUDE"])):
        p = parser(guard)
        assert [p.parse_char(f).get_type() for f in frames] == want


@pytest.mark.integration
def test_signing_peer_with_a_lagging_clock_catches_up(tmp_path: Path) -> None:
    """An autopilot with the key whose signing clock is an hour behind (ArduPilot without GPS
    resumes from its saved timestamp): its frames are dropped, but on udpin it is made a peer so
    it receives our signed frames, adopts our newer timestamp (as the MAVLink C library does) and
    is then heard -- no deadlock."""
    key_file = tmp_path / "signing.key"
    key_file.write_bytes(KEY)  # the raw 32-byte form
    key_file.chmod(0o600)
    link, port = start_link(signing_key_file=str(key_file))
    lagging = Peer(port, key=KEY, link_id=3)
    lagging.timestamp -= 3600 * 100_000  # one hour in 10 us units
    try:
        lagging.send(hb())
        assert wait(lambda: link.drops.get("oldstamp") == 1)
        assert link.vehicle_sysid is None
        dec = mav.MAVLink(None)
        dec.signing.secret_key = KEY
        datagrams = wait(lambda: lagging_datagrams(lagging))  # it is a peer: our heartbeat comes
        frames = [m for d in datagrams for m in dec.parse_buffer(d) or []]
        assert frames and all(m.get_signed() for m in frames)  # it hears us, signed
        lagging.timestamp = max(lagging.timestamp, dec.signing.timestamp)  # adopts our clock
        lagging.send(hb())
        assert wait(lambda: link.link_up) and link.vehicle_sysid == 7
        wrong = Peer(port, key=hashlib.sha256(b"guess").digest(), link_id=4)
        wrong.timestamp -= 3600 * 100_000
        wrong.send(hb(), src=(8, 1))
        assert wait(lambda: link.drops.get("badsig") == 1)  # a wrong key is never "oldstamp"
        assert wrong.sock.getsockname() not in link.peers.active()
        wrong.close()
    finally:
        link.stop()
        lagging.close()


def lagging_datagrams(peer: Peer) -> list[bytes]:
    out = []
    peer.sock.setblocking(False)
    try:
        while True:
            try:
                out.append(peer.sock.recv(65536))
            except BlockingIOError:
                break
    finally:
        peer.sock.settimeout(0.05)
    return out


@pytest.mark.integration
def test_time_order_starts_afresh_when_the_vehicle_comes_back() -> None:
    """An autopilot restarted within RESTART_MS of boot: its new telemetry (clock near 0) is
    heard once its heartbeat is back after a gap, not dropped as stale."""
    link, port = start_link(link_timeout_s=0.3)
    rec = Recorder(link, "ATTITUDE")
    v = Peer(port)
    try:
        v.send(hb())
        assert wait(lambda: link.link_up)
        v.send(attitude(5000))
        v.send(attitude(4000))  # 1 s back without a restart: stale
        assert wait(lambda: link.drops.get("stale.ATTITUDE") == 1)
        assert wait(lambda: not link.link_up, 2.0)  # the autopilot reboots: heartbeat gap
        v.send(hb())
        assert wait(lambda: link.link_up)
        v.send(attitude(1200))
        assert wait(lambda: rec.n("ATTITUDE") == 2)
        assert [m.time_boot_ms for m in rec.got["ATTITUDE"]] == [5000, 1200]
    finally:
        link.stop()
        v.close()
