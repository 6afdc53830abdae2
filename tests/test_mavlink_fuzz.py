"""Fuzz: a real running daemon (lite encoder, generated video) takes 14,000 random and mutated
MAVLink messages of every type it handles plus junk frames over loopback UDP; its heartbeat keeps
coming, the analysis keeps stepping, commands are still answered, and the drop counters count."""

from __future__ import annotations

import itertools
import math
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.daemon import Daemon
from tests.daemon_support import ListSource, daemon_config, make_video, video_frames
from tests.ports import free_udp_port
from tests.waiting import pace, wait_until

VEHICLE = (7, 1)
CAMERA_COMPID = 105  # [mavlink] camera_component_id default (taken at once: daemon_config has no probe)
CAMERA_COMMANDS = (
    mav.MAV_CMD_REQUEST_MESSAGE,
    mav.MAV_CMD_REQUEST_CAMERA_INFORMATION,
    mav.MAV_CMD_REQUEST_CAMERA_SETTINGS,
    mav.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS,
    mav.MAV_CMD_REQUEST_STORAGE_INFORMATION,
    mav.MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION,
    mav.MAV_CMD_REQUEST_VIDEO_STREAM_STATUS,
    mav.MAV_CMD_IMAGE_START_CAPTURE,
    mav.MAV_CMD_DO_DIGICAM_CONTROL,
)
GCS = (255, 190)
N_MESSAGES = 14_000
BURST, BURST_GAP_S = 100, 0.08  # ~1,200 frames/s
TYPES = (
    mav.MAVLink_heartbeat_message,
    mav.MAVLink_attitude_message,
    mav.MAVLink_global_position_int_message,
    mav.MAVLink_servo_output_raw_message,
    mav.MAVLink_command_long_message,
)
INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "uint16_t": (0, 2**16 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
}
HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 1e9, -1e9)
# MAV_CMD_REQUEST_MESSAGE parameters that can never be valid (message id / image index)
HOSTILE_REQUESTS = (
    (math.nan, 0),
    (math.inf, 0),
    (-262, 0),
    (0, 0),
    (262.5, 0),
    (3.4e38, 0),
    (2.0**24, 0),
    (263, math.nan),
    (263, math.inf),
    (263, -1),
    (263, 0.5),
    (263, 3.4e38),
    (263, -3.4e38),
)


