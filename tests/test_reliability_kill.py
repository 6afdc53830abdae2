"""kill -9 at 26 points of the trigger path, real daemon processes (tests/kill_harness.py forks
them), one state directory throughout, a MAVLink ground station listening on 127.0.0.1.

After every kill the next daemon must start on the same log; at the end every trigger that went
out over MAVLink is in the log with the same times, no sequence number was handed out twice,
torn lines were cut and their numbers retired, and every clip that was announced with a URL was
written -- finished by the restart from its durable segments when the kill came before the
clip was (shorter, decodable) -- and is a file that decodes unless retention deleted it later,
which is also what the MAV_CMD_REQUEST_MESSAGE answer says. Eight of the kills come 0-0.5 s
after an announcement, while the clip's window is still running.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import av
import pytest
from pymavlink import mavutil

from dino_explorer.companion.eventlog import EventLog
from tests.daemon_support import make_video
from tests.waiting import describe, wait_until

ROOT = Path(__file__).resolve().parent.parent
POINTS = (
    ["after_log"] * 2
    + ["mid_line"] * 2
    + ["before_fsync"] * 2
    + ["clip_part"] * 2
    + ["clip_renamed"] * 2
    + ["clip_note"] * 2
    + ["after_announce"] * 2
    + ["announce_plus"] * 8
    + ["segment"] * 2
    + ["none"] * 2
)
HOOK_TIMEOUT_S = 20.0  # a hook that has not fired by then: killed from outside instead


class Ground:
    """The GCS: every CAMERA_IMAGE_CAPTURED / trigger STATUSTEXT the daemons sent, across runs."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.captured: list[tuple[int, int, str]] = []  # (image_index, time_utc, file_url)
        self.texts: list[int] = []
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            with self.lock:
                if m.get_type() == "CAMERA_IMAGE_CAPTURED":
                    self.captured.append((m.image_index, m.time_utc, m.file_url))
                elif m.get_type() == "STATUSTEXT" and m.text.startswith("DINO trigger #"):
                    self.texts.append(int(m.text.split("#")[1].split()[0]))

    def snapshot(self) -> tuple[list, list]:
        with self.lock:
            return list(self.captured), list(self.texts)


