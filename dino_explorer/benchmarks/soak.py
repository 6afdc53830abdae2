"""Fault-soak benchmark (not a CI test): the real daemon at real time on a looped dive, for an
hour by default, with faults injected on loopback (dino_explorer/benchmarks/soak_faults.py).

    nice -n 19 python -m dino_explorer.benchmarks.soak --minutes 60 --out soak.json
    nice -n 19 python -m dino_explorer.benchmarks.soak --minutes 5 --faults none   # the plain soak

Faults (``--faults``, default all; each on for a part of every cycle, staggered): ``flood``
(``--flood-rate`` junk / bad-CRC / NaN / foreign-system packets per second), ``link`` (the
vehicle goes silent), ``camera`` (the camera is an MPEG-TS/UDP stream from ``ffmpeg``, paused
with SIGSTOP), ``slow`` (dripping HTTP clients against the clip server) and ``disk`` (the state
directory on a ``--disk-mb`` tmpfs that a file fills and empties; root only). Each sample row
gives what was announced (CAMERA_IMAGE_CAPTURED received), logged, recoverable (announced and in
the log: MAV_CMD_REQUEST_MESSAGE can re-send it) and lost (announced but not logged, or announced
with a URL whose clip ended unavailable: must be 0), the longest gap between the daemon's
HEARTBEATs, RSS, fds and threads.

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
import atexit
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
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent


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


def config_text(
    video: Path | str,
    state: Path,
    mav_port: int,
    rtp_port: int,
    http_port: int,
    fast: bool,
    max_bytes: int = 2_000_000_000,
) -> str:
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
first_frame_timeout_s = 300.0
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
http_timeout_s = 3.0
max_count = 100
max_bytes = {max_bytes}
[state]
dir = "{state}"
[logging]
status_interval_s = 60.0
"""


class Vehicle:
    """The autopilot and GCS side: HEARTBEAT + ATTITUDE out, triggers counted, recovery asked."""

    def __init__(self, port: int) -> None:
        import dino_explorer.companion.mavlink  # noqa: F401, I001  (sets MAVLINK20 before pymavlink loads)
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
        self.captured: dict[int, str] = {}  # image_index -> file_url, as announced
        self.recovered = self.denied = 0
        self.silent: Any = None  # a Schedule: while on, the vehicle sends nothing (a link drop)
        self.last_hb: float | None = None  # when the daemon's last HEARTBEAT came
        self.gap_max = 0.0  # the longest gap between them since the last sample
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
            quiet = self.silent is not None and self.silent.on
            if quiet:
                next_hb = next_att = now + 0.05
            if now >= next_hb:
                mav.heartbeat_send(12, 3, 0, 0, 4)  # MAV_TYPE_SUBMARINE, ARDUPILOTMEGA, ACTIVE
                next_hb = now + 1.0
            if now >= next_att:
                t = now % 60
                mav.attitude_send(int(now * 1000) & 0xFFFFFFFF, 0.05 * np.sin(t), 0.02, 0.1 * t % 6.28, 0.01, 0.0, 0.02)
                next_att = now + 0.1
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "HEARTBEAT" and msg.get_srcComponent() != 101:  # the daemon's own, not its camera's
                    t = time.monotonic()
                    if self.last_hb is not None:
                        self.gap_max = max(self.gap_max, t - self.last_hb)
                    self.last_hb = t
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

    def take_gap(self) -> float:
        """The longest HEARTBEAT gap since the last call (up to now, for a daemon gone quiet)."""
        with self._lock:
            now_gap = time.monotonic() - self.last_hb if self.last_hb is not None else 0.0
            gap, self.gap_max = max(self.gap_max, now_gap), 0.0
            return gap

    def daemon_addr(self) -> tuple[str, int] | None:
        """Where the daemon's packets come from (pymavlink's udpin keeps its senders in ``clients``)."""
        clients = getattr(self.conn, "clients", None) or ()
        return next(iter(clients), None)