class Fuzzer:
    """Frames for the fuzz, each tagged with what it is meant to exercise."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self._enc: dict[tuple[int, int], mav.MAVLink] = {}

    def pack(self, msg, src, v1: bool = False) -> bytes:
        enc = self._enc.setdefault(src, mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))
        return msg.pack(enc, force_mavlink1=v1)

    def value(self, ftype: str):
        r = self.rng
        if ftype == "float":
            if r.random() < 0.3:
                return HOSTILE_FLOATS[r.integers(len(HOSTILE_FLOATS))]
            return float(r.normal(0, 10 ** r.integers(0, 6)))
        lo, hi = INT_RANGES[ftype]
        if r.random() < 0.3:
            return int((lo, hi, 0)[r.integers(3)])
        return int(r.integers(lo, hi, endpoint=True))

    def source(self):
        r = self.rng.random()
        if r < 0.4:
            return VEHICLE
        if r < 0.6:
            return GCS
        if r < 0.7:
            return (VEHICLE[0], int(self.rng.integers(2, 256)))
        return (int(self.rng.integers(1, 256)), int(self.rng.integers(0, 256)))

    def random_message(self):
        cls = TYPES[self.rng.integers(len(TYPES))]
        args = [self.value(t) for t in cls.fieldtypes]
        if cls is mav.MAVLink_command_long_message and self.rng.random() < 0.5:
            # aimed at the daemon (192) or its camera component (105), with commands they answer
            args[0], args[1] = VEHICLE[0], (192, CAMERA_COMPID)[self.rng.integers(2)]
            args[2] = CAMERA_COMMANDS[self.rng.integers(len(CAMERA_COMMANDS))]
        return cls(*args)

    def mutate(self, frame: bytes) -> bytes:
        """Change payload/header bytes of a valid frame and fix the CRC: parses, but the fields
        are whatever the bytes now say."""
        b = bytearray(frame[:-2])
        for _ in range(int(self.rng.integers(1, 4))):
            pos = int(self.rng.integers(5, len(b)))  # source ids and payload; not the msg id
            if pos in (7, 8, 9):
                continue
            b[pos] = int(self.rng.integers(0, 256))
        msgid = b[7] | b[8] << 8 | b[9] << 16
        crc = mav.x25crc(bytes(b[1:]) + bytes([mav.mavlink_map[msgid].crc_extra]))
        return bytes(b) + struct.pack("<H", crc.crc)

    def frames(self, n: int) -> tuple[list[bytes], dict[str, int]]:
        out: list[bytes] = []
        kinds = dict.fromkeys(
            ("random", "nan_attitude", "bad_request", "mutated", "bad_crc", "truncated", "junk_plain", "junk_random"), 0
        )
        t_ms = 10_000_000
        while len(out) < n:
            k = self.rng.random()
            if k < 0.30:
                # one in five as MAVLink 1 (pymavlink parses both; unsigned either way)
                kind, data = "random", self.pack(self.random_message(), self.source(), self.rng.random() < 0.2)
            elif k < 0.42:
                t_ms += 1
                rates = [0.1, 0.0, -0.1]
                rates[self.rng.integers(3)] = HOSTILE_FLOATS[self.rng.integers(4)]  # nan / +-inf / 3.4e38
                kind, data = "nan_attitude", self.pack(mav.MAVLink_attitude_message(t_ms, 0, 0, 0, *rates), VEHICLE)
            elif k < 0.52:
                p1, p2 = HOSTILE_REQUESTS[self.rng.integers(len(HOSTILE_REQUESTS))]
                cmd = mav.MAVLink_command_long_message(
                    VEHICLE[0], 192, mav.MAV_CMD_REQUEST_MESSAGE, 0, p1, p2, 0, 0, 0, 0, 0
                )
                kind, data = "bad_request", self.pack(cmd, GCS)
            elif k < 0.67:
                kind, data = "mutated", self.mutate(self.pack(self.random_message(), self.source()))
            elif k < 0.77:
                f = bytearray(self.pack(self.random_message(), self.source()))
                f[-1] ^= 1 + int(self.rng.integers(255))
                kind, data = "bad_crc", bytes(f)
            elif k < 0.87:
                f = self.pack(self.random_message(), self.source())
                kind, data = "truncated", f[: int(self.rng.integers(1, len(f) - 2))]
            elif k < 0.94:
                raw = self.rng.integers(0, 253, size=int(self.rng.integers(1, 300)), dtype=np.uint8)
                kind, data = "junk_plain", raw.tobytes()  # no MAVLink start byte anywhere
            else:
                raw = self.rng.integers(0, 256, size=int(self.rng.integers(1, 600)), dtype=np.uint8)
                kind, data = "junk_random", raw.tobytes()
            kinds[kind] += 1
            out.append(data)
        return out, kinds


class Vehicle(threading.Thread):
    """The honest autopilot: HEARTBEAT at 2 Hz, ATTITUDE at 10 Hz; records the daemon's
    heartbeat times and everything it answers."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.dest = ("127.0.0.1", port)
        self.enc = {s: mav.MAVLink(None, srcSystem=s[0], srcComponent=s[1]) for s in (VEHICLE, GCS)}
        self.dec = mav.MAVLink(None)
        self.dec.robust_parsing = True
        self.hb_times: list[float] = []
        self.answers: list = []
        self.stop = threading.Event()
        self.lock = threading.Lock()

    def send(self, msg, src=VEHICLE) -> None:
        with self.lock:
            self.sock.sendto(msg.pack(self.enc[src]), self.dest)

    def run(self) -> None:
        next_hb = next_att = 0.0
        t0 = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.5
                self.send(
                    mav.MAVLink_heartbeat_message(
                        mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mav.MAV_STATE_ACTIVE, 3
                    )
                )
            if now >= next_att:
                next_att = now + 0.1
                self.send(mav.MAVLink_attitude_message(int((now - t0) * 1000), 0.1, 0.0, 0.2, 0.3, 0.0, -0.1))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 192:
                    self.hb_times.append(time.monotonic())
                elif m.get_type() in ("COMMAND_ACK", "CAMERA_CAPTURE_STATUS"):
                    self.answers.append(m)


def wait(pred, timeout: float) -> bool:
    return bool(wait_until(pred, timeout))


