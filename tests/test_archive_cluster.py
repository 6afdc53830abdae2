"""The archive on a two-node Ray cluster on 127.0.0.1: ``ray start --head`` plus one worker node
joined with ``ray start --address``, both started and stopped here (``--block``: ending that
process stops the node's Ray processes, so nothing else on the machine is touched)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("ray")

from dino_explorer.companion.archive.executor import RayExecutor
from dino_explorer.companion.archive.runner import run_archive
from tests.archive_support import assert_equal_to_serial, config, make_dives, serial_replays
from tests.waiting import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]
RAY = Path(sys.executable).with_name("ray")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    def listening() -> bool:
        if proc.poll() is not None:
            raise RuntimeError(f"ray start exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return True
        except OSError:
            return False

    wait_until(listening, timeout_s, f"the Ray head listening on 127.0.0.1:{port}", poll_s=0.2)


def _node(*args: str, log: Path) -> subprocess.Popen[bytes]:
    common = [
        "--block",
        "--node-ip-address",
        "127.0.0.1",
        "--num-cpus",
        "1",
        "--object-store-memory",
        "100000000",
        "--dashboard-agent-listen-port",
        str(_free_port()),
        "--disable-usage-stats",
    ]
    with log.open("wb") as fh:
        return subprocess.Popen(
            [str(RAY), "start", *args, *common], stdout=fh, stderr=subprocess.STDOUT, start_new_session=True
        )


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)  # ray start --block stops what it started
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict[str, Path]]:
    """The dives and their serial replays, made before the cluster starts (which then is not kept idle)."""
    root = tmp_path_factory.mktemp("dives")
    return root, serial_replays(make_dives(root), tmp_path_factory.mktemp("serial"))


def _alive(*procs: subprocess.Popen[bytes], logs: Path) -> None:
    for proc, name in zip(procs, ("head", "worker"), strict=False):
        if proc.poll() is not None:
            tail = (logs / f"{name}.log").read_text(errors="replace")[-2000:]
            raise AssertionError(f"the Ray {name} node exited with {proc.returncode}:\n{tail}")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[tuple[str, Path, list[subprocess.Popen[bytes]]]]:
    logs = tmp_path_factory.mktemp("ray-logs")
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's socket paths must stay short
    port = _free_port()
    head = _node(
        "--head", "--port", str(port), "--include-dashboard", "false", "--temp-dir", temp, log=logs / "head.log"
    )
    worker = None
    try:
        _wait_port(port, head, 120)
        worker = _node("--address", f"127.0.0.1:{port}", log=logs / "worker.log")
        yield f"127.0.0.1:{port}", logs, [head, worker]
    finally:
        if worker is not None:
            _stop(worker)
        _stop(head)


def test_archive_on_a_head_and_a_worker_node_equals_serial_replay(reference, cluster, tmp_path_factory) -> None:
    root, serial = reference
    address, logs, procs = cluster
    _alive(*procs, logs=logs)
    ex = RayExecutor(address)
    try:
        import ray

        def joined() -> bool:  # the worker node joins after the driver may
            _alive(*procs, logs=logs)
            return sum(n["Alive"] for n in ray.nodes()) >= 2

        wait_until(joined, 120.0, "the worker node joined", poll_s=0.2)
        assert ray.cluster_resources().get("CPU") == 2.0
        out = tmp_path_factory.mktemp("archive")
        summary = run_archive([root], out, config(), ex, progress=False)
    finally:
        ex.close()
    status = {o["name"]: o["status"] for o in summary.outcomes}
    assert status == {"cutA": "done", "cutB": "done", "sim__dive": "done", "broken": "error", "truncated": "error"}
    assert assert_equal_to_serial(out, serial) >= 2