def proc_stats(pid: int) -> dict[str, float]:
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    ticks = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[11:13]  # utime, stime
    return {
        "rss_mib": int(fields["VmRSS"].split()[0]) / 1024,
        "threads": int(fields["Threads"]),
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
        "cpu_s": round(sum(int(t) for t in ticks) / os.sysconf("SC_CLK_TCK"), 1),
    }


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


FAULTS = ("flood", "link", "camera", "slow", "disk")


def account(state: Path, seen: dict[int, str]) -> dict[str, Any]:
    """Announced / logged / recoverable / lost, from the event log (a read-only view)."""
    from dino_explorer.companion.eventlog import EventLog

    with EventLog(state / "events.jsonl") as log:
        logged = {r.seq for r in log.iter_records()}
        fate: dict[int, str] = {}
        for n in log.iter_notes():
            if n.kind == "clip":
                fate.setdefault(n.seq, n.state)  # the first: written or unavailable
    missing = sorted(set(seen) - logged)
    unavailable = sorted(s for s, url in seen.items() if url and fate.get(s) == "unavailable")
    return {
        "announced": len(seen),
        "logged": len(logged),
        "recoverable": len(set(seen) & logged),
        "lost": len(missing) + len(unavailable),
        "lost_seqs": missing + unavailable,
        "clips_written": sum(1 for v in fate.values() if v == "written"),
    }