@pytest.mark.slow
@pytest.mark.integration
def test_fuzzed_mavlink_never_stops_the_daemon(tmp_path: Path) -> None:
    port = free_udp_port()
    frames_out, kinds = Fuzzer(seed=13).frames(N_MESSAGES)
    video = make_video(tmp_path / "dive.mp4", seconds=40.0, fps=10, change_every_s=4.0)
    cfg = daemon_config(
        tmp_path,
        video,
        mavlink={"enabled": True, "connection": f"udpin:127.0.0.1:{port}", "wait_vehicle_s": 5.0, "heartbeat_hz": 4.0},
        camera={"stall_timeout_s": 5.0},
    )
    src = ListSource(video_frames(video), fps=10, realtime=True)
    daemon = Daemon(cfg, src)
    src.clock = daemon.clock
    vehicle = Vehicle(port)
    vehicle.start()
    stop = threading.Event()
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(rc=daemon.run(stop)), daemon=True)
    th.start()
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert wait(lambda: daemon.services.vehicle.link.link_up, 30.0), "vehicle never seen"
        src.release.set()
        assert wait(lambda: daemon.steps >= 3, 30.0), "analysis did not start"
        t_start = time.monotonic()
        steps, marks = [daemon.steps], [t_start]
        for i in range(0, len(frames_out), BURST):
            for f in frames_out[i : i + BURST]:
                fuzz.sendto(f, ("127.0.0.1", port))
            pace(BURST_GAP_S)  # the flood's rate
            if time.monotonic() - marks[-1] >= 2.5:
                steps.append(daemon.steps)
                marks.append(time.monotonic())
        t_end = time.monotonic()
        if t_end - marks[-1] >= 1.0:
            steps.append(daemon.steps)
        vehicle.send(
            mav.MAVLink_command_long_message(VEHICLE[0], 192, mav.MAV_CMD_REQUEST_MESSAGE, 0, 262, 0, 0, 0, 0, 0, 0),
            src=GCS,
        )
        assert wait(lambda: any(m.get_type() == "CAMERA_CAPTURE_STATUS" for m in vehicle.answers), 5.0), (
            "a valid request after the fuzz was not answered"
        )
        assert th.is_alive(), "the daemon ended"
        link = daemon.services.vehicle.link
        link.check()

        # the heartbeat kept coming (4 Hz) through the whole fuzz, and the link stayed up
        during = [t for t in vehicle.hb_times if t_start <= t <= t_end]
        gaps = np.diff([t_start, *during, t_end])
        assert len(during) >= 0.5 * 4 * (t_end - t_start) and gaps.max() < 2.0, (len(during), gaps.max())
        assert link.link_up and link.vehicle_sysid == VEHICLE[0] and link.vehicle_compid == VEHICLE[1]
        # the analysis kept stepping: progress in every ~2.5 s slice of the fuzz
        assert all(b > a for a, b in itertools.pairwise(steps)), steps

        d = link.drops.as_dict()
        print(
            f"\nfuzz: {len(frames_out)} frames in {t_end - t_start:.1f} s {kinds}\ndrops: {d}\n"
            f"steps during the fuzz: {steps}\ndaemon heartbeats: {len(during)}, largest gap {gaps.max():.2f} s"
            f"\nstatus: {daemon.status_text()}"
        )
        # frames that can only ever be dropped are counted (UDP on loopback may lose a few under load)
        frame_level = d.get("junk", 0) + d.get("crc", 0) + d.get("truncated", 0)
        assert frame_level >= 0.95 * (
            kinds["junk_plain"] + kinds["junk_random"] + kinds["bad_crc"] + kinds["truncated"]
        )
        assert d.get("junk", 0) >= 0.95 * kinds["junk_plain"]
        assert d.get("bad.ATTITUDE", 0) >= 0.95 * kinds["nan_attitude"]
        assert d.get("bad.COMMAND_LONG", 0) >= 0.95 * kinds["bad_request"]
        for key in (
            "crc",
            "truncated",
            "bad.HEARTBEAT",
            "bad.GLOBAL_POSITION_INT",
            "foreign.ATTITUDE",
            "foreign.COMMAND_LONG",
            "foreign.HEARTBEAT",
        ):
            assert d.get(key, 0) > 0, key
        assert sum(d.values()) <= len(frames_out) + 600 * kinds["junk_random"]
        assert f"mav_drop={link.drop_summary()}" in daemon.status_text()
    finally:
        stop.set()
        th.join(20.0)
        vehicle.stop.set()
        vehicle.join(2.0)
        vehicle.sock.close()
        fuzz.close()
    assert not th.is_alive() and result.get("rc") == 0
