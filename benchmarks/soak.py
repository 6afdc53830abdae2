"""Soak benchmark (not a CI test): the real daemon at real time on a looped dive, for minutes.

    nice -n 19 python -m dino_explorer.benchmarks.soak --minutes 60 --out soak.json

It generates a dive (textured scenes with an abrupt change every ``--change-every`` seconds,
so triggers keep coming), starts ``dino-explorer run`` on it in its own process (camera file
looped at real time -- with ``--fast`` as fast as the daemon goes, for many more triggers --
MAVLink to a vehicle played by this script, RTP uplink and HTTP clips on 127.0.0.1), and every
``--every`` seconds samples the daemon's RSS, open fds, threads, the state directory's disk use
and the trigger count. The vehicle side sends HEARTBEAT + ATTITUDE and, each sample, asks
MAV_CMD_REQUEST_MESSAGE for an old trigger and fetches a byte range of a clip, so the recovery
answer and the clip server are exercised throughout. At the end it stops the daemon with SIGTERM
and checks that every CAMERA_IMAGE_CAPTURED received is in the event log.

The result: a table on stdout, JSON (samples + summary) in ``--out``, rewritten after every
sample so an interrupted run still leaves its numbers. The summary's ``rss_slope_mib_per_h``
is a least-squares fit over the samples after the first fifth (start-up and warm-up excluded),
and ``rss_per_1000_triggers_mib`` the fit of RSS against the trigger count.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def make_dive(path: Path, seconds: float, fps: int, size: tuple[int, int], change_every_s: float) -> Path:
    """A drifting textured scene with an abrupt change every ``change_every_s`` (H.264 MP4)."""
    import av

    w, h = size
    rng = np.random.default_rng(0)

    def scene(k: int) -> np.ndarray:
        base = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
        tint = np.array([(k * 83) % 256, (k * 151) % 256, (k * 47) % 256], np.uint8)
        return (np.kron(base, np.ones((8, 8, 1), np.uint8)) // 2 + tint // 2).astype(np.uint8)

    with av.open(str(path), "w", format="mp4") as out:
        st = out.add_stream("libx264", rate=Fraction(fps))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"preset": "ultrafast", "crf": "20"}
        k, img = 0, scene(0)
        for i in range(int(seconds * fps)):
            if int(i / fps / change_every_s) != k:
                k = int(i / fps / change_every_s)
                img = scene(k)
            frame = av.VideoFrame.from_ndarray(np.roll(img, shift=i % 8, axis=1), format="rgb24")
            for p in st.encode(frame):
                out.mux(p)
        for p in st.encode(None):
            out.mux(p)
    return path


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_text(video: Path, state: Path, mav_port: int, rtp_port: int, http_port: int, fast: bool) -> str:
    return f"""
