"""The DINO MAVProxy module: its bookkeeping (pure), and the real MAVProxy from PyPI running it.

The integration test starts the project's simulated vehicle (its router forwards like
ArduPilot's and drops the first copy of chosen image indices), the daemon on the vehicle's
companion link and ``mavproxy.py`` on its ground link, with ``module load
dino_explorer.ground.mavproxy_dino`` and commands typed into MAVProxy's standard input (a pipe).
The trigger lines MAVProxy prints must be exactly the daemon's event log.
"""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from dino_explorer.ground.dino_console import (
    DinoState,
    parse_trigger_text,
    trigger_line,
    utc_text,
)
from dino_explorer.ground.gaps import IndexTracker
from tests.ports import free_rtp_port, free_udp_ports
from tests.waiting import eventually, holds, wait_until

# a request's answer through a router (the sim's or ArduSub's) is back within this: the daemon
# answers at once, and each router forwards within its loop's period
ROUTE_S = 1.0
PROMPT_RE = re.compile(r"^([A-Z0-9_]+> )+")  # "MAV> ", then the mode: "MANUAL> "
LINE_RE = re.compile(
    r"^DINO trigger #(\d+) t=([\d.]+)s utc=(\S+) S=(\S+) thr=(\S+) image=(\d+) clip=(\S+)( \(recovered\))?$"
)


def capture(index: int, t_ms: int = 1000, url: str = "http://h/e.mp4", utc: int = 1_765_000_000_000_000):
    return SimpleNamespace(
        image_index=index,
        time_boot_ms=t_ms,
        time_utc=utc,
        file_url=url.encode(),
        get_srcSystem=lambda: 1,
        get_srcComponent=lambda: 105,
    )


def test_trigger_text_parsing_and_lines() -> None:
    t = parse_trigger_text("DINO trigger #12 S=3.512 thr=2.25")
    assert t is not None and (t.index, t.score, t.threshold) == (12, "3.512", "2.25")
    for bad in [
        "DINO trigger #x S=1 thr=2",
        "DINO trigger #99999999999 S=1 thr=2",
        "DINO trigger #1 S=1",
        "DINO camera stalled",
        "",
    ]:
        assert parse_trigger_text(bad) is None, bad
    assert utc_text(1_765_000_000_123_000) == "2025-12-06T05:46:40.123Z"
    assert utc_text(0) == "-" and utc_text(10**30) == "-"
    st = DinoState(IndexTracker())
    st.on_text("DINO trigger #4 S=3.5 thr=2", 0.0)
    line = st.on_capture(capture(4, 12_345), 0.01)
    assert line == trigger_line(st.captures[4], st.texts[4], False)
    m = LINE_RE.match(line)
    assert m and m.group(1) == "4" and m.group(2) == "12.345" and (m.group(4), m.group(5)) == ("3.5", "2")
    assert st.on_capture(capture(4, 12_345), 0.02) is None  # a second copy prints nothing


def test_gaps_are_requested_after_the_grace_and_bounded() -> None:
    st = DinoState(IndexTracker(max_tries=2, retry_s=1.0), grace_s=1.5)
    assert st.due(0.0) == []  # nothing heard yet
    st.on_capture(capture(5), 0.0)  # joined at #5: older ones are not asked for by themselves
    st.on_text("DINO trigger #6 S=1 thr=1", 0.1)
    assert st.due(0.2) == []  # its capture may still be on the way
    assert st.due(1.7) == [6]  # 1.5 s late: ask
    st.on_capture(capture(8), 1.8)  # a gap: 7 is missing
    assert st.due(1.9) == [7]
    assert st.due(2.8) == [6] and st.due(3.0) == [7]  # retried 1 s apart, at most max_tries
    assert st.due(10.0) == [] and st.tracker.lost == {6, 7}
    line = st.on_capture(capture(2), 11.0)  # an old one asked for by hand still prints
    assert line is not None and "#2 " in line
    st.on_value("SURPRISE", float("nan"), 11.0)
    st.on_value("SURPRISE", 2.5, 11.0)
    st.on_value("SURP_THR", float("inf"), 11.0)
    assert st.surprise == 2.5 and st.threshold is None
    assert st.on_capture(capture(-3), 11.0) is None and st.dropped == 1
    assert "missing=[6,7]" in st.status_line(12.0) and "S=2.5" in st.status_line(12.0)