def run(args: argparse.Namespace) -> dict:
    from dino_explorer.benchmarks.soak_faults import (
        CameraFeed,
        DiskFiller,
        Flood,
        Schedule,
        SlowClients,
        mount_tmpfs,
        umount,
    )

    work = Path(args.work or tempfile.mkdtemp(prefix="dino-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    state = work / "state"
    faults = set(FAULTS if args.faults == "all" else [] if args.faults == "none" else args.faults.split(","))
    notes: list[str] = []
    mounted = False
    if "disk" in faults:
        mounted = mount_tmpfs(state, args.disk_mb)
        if mounted:
            atexit.register(umount, state)  # also when the run fails
        if not mounted:
            faults.discard("disk")
            notes.append("disk: no tmpfs (needs root): fault off")
    video = make_dive(work / "dive.mp4", args.loop_seconds, 15, (160, 120), args.change_every)
    mav_port, rtp_port, http_port, cam_port = (
        free_port(socket.SOCK_DGRAM),
        free_port(socket.SOCK_DGRAM),
        free_port(socket.SOCK_STREAM),
        free_port(socket.SOCK_DGRAM),
    )
    cycle = args.fault_cycle
    t_start = time.monotonic()
    sched = {
        f: Schedule(cycle, cycle * 0.2, offset_s=cycle * (0.2 + 0.15 * k), t0=t_start) for k, f in enumerate(FAULTS)
    }
    feed = None
    source: Path | str = video
    if "camera" in faults:
        try:
            feed = CameraFeed(video, cam_port, sched["camera"], work / "ffmpeg.log")
            source = f"udp://127.0.0.1:{cam_port}?overrun_nonfatal=1&fifo_size=100000"
        except RuntimeError as exc:
            faults.discard("camera")
            notes.append(f"camera: {exc}")
    max_bytes = (args.disk_mb << 20) // 2 if mounted else 2_000_000_000
    conf = work / "soak.toml"
    conf.write_text(config_text(source, state, mav_port, rtp_port, http_port, args.fast, max_bytes))
    rtp_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rtp_sink.bind(("127.0.0.1", rtp_port))
    rtp_sink.settimeout(0.2)
    threading.Thread(target=_drain, args=(rtp_sink,), name="rtp-sink", daemon=True).start()
    vehicle = Vehicle(mav_port)
    if "link" in faults:
        vehicle.silent = sched["link"]
    vehicle.thread.start()
    env = {k: v for k, v in os.environ.items() if not k.startswith("DINO_EXPLORER_")}
    log_path = work / "daemon.log"
    cmd = [
        sys.executable,
        "-c",
        "from dino_explorer.companion.cli import entry; entry()",
        "-v",
        "run",
        "--config",
        str(conf),
    ]
    with open(log_path, "w") as logf:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=logf, stderr=subprocess.STDOUT)
    rng = random.Random(0)

    def any_url() -> str:
        seen = vehicle.snapshot()
        urls = [u for u in seen.values() if u]
        return rng.choice(urls) if urls else ""

    injectors: list[Any] = []
    if "flood" in faults:
        injectors.append(Flood(vehicle.daemon_addr, args.flood_rate, sched["flood"]))
    if "slow" in faults:
        injectors.append(SlowClients(http_port, 12, sched["slow"], any_url))
    if "disk" in faults:
        injectors.append(DiskFiller(state, sched["disk"]))
    for inj in injectors:
        inj.start()
    samples: list[dict] = []
    t0 = time.monotonic()
    end = t0 + args.minutes * 60
    ranges_ok = ranges_gone = 0
    print(
        f"soak: daemon pid {proc.pid}, {args.minutes:g} min, faults {','.join(sorted(faults)) or 'none'} "
        f"(each on {0.2 * cycle:.0f} s of every {cycle:.0f} s), state {state}, log {log_path}",
        flush=True,
    )
    for n in notes:
        print(f"soak: {n}", flush=True)
    print(
        f"{'t_min':>6} {'rss_MiB':>8} {'fds':>4} {'thr':>4} {'disk_MiB':>8} {'announced':>9} {'logged':>6} "
        f"{'recoverable':>11} {'lost':>4} {'hb_gap_s':>8} {'cpu_s':>7}  faults_on",
        flush=True,
    )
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
                    got = fetch_range(url)
                    ranges_ok += got == 100
                    ranges_gone += got != 100
            acc = account(state, seen) if (state / "events.jsonl").exists() else account_empty()
            on = ",".join(f for f in sorted(faults) if sched[f].on)
            row = {
                "t_s": round(time.monotonic() - t0, 1),
                **st,
                "disk_mib": round(disk_mib(state), 2),
                **{k: v for k, v in acc.items() if k != "lost_seqs"},
                "hb_gap_s": round(vehicle.take_gap(), 2),
                "faults_on": on,
            }
            samples.append(row)
            print(
                f"{row['t_s'] / 60:6.1f} {row['rss_mib']:8.1f} {row['fds']:4d} {row['threads']:4d} "
                f"{row['disk_mib']:8.2f} {row['announced']:9d} {row['logged']:6d} {row['recoverable']:11d} "
                f"{row['lost']:4d} {row['hb_gap_s']:8.2f} {row['cpu_s']:7.1f}  {on or '-'}",
                flush=True,
            )
            if args.out:
                Path(args.out).write_text(
                    json.dumps(_result(args, samples, vehicle, None, ranges_ok, ranges_gone, cmd), indent=1)
                )
    finally:
        for inj in injectors:
            inj.stop.set()
        for inj in injectors:
            inj.join(5)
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
        if feed is not None:
            feed.close()
        time.sleep(0.5)
        vehicle.stop.set()
        vehicle.thread.join(2)
    result = _result(args, samples, vehicle, rc, ranges_ok, ranges_gone, cmd)
    acc = account(state, vehicle.snapshot())
    counts = {
        type(i).__name__: {k: v for k, v in vars(i).items() if isinstance(v, int) and not k.startswith("_")}
        for i in injectors
    }
    if feed is not None:
        counts["CameraFeed"] = {"drops": feed.drops}
    result["summary"].update(
        logged=acc["logged"],
        announced=acc["announced"],
        recoverable=acc["recoverable"],
        lost=acc["lost"],
        announced_missing_from_log=acc["lost_seqs"],
        clips_written=acc["clips_written"],
        daemon_rc=rc,
        faults=sorted(faults),
        notes=notes,
        hb_gap_max_s=max((r["hb_gap_s"] for r in samples), default=None),
        injected=counts,
    )
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


def account_empty() -> dict[str, Any]:
    return {"announced": 0, "logged": 0, "recoverable": 0, "lost": 0, "lost_seqs": [], "clips_written": 0}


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
    tail = samples[len(samples) // 5 :]
    t_h = [s["t_s"] / 3600 for s in tail]
    first, last = (tail[0], tail[-1]) if tail else ({}, {})
    summary = {
        "minutes": args.minutes,
        "samples": len(samples),
        "rss_first_mib": first.get("rss_mib"),
        "rss_last_mib": last.get("rss_mib"),
        "rss_max_mib": max((s["rss_mib"] for s in samples), default=None),
        "rss_slope_mib_per_h": fit(t_h, [s["rss_mib"] for s in tail]),
        "rss_per_1000_triggers_mib": 1000 * fit([s["logged"] for s in tail], [s["rss_mib"] for s in tail]),
        "fds_min_max": [min((s["fds"] for s in tail), default=0), max((s["fds"] for s in tail), default=0)],
        "threads_min_max": [min((s["threads"] for s in tail), default=0), max((s["threads"] for s in tail), default=0)],
        "disk_last_mib": last.get("disk_mib"),
        "triggers": last.get("logged"),
        "captured_received": len(vehicle.snapshot()),
        "recovery_answers": vehicle.recovered,
        "denied": vehicle.denied,
        "range_fetches_206": ranges_ok,
        "range_fetches_failed": ranges_gone,
        "daemon_rc": rc,
    }
    return {
        "command": " ".join(["python -m dino_explorer.benchmarks.soak", *sys.argv[1:]]),
        "daemon": cmd,
        "summary": summary,
        "samples": samples,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dino_explorer.benchmarks.soak", description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=60.0, help="how long the daemon runs (default 60)")
    p.add_argument("--every", type=float, default=30.0, help="seconds between samples (default 30)")
    p.add_argument("--change-every", type=float, default=4.0, help="scene change period, s (default 4)")
    p.add_argument("--loop-seconds", type=float, default=60.0, help="length of the looped dive, s (default 60)")
    p.add_argument("--work", type=Path, default=None, help="working directory (default: a new temp dir)")
    p.add_argument("--out", type=Path, default=None, help="write the samples and summary as JSON")
    p.add_argument("--faults", default="all", help=f"all, none or a comma list of {','.join(FAULTS)} (default all)")
    p.add_argument(
        "--fault-cycle",
        type=float,
        default=60.0,
        help="seconds of one fault cycle: each fault is on for a fifth of it, staggered (default 60)",
    )
    p.add_argument("--flood-rate", type=float, default=2000.0, help="flood packets per second (default 2000)")
    p.add_argument("--disk-mb", type=int, default=48, help="size of the state directory's tmpfs (default 48)")
    p.add_argument(
        "--fast",
        action="store_true",
        help="play the dive as fast as the daemon can (camera.realtime = false): many more "
        "triggers per minute, to see whether memory follows their number",
    )
    args = p.parse_args(argv)
    if not (
        args.minutes > 0
        and args.every > 0
        and args.change_every > 0
        and args.loop_seconds > 0
        and args.fault_cycle > 0
        and args.flood_rate > 0
        and args.disk_mb > 0
    ):
        p.error(
            "--minutes, --every, --change-every, --loop-seconds, --fault-cycle, --flood-rate and --disk-mb must be > 0"
        )
    bad = set(args.faults.split(",")) - set(FAULTS) if args.faults not in ("all", "none") else set()
    if bad:
        p.error(f"--faults: unknown {', '.join(sorted(bad))}; choose from {', '.join(FAULTS)}")
    os.nice(max(0, 19 - os.nice(0)))  # never compete with anything else (the daemon inherits it)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the daemon too (run's finally)
    res = run(args)
    print(json.dumps(res["summary"], indent=1))
    return 0 if res["summary"]["daemon_rc"] == 0 and res["summary"]["lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