[analysis]
rate_hz = 5.0
[predictor]
hidden = 64
layers = 1
window = 20
[extractor]
warmup = 20
sigma = 0.6
window_sec = 6.0
alpha = 1.0
refractory_sec = 1.0
[camera]
source = "{video}"
loop = true
realtime = {"false" if fast else "true"}
[mavlink]
connection = "udpout:127.0.0.1:{mav_port}"
wait_vehicle_s = 5.0
[uplink]
host = "127.0.0.1"
port = {rtp_port}
window_s = 1.0
[clips]
http_bind = "127.0.0.1"
http_port = {http_port}
max_count = 100
[state]
dir = "{state}"
[logging]
status_interval_s = 60.0
"""


class Vehicle:
    """The autopilot and GCS side: HEARTBEAT + ATTITUDE out, triggers counted, recovery asked."""

    def __init__(self, port: int) -> None:
        import companion.mavlink  # noqa: F401, I001  (sets MAVLINK20 before pymavlink loads)
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.captured: dict[int, str] = {}  # image_index -> file_url, as announced
        self.recovered = self.denied = 0
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="vehicle", daemon=True)

    def _run(self) -> None:
        mav = self.conn.mav
        next_hb = next_att = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            # udpin: sends go to the daemon once its first packet came (dropped before)
            mav.srcSystem, mav.srcComponent = 1, 1
            if now >= next_hb:
                mav.heartbeat_send(12, 3, 0, 0, 4)  # MAV_TYPE_SUBMARINE, ARDUPILOTMEGA, ACTIVE
                next_hb = now + 1.0
            if now >= next_att:
                t = now % 60
                mav.attitude_send(int(now * 1000) & 0xFFFFFFFF, 0.05 * np.sin(t), 0.02, 0.1 * t % 6.28,
                                  0.01, 0.0, 0.02)
                next_att = now + 0.1
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "CAMERA_IMAGE_CAPTURED":
                    if msg.image_index in self.captured:
                        self.recovered += 1
                    self.captured[msg.image_index] = msg.file_url
                elif kind == "COMMAND_ACK" and msg.result != 0:
                    self.denied += 1

    def request(self, index: int) -> None:
        mav = self.conn.mav
        mav.srcSystem, mav.srcComponent = 255, 190
        mav.command_long_send(0, 0, 512, 0, 263, index, 0, 0, 0, 0, 0)

    def snapshot(self) -> dict[int, str]:
        with self._lock:
            return dict(self.captured)


def proc_stats(pid: int) -> dict[str, float]:
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    ticks = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[11:13]  # utime, stime
    return {"rss_mib": int(fields["VmRSS"].split()[0]) / 1024, "threads": int(fields["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd")),
            "cpu_s": round(sum(int(t) for t in ticks) / os.sysconf("SC_CLK_TCK"), 1)}


def disk_mib(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def fit(x: list[float], y: list[float]) -> float:
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 3 and max(x) > min(x) else float("nan")


def fetch_range(url: str) -> int:
    """Bytes 100-199 of a clip: 206 with exactly 100 bytes, or -1 (gone, refused)."""
    try:
        req = urllib.request.Request(url, headers={"Range": "bytes=100-199"})
        with urllib.request.urlopen(req, timeout=5) as r:
            return len(r.read()) if r.status == 206 else -1
    except OSError:
        return -1


def run(args: argparse.Namespace) -> dict:
    work = Path(args.work or tempfile.mkdtemp(prefix="dino-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    state = work / "state"
    video = make_dive(work / "dive.mp4", args.loop_seconds, 15, (160, 120), args.change_every)
    mav_port, rtp_port, http_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM), \
        free_port(socket.SOCK_STREAM)
    conf = work / "soak.toml"
    conf.write_text(config_text(video, state, mav_port, rtp_port, http_port, args.fast))
    rtp_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rtp_sink.bind(("127.0.0.1", rtp_port))
    rtp_sink.settimeout(0.2)
    threading.Thread(target=_drain, args=(rtp_sink,), name="rtp-sink", daemon=True).start()
    vehicle = Vehicle(mav_port)
    vehicle.thread.start()
    env = {k: v for k, v in os.environ.items() if not k.startswith("DINO_EXPLORER_")}
    log_path = work / "daemon.log"
    cmd = [sys.executable, "-c", "from companion.cli import entry; entry()", "-v", "run", "--config", str(conf)]
    with open(log_path, "w") as logf:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=logf, stderr=subprocess.STDOUT)
    samples: list[dict] = []
    t0 = time.monotonic()
    end = t0 + args.minutes * 60
    rng = random.Random(0)
    ranges_ok = ranges_gone = 0
    print(f"soak: daemon pid {proc.pid}, {args.minutes:g} min, state {state}, log {log_path}", flush=True)
    print(f"{'t_min':>6} {'rss_MiB':>8} {'fds':>4} {'thr':>4} {'disk_MiB':>8} {'triggers':>8} {'recv':>5} "
          f"{'cpu_s':>7}", flush=True)
    try:
        while time.monotonic() < end and proc.poll() is None:
            time.sleep(min(args.every, max(0.0, end - time.monotonic())))
            if proc.poll() is not None:
                break
            st = proc_stats(proc.pid)
            seen = vehicle.snapshot()
            if seen:
                vehicle.request(rng.choice(list(seen)))
                url = seen[rng.choice(list(seen))]
                if url:
                    n = fetch_range(url)
                    ranges_ok += n == 100
                    ranges_gone += n != 100
            from companion.eventlog import EventLog

            events = EventLog(state / "events.jsonl")  # read-only: the daemon holds the lock
            row = {"t_s": round(time.monotonic() - t0, 1), **st, "disk_mib": round(disk_mib(state), 2),
                   "triggers": events.count, "received": len(seen)}
            events.close()
            samples.append(row)
            print(f"{row['t_s'] / 60:6.1f} {row['rss_mib']:8.1f} {row['fds']:4d} {row['threads']:4d} "
                  f"{row['disk_mib']:8.2f} {row['triggers']:8d} {row['received']:5d} {row['cpu_s']:7.1f}", flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(_result(args, samples, vehicle, None, ranges_ok,
                                                             ranges_gone, cmd), indent=1))
    finally:
        rc = None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                rc = proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
        else:
            rc = proc.returncode
        time.sleep(0.5)
        vehicle.stop.set()
        vehicle.thread.join(2)
    result = _result(args, samples, vehicle, rc, ranges_ok, ranges_gone, cmd)
    from companion.eventlog import EventLog

    log = EventLog(state / "events.jsonl")
    logged = {r.seq for r in log.iter_records()}
    notes = [n.state for n in log.iter_notes()]
    log.close()
    missing = sorted(set(vehicle.snapshot()) - logged)
    result["summary"].update(logged=len(logged), announced_missing_from_log=missing,
                             clips_written=notes.count("written"), clips_unavailable=notes.count("unavailable"),
                             clips_deleted=notes.count("deleted"), daemon_rc=rc)
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


def _drain(sock: socket.socket) -> None:
    """The topside's RTP port: take and drop the uplink's packets."""
    while True:
        try:
            sock.recv(65536)
        except TimeoutError:
            continue
        except OSError:
            return


def _result(args, samples, vehicle, rc, ranges_ok, ranges_gone, cmd) -> dict:
    tail = samples[len(samples) // 5:]
    t_h = [s["t_s"] / 3600 for s in tail]
    first, last = (tail[0], tail[-1]) if tail else ({}, {})
    summary = {
        "minutes": args.minutes, "samples": len(samples),
        "rss_first_mib": first.get("rss_mib"), "rss_last_mib": last.get("rss_mib"),
        "rss_max_mib": max((s["rss_mib"] for s in samples), default=None),
        "rss_slope_mib_per_h": fit(t_h, [s["rss_mib"] for s in tail]),
        "rss_per_1000_triggers_mib": 1000 * fit([s["triggers"] for s in tail], [s["rss_mib"] for s in tail]),
        "fds_min_max": [min((s["fds"] for s in tail), default=0), max((s["fds"] for s in tail), default=0)],
        "threads_min_max": [min((s["threads"] for s in tail), default=0),
                            max((s["threads"] for s in tail), default=0)],
        "disk_last_mib": last.get("disk_mib"), "triggers": last.get("triggers"),
        "captured_received": len(vehicle.snapshot()), "recovery_answers": vehicle.recovered,
        "denied": vehicle.denied, "range_fetches_206": ranges_ok, "range_fetches_failed": ranges_gone,
        "daemon_rc": rc,
    }
    return {"command": " ".join(["python -m dino_explorer.benchmarks.soak", *sys.argv[1:]]), "daemon": cmd,
            "summary": summary, "samples": samples}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dino_explorer.benchmarks.soak", description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=60.0, help="how long the daemon runs (default 60)")
    p.add_argument("--every", type=float, default=30.0, help="seconds between samples (default 30)")
    p.add_argument("--change-every", type=float, default=4.0, help="scene change period, s (default 4)")
    p.add_argument("--loop-seconds", type=float, default=60.0, help="length of the looped dive, s (default 60)")
    p.add_argument("--work", type=Path, default=None, help="working directory (default: a new temp dir)")
    p.add_argument("--out", type=Path, default=None, help="write the samples and summary as JSON")
    p.add_argument("--fast", action="store_true",
                   help="play the dive as fast as the daemon can (camera.realtime = false): many more "
                        "triggers per minute, to see whether memory follows their number")
    args = p.parse_args(argv)
    if not (args.minutes > 0 and args.every > 0 and args.change_every > 0 and args.loop_seconds > 0):
        p.error("--minutes, --every, --change-every and --loop-seconds must be > 0")
    os.nice(max(0, 19 - os.nice(0)))  # never compete with anything else (the daemon inherits it)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the daemon too (run's finally)
    res = run(args)
    print(json.dumps(res["summary"], indent=1))
    return 0 if res["summary"]["daemon_rc"] == 0 and not res["summary"]["announced_missing_from_log"] else 1


if __name__ == "__main__":
    sys.exit(main())