# ---------------------------------------------------------------------------- integration


def mavproxy_script() -> Path | None:
    pytest.importorskip("MAVProxy", reason="MAVProxy is not installed (pip install -e '.[ground]')")
    found = Path(sys.executable).with_name("mavproxy.py")
    return found if found.is_file() else (Path(p) if (p := shutil.which("mavproxy.py")) else None)


class Console:
    """``mavproxy.py`` as a subprocess: stdin a pipe for commands, stdout read by a thread."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        env = dict(
            os.environ,
            PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]),
        )
        self.proc = subprocess.Popen(
            args,
            cwd=cwd,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            # input() writes its prompt to stdout without a newline: strip it from the next line
            self.lines.append(PROMPT_RE.sub("", line.rstrip("\n")))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pred, timeout_s: float) -> list[str]:
        """The lines that ``pred`` accepts, once there are any (none: at ``timeout_s`` or the exit)."""

        def hits() -> list[str]:
            return [ln for ln in list(self.lines) if pred(ln)]

        eventually(lambda: hits() or self.proc.poll() is not None, timeout_s)  # callers assert, with the output
        return hits()

    def close(self, timeout_s: float = 15.0) -> int:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()  # EOF: MAVProxy's input loop ends the session
        except OSError:
            pass
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            return -9
        finally:
            self._reader.join(5)


def trigger_lines(lines: list[str]) -> dict[int, re.Match]:
    out: dict[int, re.Match] = {}
    for ln in lines:
        m = LINE_RE.match(ln.strip())
        if m:
            assert int(m.group(1)) not in out, f"trigger #{m.group(1)} printed twice"
            out[int(m.group(1))] = m
    return out


def check_lines(lines: list[str], recs: list) -> None:
    """One printed line per logged trigger, each field as in the event log."""
    printed = trigger_lines(lines)
    assert sorted(printed) == [r.seq for r in recs], (sorted(printed), lines[-30:])
    for rec in recs:
        m = printed[rec.seq]
        assert m.group(2) == f"{rec.time_boot_ms / 1000.0:.3f}"
        assert (m.group(4), m.group(5)) == (f"{rec.score:.4g}", f"{rec.threshold:.4g}")
        assert int(m.group(6)) == rec.seq and m.group(7) == (rec.file_url or "-")
        assert m.group(3) == utc_text(rec.time_utc_us)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_real_mavproxy_session_prints_the_event_log(tmp_path: Path) -> None:
    script = mavproxy_script()
    if script is None:
        pytest.skip("mavproxy.py not found next to the Python interpreter or on PATH")
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.companion.eventlog import EventLog
    from dino_explorer.sim.vehicle import Vehicle, VehicleConfig
    from dino_explorer.sim.world import World, load_scenario
    from tests.daemon_support import (
        ListSource,
        daemon_config,
        make_video,
        video_frames,
        wait_analysis,
    )

    gcs_port, comp_port = free_udp_ports(2)
    video_port = free_rtp_port()
    video = make_video(tmp_path / "dive.mp4", seconds=15.0, fps=10, change_every_s=2.0)
    # the vehicle's camera is never started (the daemon reads the MP4 itself); giving it the MP4
    # spares rendering the world's frames ahead
    world = World(seed=1, minutes=0.25, scenario=load_scenario(None), width=96, height=64, fps=10.0)
    vehicle = Vehicle(
        VehicleConfig(
            gcs_url=f"udpout:127.0.0.1:{gcs_port}",
            companion_url=f"udpout:127.0.0.1:{comp_port}",
            video=video,
            width=96,
            height=64,
            fps=10.0,
            video_port=video_port,
            sdp_path=None,
            auto_camera=False,
            drop_image_indices=(0, 1),
            linger_s=0.2,
        ),
        world,
    )
    # frames as fast as the analysis takes them, stamped with the video's own times, and no
    # telemetry cue: the same triggers on a loaded machine as on an idle one (#0 at 2.0 s, #1 at
    # 10.2 s with the 3 s threshold window)
    cfg = daemon_config(
        tmp_path,
        video,
        mavlink={
            "enabled": True,
            "connection": f"udpin:127.0.0.1:{comp_port}",
            "wait_vehicle_s": 5.0,
            "telemetry": False,
        },
        uplink={"window_s": 1.0},
        analysis={"rate_hz": 5.0, "when_behind": "wait"},
        extractor={"window_sec": 3.0},
    )
    daemon = Daemon(cfg, ListSource(video_frames(video), fps=10, realtime=False))
    stops = {"vehicle": threading.Event(), "daemon": threading.Event()}
    vehicle.start()
    threads = [
        threading.Thread(target=vehicle.run, args=(stops["vehicle"],), daemon=True),
        threading.Thread(target=daemon.run, args=(stops["daemon"],), daemon=True),
    ]
    console = Console(
        [
            sys.executable,
            str(script),
            f"--master=udpin:127.0.0.1:{gcs_port}",
            "--no-state",
            "--default-modules=",
            "--cmd=module load dino_explorer.ground.mavproxy_dino; dino set autorequest 0",
        ],
        tmp_path,
    )
    try:
        assert console.wait_for(lambda ln: "Loaded module dino_explorer.ground.mavproxy_dino" in ln, 30.0), (
            console.lines
        )
        for t in threads:
            t.start()
        wait_until(lambda: daemon.services.vehicle.link.link_up, 20.0, "the daemon sees the vehicle")
        src = daemon.services.camera
        src.release.set()
        wait_until(lambda: src.delivered >= len(src._frames), 30.0, "every frame delivered")
        wait_analysis(daemon)  # every trigger logged and sent; the loop below waits for them at MAVProxy
        log = EventLog(tmp_path / "state" / "events.jsonl")
        recs = list(log.iter_records())
        n = len(recs)
        assert n >= 2, f"expected at least two triggers (scene changes every 2 s), got {n}"

        # the router dropped #0 and #1: the module, told not to ask by itself, reports them missing
        # (their STATUSTEXTs came through: the captures are late)
        want = f"triggers={n - 2} missing=[0,1] "
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not any(want in ln for ln in console.lines):
            console.send("dino status")  # again until the last trigger made it through the router
            console.wait_for(lambda ln: want in ln, 2.0)
        status = [ln for ln in console.lines if ln.startswith("DINO S=")]
        assert status and want in status[-1], "\n".join(console.lines)
        assert re.search(r"S=[-\d.e]+ thr=[-\d.e]+", status[-1]), status[-1]
        console.send("dino request 0")  # by hand ...
        assert console.wait_for(lambda ln: ln.startswith("DINO trigger #0 ") and ln.endswith("(recovered)"), 10.0)
        console.send("dino set autorequest 1")  # ... and by itself
        assert console.wait_for(lambda ln: ln.startswith("DINO trigger #1 ") and ln.endswith("(recovered)"), 10.0)
        assert console.wait_for(lambda ln: "DINO: trigger #1 missing, requesting it" in ln, 1.0)

        check_lines(console.lines, recs)

        # the clips: the list, and one download equal to the daemon's file
        console.send("dino clips")
        assert console.wait_for(lambda ln: ln.startswith(f"DINO clip #{n - 1} http://127.0.0.1:"), 10.0)
        console.send("dino get 0")
        saved = console.wait_for(lambda ln: ln.startswith("DINO clip #0 saved: "), 30.0)
        assert saved, console.lines[-20:]
        got = tmp_path / "dino_clips" / "event_000000.mp4"
        assert got.read_bytes() == Path(recs[0].clip).read_bytes()
        console.send("dino request nope")
        assert console.wait_for(lambda ln: "need one image index" in ln, 5.0)
        log.close()
    finally:
        rc = console.close()
        for s in stops.values():
            s.set()
        for t in threads:
            if t.is_alive():
                t.join(20.0)
        vehicle.close()
    # EOF on stdin ends the session; mavproxy.py exits 1 after every clean shutdown (its last line)
    assert rc == 1 and "Unloading module dino" in console.lines, console.lines[-20:]
    assert not any("Traceback" in ln for ln in console.lines), "\n".join(console.lines)


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_real_mavproxy_through_ardusub(tmp_path: Path) -> None:
    """MAVProxy on the real autopilot's SERIAL0, the daemon on SERIAL1: ArduSub routes it all."""
    script = mavproxy_script()
    if script is None:
        pytest.skip("mavproxy.py not found next to the Python interpreter or on PATH")
    from dino_explorer.sim.ardusub import ArduSub, find_binary

    binary, why = find_binary()
    if binary is None:
        pytest.skip(why)
    from dino_explorer.companion.daemon import Daemon
    from dino_explorer.companion.eventlog import EventLog
    from tests.daemon_support import (
        ListSource,
        daemon_config,
        make_video,
        video_frames,
        wait_analysis,
    )

    video = make_video(tmp_path / "dive.mp4", seconds=15.0, fps=10, change_every_s=2.0)
    with ArduSub(binary, tmp_path / "sitl") as sitl:
        # MAVProxy first: SERIAL0 waits for its first client before the autopilot's loop runs
        console = Console(
            [
                sys.executable,
                str(script),
                f"--master=tcp:127.0.0.1:{sitl.gcs_port}",
                "--no-state",
                "--default-modules=",
                "--cmd=module load dino_explorer.ground.mavproxy_dino",
            ],
            tmp_path,
        )
        stop = threading.Event()
        th = None
        try:
            assert console.wait_for(lambda ln: "Loaded module dino_explorer.ground.mavproxy_dino" in ln, 30.0)
            sitl.wait_listening(sitl.companion_port)
            cfg = daemon_config(
                tmp_path,
                video,
                mavlink={
                    "enabled": True,
                    "connection": f"tcp:127.0.0.1:{sitl.companion_port}",
                    "wait_vehicle_s": 20.0,
                    "telemetry": False,
                },
                uplink={"window_s": 1.0},
                analysis={"rate_hz": 5.0, "when_behind": "wait"},
                extractor={"window_sec": 3.0},
            )  # as above: the same two triggers every run
            daemon = Daemon(cfg, ListSource(video_frames(video), fps=10, realtime=False))
            th = threading.Thread(target=daemon.run, args=(stop,), daemon=True)
            th.start()
            wait_until(lambda: daemon.services.vehicle.link.link_up, 30.0, "the daemon sees the autopilot")
            src = daemon.services.camera
            src.release.set()
            wait_until(lambda: src.delivered >= len(src._frames), 30.0, "every frame delivered")
            wait_analysis(daemon)
            log = EventLog(tmp_path / "state" / "events.jsonl")
            recs = list(log.iter_records())
            log.close()
            assert len(recs) >= 2, f"expected triggers from the scene changes, got {len(recs)}"
            last = recs[-1].seq
            assert console.wait_for(lambda ln: ln.startswith(f"DINO trigger #{last} "), 10.0), console.lines[-20:]
            check_lines(console.lines, recs)
            assert "Detected vehicle 1:192 on link 0" in console.lines  # routed by the autopilot
            console.send("dino request 0")  # answered through the autopilot, a copy: not printed again
            assert console.wait_for(lambda ln: ln == "DINO: requested trigger #0 from 1/192", 5.0)
            console.send("dino status")
            status = console.wait_for(lambda ln: ln.startswith("DINO S="), 10.0)
            assert status and f"triggers={len(recs)} missing=[] lost=0" in status[-1], status
            assert re.search(r"S=[-\d.e]+ thr=[-\d.e]+", status[-1]), status[-1]
            # the answer to the request, a copy, comes back through the autopilot: never printed
            holds(
                lambda: (
                    sum(ln.startswith("DINO trigger #0 ") for ln in list(console.lines)) == 1
                    and not any("request refused" in ln for ln in list(console.lines))
                ),
                ROUTE_S,
                "trigger #0 printed once, no refusal",
            )
            check_lines(console.lines, recs)
            assert not any("request refused" in ln for ln in console.lines)
        finally:
            rc = console.close()
            stop.set()
            if th is not None:
                th.join(20.0)
    assert rc == 1 and "Unloading module dino" in console.lines, console.lines[-20:]
    assert not any("Traceback" in ln for ln in console.lines), "\n".join(console.lines)
