"""The BlueOS extension (blueos/): the Dockerfile's labels against BlueOS's own schema, the profile
against BlueOS's ports, and the entry point run outside a container against a router peer.

The schema, reproduced from BlueOS's sources (bluerobotics/BlueOS 8e16119, BlueOS-Extensions-Repository
864008d, read with the search tool's fetch):
- Kraken reads the labels ``version``, ``type``, ``readme``, ``requirements`` as strings,
  ``permissions`` with ``json.loads`` (``_normalize_permissions``), ``authors``, ``company``,
  ``links`` as JSON (core/services/kraken/extension/extension.py, ``_metadata_from_labels``);
- the repository's consolidation reads ``links`` (website / support / docs popped out), ``tags``,
  ``company`` (or ``maintainer``), ``permissions``, ``readme`` (``{tag}`` replaced by the tag, the
  file fetched as text/plain) and ``type`` into ``ExtensionVersion``; ``filter_tags`` keeps at most
  10 lower-case alphanumeric-with-dashes tags; the version tag must be semver
  (blueos_repository/extension/extension.py ``__create_version_from_tag_blob``, models.py);
- the models (core/services/kraken/manifest/models.py): ``ExtensionType`` = device-integration,
  example, theme, other, tool, education; ``Author`` = name, email (both required); ``Company`` =
  name (required), about, email; ``permissions`` a dict (a Docker ContainerCreate payload, the
  extensions repository's README).
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from dino_explorer.companion.config import load_config
from tests.daemon_support import make_video, wait_until

ROOT = Path(__file__).resolve().parent.parent
BLUEOS = ROOT / "blueos"
EXTENSION_TYPES = {"device-integration", "example", "theme", "other", "tool", "education"}
AUTHOR_FIELDS, COMPANY_FIELDS = {"name", "email"}, {"name", "about", "email"}
# core/services/helper/main.py: BLUEOS_SYSTEM_SERVICES_PORTS and SKIP_PORTS
HELPER_PORTS = {
    81,
    2748,
    6020,
    6030,
    6040,
    7777,
    8000,
    8081,
    8088,
    9000,
    9002,
    9090,
    9100,
    9101,
    9110,
    9111,
    9120,
    9134,
    9150,
    9152,
    27353,
}
SKIP_PORTS = {22, 80, 5201, 6021, 7000, 8554, 5777, 5555, 2770}
# Docker Engine API v1.41 ContainerCreate: the top-level and HostConfig fields used here
CREATE_FIELDS = {"Env", "ExposedPorts", "Labels", "HostConfig", "Cmd", "Entrypoint", "User", "WorkingDir"}
HOST_CONFIG_FIELDS = {
    "NetworkMode",
    "Binds",
    "CpuPeriod",
    "CpuQuota",
    "Memory",
    "MemorySwap",
    "RestartPolicy",
    "Devices",
    "Privileged",
    "PortBindings",
    "LogConfig",
    "NanoCpus",
    "CpuShares",
}
BUILD_ARGS = {
    "PROJECT_URL": "https://github.com/someone/dino-explorer",
    "MAINTAINER_NAME": "A. Pilot",
    "MAINTAINER_EMAIL": "pilot@example.org",
}


def _expand(word: str, args: dict[str, str]) -> str:
    """Docker's word processing of a LABEL value: quotes removed, ``${X}`` / ``$X`` expanded
    outside single quotes, backslash escapes inside double quotes."""
    out, i = [], 0
    while i < len(word):
        c = word[i]
        if c == "'":
            j = word.index("'", i + 1)
            out.append(word[i + 1 : j])
            i = j + 1
        elif c == '"':
            i += 1
            while word[i] != '"':
                if word[i] == "\\" and word[i + 1] in '"\\$':
                    out.append(word[i + 1])
                    i += 2
                elif word[i] == "$":
                    m = re.match(r"\$\{(\w+)\}|\$(\w+)", word[i:])
                    assert m, word[i:]
                    out.append(args[m.group(1) or m.group(2)])
                    i += m.end()
                else:
                    out.append(word[i])
                    i += 1
            i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def dockerfile_labels(path: Path, build_args: dict[str, str]) -> dict[str, str]:
    """LABEL key=value pairs of a Dockerfile (line continuations joined, ARG defaults applied)."""
    text = re.sub(r"\\\n", "", path.read_text())
    args: dict[str, str] = {}
    labels: dict[str, str] = {}
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("ARG "):
            name, _, default = line[4:].partition("=")
            args[name] = build_args.get(name, default)
        elif line.startswith("LABEL "):
            m = re.match(r"LABEL (\w+)=(.*)$", line)
            assert m, line
            labels[m.group(1)] = _expand(m.group(2), args)
    return labels


@pytest.fixture(scope="module")
def labels() -> dict[str, str]:
    return dockerfile_labels(BLUEOS / "Dockerfile", BUILD_ARGS)


def test_the_label_parser_follows_dockers_quoting():
    assert _expand('\'{"a": "$X"}\'', {"X": "1"}) == '{"a": "$X"}'  # single quotes: literal
    assert _expand('"{\\"a\\": \\"${X}\\"}"', {"X": "1"}) == '{"a": "1"}'
    assert _expand("plain", {}) == "plain"


def test_every_label_blueos_reads_is_there_and_valid(labels):
    assert set(labels) == {
        "version",
        "type",
        "requirements",
        "permissions",
        "authors",
        "company",
        "readme",
        "links",
        "tags",
    }
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert labels["version"] == pyproject["project"]["version"]
    assert re.fullmatch(r"\d+\.\d+\.\d+", labels["version"])  # valid_semver in the repository's consolidation
    assert labels["type"] in EXTENSION_TYPES
    assert re.fullmatch(r"core >= \d+\.\d+", labels["requirements"])
    authors = json.loads(labels["authors"])
    assert isinstance(authors, list) and authors
    assert all(set(a) == AUTHOR_FIELDS and all(isinstance(v, str) and v for v in a.values()) for a in authors)
    company = json.loads(labels["company"])
    assert "name" in company and set(company) <= COMPANY_FIELDS
    links = json.loads(labels["links"])
    assert {"website", "support", "docs"} <= set(links) and all(v.startswith("https://") for v in links.values())
    assert labels["readme"].startswith("https://") and "{tag}" in labels["readme"]
    tags = json.loads(labels["tags"])
    kept = [t.lower() for t in tags if t.replace("-", "").isalnum()][:10]  # ExtensionVersion.validate_filter_tags
    assert kept == tags and len(tags) <= 10


def test_permissions_are_a_container_create_payload_that_leaves_the_vehicle_its_share(labels):
    perms = json.loads(labels["permissions"])  # strict JSON: what Kraken's json.loads accepts
    assert set(perms) <= CREATE_FIELDS
    host = perms["HostConfig"]
    assert set(host) <= HOST_CONFIG_FIELDS
    assert host["NetworkMode"] == "host"
    for bind in host["Binds"]:
        src, dst = bind.split(":")[:2]
        assert src == "/usr/blueos/extensions/dino-explorer" or src.startswith("/usr/blueos/extensions/dino-explorer/")
        assert dst == "/data"
    cpus = host["CpuQuota"] / host["CpuPeriod"]
    assert 0.5 <= cpus <= 2.0  # at most half of a Raspberry Pi 4's four cores
    assert 256 * 2**20 <= host["Memory"] <= 2**30


def test_dockerfile_base_entry_point_and_no_torch():
    text = (BLUEOS / "Dockerfile").read_text()
    # Debian 12 slim, Python 3.11, multi-arch (blueos/build-local.sh substitutes a local copy)
    assert re.search(r"^ARG BASE=python:3\.11-slim-bookworm\nFROM \$\{BASE\}$", text, re.M)
    assert 'ENTRYPOINT ["/app/blueos/entrypoint.sh"]' in text
    # torch appears only in the build's check that it is absent
    build = re.sub(r"#.*", "", text.split("ENTRYPOINT")[0])
    assert "find_spec('torch') is not None)" in build
    assert "torch" not in build.replace("find_spec('torch') is not None", "")
    meta = json.loads((BLUEOS / "metadata.json").read_text())
    assert set(meta) == {"name", "website", "docker", "description"}  # ExtensionMetadata's own fields
    assert re.fullmatch(r"[\w.-]+/[\w.-]+", meta["docker"])


def test_profile_coexists_with_blueos():
    prof = tomllib.loads((BLUEOS / "blueos.toml").read_text())
    cfg = load_config(BLUEOS / "blueos.toml", env={})
    assert set(prof) <= {"camera", "mavlink", "uplink", "clips", "state"}
    assert cfg.camera.source.startswith("rtsp://127.0.0.1:8554/")  # MCM's RTSP server
    assert cfg.mavlink.connection == "tcp:127.0.0.1:5777"  # ardupilot-manager's internal TCP link
    assert cfg.uplink.port not in range(5600, 5612, 2)  # MCM's streams: 5600 + 2 * index
    assert cfg.clips.http_bind == "0.0.0.0"
    assert cfg.clips.http_port not in HELPER_PORTS | SKIP_PORTS
    assert 100 <= cfg.mavlink.camera_component_id <= 105 and cfg.mavlink.camera_id_probe_s > 0
    default = load_config(None, env={})
    assert default.uplink.port == cfg.uplink.port  # the default is not 5600 either


# ------------------------------------------------------------------ the entry point, outside a container
class RouterPeer:
    """Plays BlueOS's router: a TCP server the daemon connects to, an autopilot HEARTBEAT of
    system ``sysid`` at 1 Hz; records the HEARTBEATs coming back."""

    def __init__(self, sysid: int) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{self.port}", source_system=sysid, dialect="common")
        self.heard: list[tuple[int, int, int]] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                try:
                    self.conn.mav.heartbeat_send(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
                except OSError:
                    pass  # no client yet
            try:
                m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            except OSError:
                m = None
            if m is not None:
                with self.lock:
                    self.heard.append((m.get_srcSystem(), m.get_srcComponent(), m.type))

    def sources(self) -> set[tuple[int, int]]:
        with self.lock:
            return {(s, c) for s, c, _ in self.heard}

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.conn.close()


def _entry_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DINO_EXPLORER_")}
    env.update(
        {
            "PATH": f"{Path(sys.executable).parent}:{env.get('PATH', '/usr/bin:/bin')}",
            "DINO_BLUEOS_DATA": str(tmp_path / "data"),
            "DINO_BLUEOS_PROFILE": str(BLUEOS / "blueos.toml"),
            "DINO_EXPLORER_CLIPS_HTTP_PORT": "0",
            "DINO_EXPLORER_CLIPS_HTTP_BIND": "127.0.0.1",
            "DINO_EXPLORER_UPLINK_HOST": "127.0.0.1",
            "DINO_EXPLORER_LOGGING_STATUS_INTERVAL_S": "0",
        }
    )
    env.update(extra)
    return env


def test_entry_point_refuses_a_hostile_system_id(tmp_path):
    env = _entry_env(tmp_path, MAV_SYSTEM_ID="1; rm -rf /")
    out = subprocess.run(["sh", str(BLUEOS / "entrypoint.sh")], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "DINO_EXPLORER_MAVLINK_SYSTEM_ID" in out.stderr and "must be an integer" in out.stderr


@pytest.mark.integration
def test_entry_point_runs_the_daemon_with_the_profile(tmp_path):
    """MAV_SYSTEM_ID sets the system id; MAVLink goes to the router; the camera component takes
    the top id; the event log lands in the bind mount's state folder; the file camera ends it."""
    video = make_video(tmp_path / "dive.mp4", seconds=6.0, fps=10)
    router = RouterPeer(sysid=7)
    env = _entry_env(
        tmp_path,
        MAV_SYSTEM_ID="7",
        DINO_EXPLORER_MAVLINK_CONNECTION=f"tcp:127.0.0.1:{router.port}",
        DINO_EXPLORER_CAMERA_SOURCE=str(video),
        DINO_EXPLORER_CAMERA_REALTIME="true",
        DINO_EXPLORER_MAVLINK_CAMERA_ID_PROBE_S="1.0",
        DINO_EXPLORER_MAVLINK_WAIT_VEHICLE_S="10",
    )
    proc = subprocess.Popen(
        ["sh", str(BLUEOS / "entrypoint.sh")], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert wait_until(lambda: (7, 105) in router.sources(), 90.0), router.sources()
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        router.close()
    assert proc.returncode == 0, out
    assert (7, 192) in router.sources()  # the daemon itself, as system 7
    assert "config " + str(BLUEOS / "blueos.toml") in out and "system id 7" in out
    assert (tmp_path / "data" / "state" / "events.jsonl").exists()