def _config(tmp: Path, video: Path, port: int) -> Path:
    conf = tmp / "kill.toml"
    conf.write_text(f"""
[analysis]
rate_hz = 5.0
[predictor]
hidden = 32
layers = 1
window = 10
[surprise]
detector = "paper"
[extractor]
warmup = 5
sigma = 0.6
window_sec = 6.0
alpha = 1.0
refractory_sec = 1.0
[camera]
source = "{video}"
realtime = false
loop = true
[mavlink]
connection = "udpout:127.0.0.1:{port}"
wait_vehicle_s = 0.0
heartbeat_hz = 10.0
[uplink]
enabled = false
window_s = 1.5
[clips]
http_bind = "127.0.0.1"
http_port = 0
max_count = 8
[state]
dir = "{tmp / "state"}"
shutdown_timeout_s = 5.0
[logging]
status_interval_s = 0.0
""")
    return conf


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(1200)  # 26 daemon runs: 1.5 min on an idle 2-core box, 4-6 min loaded
def test_kill_9_at_random_points_loses_nothing_announced(tmp_path: Path) -> None:
    rng = random.Random(int(os.environ.get("DINO_KILL_SEED", "13")))
    video = make_video(tmp_path / "dive.mp4", seconds=8.0, fps=15, change_every_s=1.5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ground = Ground(port)
    conf = _config(tmp_path, video, port)
    server = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "kill_harness.py")],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        bufsize=1,
    )
    points = POINTS[:]
    rng.shuffle(points)
    delays = [0.5 * j / 7 for j in range(8)] + [0.0] * len(points)  # announce_plus: 0, 0.07, ..., 0.5 s
    rng.shuffle(delays)
    fired: list[str] = []  # the points whose hook fired (the others were killed from outside)
    t_start = time.monotonic()
    try:
        for k, point in enumerate(points):
            log = tmp_path / f"run{k:02d}.log"
            server.stdin.write(
                json.dumps(
                    {"conf": str(conf), "log": str(log), "point": point, "n": rng.randint(1, 3), "delay": delays.pop()}
                )
                + "\n"
            )
            pid = json.loads(server.stdout.readline())["pid"]
            limit = rng.uniform(0.5, 2.5) if point == "none" else HOOK_TIMEOUT_S
            done = _wait_exit(server, pid, limit)
            if done is None:
                os.kill(pid, signal.SIGKILL)
                done = json.loads(server.stdout.readline())
            else:
                fired.append(point)
            assert done["signal"] == signal.SIGKILL, (point, done, log.read_text()[-3000:])
            assert "Traceback" not in log.read_text(), log.read_text()[-3000:]
        kill_s = time.monotonic() - t_start
        # a last, clean run: the log opens, and the recovery answer tells the truth
        final_log = tmp_path / "final.log"
        server.stdin.write(json.dumps({"conf": str(conf), "log": str(final_log), "point": "none", "n": 0}) + "\n")
        pid = json.loads(server.stdout.readline())["pid"]
        _wait_for(lambda: "ready" in final_log.read_text(), 30.0)
        events_path = tmp_path / "state" / "events.jsonl"
        reader = EventLog(events_path)  # the daemon holds the lock: a read-only view
        assert reader.readonly
        records = {r.seq: r for r in reader.iter_records()}
        notes = list(reader.iter_notes())
        reader.close()
        states = {}
        for n in notes:
            if n.kind == "clip":
                states.setdefault(n.seq, []).append(n.state)
        lost = [s for s, st in states.items() if st[0] == "unavailable"]
        kept = [s for s, st in states.items() if st == ["written"] and Path(records[s].clip).is_file()]
        deleted = [s for s, st in states.items() if st[-1] == "deleted"]
        asks = deleted[:2] + kept[-2:]
        mark = len(ground.snapshot()[0])
        for seq in asks:
            ground.conn.mav.command_long_send(0, 0, 512, 0, 263, seq, 0, 0, 0, 0, 0)
        _wait_for(lambda: {s for s, _t, _u in ground.snapshot()[0][mark:]} >= set(asks), 10.0)
        answers = {s: u for s, _t, u in ground.snapshot()[0][mark:] if s in asks}
        os.kill(pid, signal.SIGTERM)
        done = json.loads(server.stdout.readline())
        assert done["rc"] == 0, final_log.read_text()[-3000:]
    finally:
        server.stdin.close()
        server.wait(10)
        server.stdout.close()
        ground.stop.set()
        ground.thread.join(2)

    captured, texts = ground.snapshot()
    log = EventLog(events_path, exclusive=True)
    records = {r.seq: r for r in log.iter_records()}
    notes = list(log.iter_notes())
    seqs = [r.seq for r in log.iter_records()]
    # 1. every trigger announced is in the log, with the times it was announced with, and no
    #    number was ever announced for two different triggers
    announced: dict[int, int] = {}
    for seq, t_utc, _url in captured:
        assert announced.setdefault(seq, t_utc) == t_utc, f"#{seq} announced for two triggers"
        assert seq in records and records[seq].time_utc_us == t_utc, seq
    assert set(texts) <= set(records)
    assert len(announced) >= 10, f"only {len(announced)} triggers announced: the test did not exercise much"
    # 2. numbers only grow; torn lines were cut and their numbers retired, never reused
    assert seqs == sorted(set(seqs))
    gaps = [n.seq for n in notes if n.kind == "gap"]
    # (an outside kill may tear a line too, rarely)
    assert fired.count("mid_line") <= len(gaps) <= fired.count("mid_line") + points.count("none")
    assert not set(gaps) & set(records)
    # 3. every clip has its fate in the log, and the file agrees with it
    fate: dict[int, list[str]] = {}
    for n in notes:
        if n.kind == "clip":
            fate.setdefault(n.seq, []).append(n.state)
    finished = 0  # clips the restart made from segments ("found on open")
    for seq, rec in records.items():
        if not rec.clip:
            continue
        st = fate.get(seq, ["(none)"])
        on_disk = Path(rec.clip).is_file()
        # nothing announced is lost: every clip with a URL was written (by its daemon or the restart)
        assert rec.file_url and st[0] == "written", (seq, st)
        finished += any(n.seq == seq and n.detail == "found on open" for n in notes)
        if on_disk:
            assert st == ["written"], (seq, st)
            with av.open(rec.clip) as c:
                assert sum(1 for _ in c.decode(video=0)) > 0
        else:
            assert st[-1] == "deleted", (seq, st)
        assert (log.get(seq).file_url != "") == on_disk, seq  # what a recovery request gets
    assert not list((tmp_path / "state" / "clips").glob("*.part"))
    assert not list((tmp_path / "state" / "clips").glob(".event_*.seg"))
    log.close()
    # 4. the live recovery answers of the last daemon said the same
    for seq in asks:
        assert (answers[seq] != "") == (seq in kept), (seq, answers[seq])
    assert not lost and kept, (lost, kept)
    print(
        f"{len(points)} kills ({len(fired)} at hooks: {sorted(set(fired))}) in {kill_s:.1f} s; "
        f"{len(announced)} triggers announced, {len(records)} logged, {len(gaps)} torn lines cut, "
        f"{finished} clips finished from segments on restart, 0 unavailable"
    )


def _wait_exit(server: subprocess.Popen, pid: int, limit: float) -> dict | None:
    """The child's exit report if it comes within ``limit`` seconds, else None."""
    import select

    end = time.monotonic() + limit
    while time.monotonic() < end:
        ready, _w, _x = select.select([server.stdout], [], [], 0.05)
        if ready:
            done = json.loads(server.stdout.readline())
            assert done["pid"] == pid
            return done
    return None


def _wait_for(cond, timeout_s: float) -> None:
    def met() -> bool:
        try:
            return bool(cond())
        except FileNotFoundError:  # the file it reads is not written yet
            return False

    wait_until(met, timeout_s, describe(cond))
