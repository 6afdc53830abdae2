"""Property-based fuzzing (hypothesis) of every edge that parses hostile bytes: the clip server's
request handling, the config loader (file bytes, TOML tables, environment overrides) and the files
the daemon reads at start-up (event log, clip segments, signing key, token file).

Each property runs FAST examples by default and 10,000 in its ``slow`` twin (CI runs both). The
properties: no exception other than the one-line UserError, every answer a well-formed HTTP
response with a status the server sends, and what survives is consistent (an event log opened
twice gives the same records; a segment directory is gone after start-up, any clip it left decodes).
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import tomllib
from pathlib import Path

import av
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dino_explorer.companion.config import config_from_dict, load_config
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.eventlog import EventLog, EventRecord, Note
from dino_explorer.companion.mavlink.signing import KEY_LEN, load_key
from dino_explorer.companion.uplink.http import ClipServer, _ClipHandler, parse_range, read_token
from dino_explorer.companion.uplink.segments import finish_interrupted

FAST = 50
BIG = 10_000


def fuzz(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# ---------------------------------------------------------------- the clip server's requests
STATUSES = {b"200", b"206", b"400", b"401", b"403", b"404", b"408", b"414", b"416", b"431", b"501", b"505"}
_TOKEN = "fuzz-token-0123456789"
_dir = Path(tempfile.mkdtemp(prefix="fuzz-clips-"))
(_dir / "event_000000.mp4").write_bytes(os.urandom(3000))
(_dir / "sub.mp4").mkdir(exist_ok=True)
_server = ClipServer(_dir, "127.0.0.1", 0, token="", timeout_s=1.0)  # not started: handlers run here
_server_tok = ClipServer(_dir, "127.0.0.1", 0, token=_TOKEN, timeout_s=1.0)

tokens = st.sampled_from(
    [
        b"GET",
        b"HEAD",
        b"POST",
        b"get",
        b"GET ",
        b" ",
        b"/",
        b"/event_000000.mp4",
        b"/sub.mp4",
        b"%00",
        b"%2e%2e/",
        b"?token=" + _TOKEN.encode(),
        b" HTTP/1.1",
        b" HTTP/1.0",
        b" HTTP/9.9",
        b"\r\n",
        b"\n",
        b"Range: ",
        b"bytes=",
        b"-",
        b"0",
        b"99999999999999999999",
        b",",
        b"If-Range: ",
        b"Authorization: Bearer ",
        _TOKEN.encode(),
        b"Host: x",
        b":",
        b"\x00",
        b"\xff",
        b"\t",
        b"Content-Length: 5",
    ]
)
requests = st.one_of(st.binary(max_size=600), st.lists(tokens, max_size=40).map(b"".join))


def _serve_bytes(server: ClipServer, data: bytes) -> bytes:
    a, b = socket.socketpair()
    try:
        a.sendall(data)
        a.shutdown(socket.SHUT_WR)
        _ClipHandler(b, ("127.0.0.1", 1), server.httpd)  # handles the request in __init__
        b.close()
        a.settimeout(2)
        out = b""
        while chunk := a.recv(65536):
            out += chunk
        return out
    finally:
        a.close()
        b.close()


def prop_request(data: bytes, tok: bool) -> None:
    out = _serve_bytes(_server_tok if tok else _server, data)
    if not out:
        return  # an empty or cut request: closed without an answer, as http.server does
    if out.startswith(b"<!DOCTYPE HTML>"):  # a one-word request line is HTTP/0.9: a body, no status line
        code = out.split(b"Error code: ", 1)[1][:3]
        assert code in STATUSES and code >= b"400", out[:300]
        return
    head = out.split(b"\r\n\r\n", 1)[0]
    status = head.split(b"\r\n", 1)[0].split(b" ")
    assert status[0] in (b"HTTP/1.0", b"HTTP/1.1") and status[1] in STATUSES, out[:200]
    if status[1] in (b"200", b"206"):
        assert not tok or _TOKEN.encode() in data


@fuzz(FAST)
@given(requests, st.booleans())
def test_fuzz_http_requests(data: bytes, tok: bool) -> None:
    prop_request(data, tok)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(requests, st.booleans())
def test_fuzz_http_requests_10k(data: bytes, tok: bool) -> None:
    prop_request(data, tok)


range_headers = st.one_of(
    st.text(max_size=60),
    st.builds(
        lambda a, b, sp: f"bytes={a}-{b}" + sp,
        st.one_of(st.just(""), st.integers(0, 10**30).map(str)),
        st.one_of(st.just(""), st.integers(0, 10**30).map(str)),
        st.sampled_from(["", " ", ",0-1", "x"]),
    ),
)


def prop_range(header: str, size: int) -> None:
    r = parse_range(header, size)
    assert r is None or r == "unsatisfiable" or (isinstance(r, tuple) and 0 <= r[0] <= r[1] < size)


@fuzz(FAST * 5)
@given(range_headers, st.integers(0, 10**12))
def test_fuzz_range(header: str, size: int) -> None:
    prop_range(header, size)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(range_headers, st.integers(0, 10**12))
def test_fuzz_range_10k(header: str, size: int) -> None:
    prop_range(header, size)


# ---------------------------------------------------------------- the config loader
SECTIONS = ["analysis", "models", "camera", "mavlink", "uplink", "clips", "state", "logging", "extractor", "bogus"]
KEYS = [
    "rate_hz",
    "enabled",
    "port",
    "source",
    "window_s",
    "max_bytes",
    "providers",
    "http_token",
    "level",
    "allowed_sysids",
    "event_log",
    "dir",
    "x",
]
toml_values = st.recursive(
    st.one_of(st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True), st.text(max_size=20)),
    lambda v: st.lists(v, max_size=4) | st.dictionaries(st.text(max_size=5), v, max_size=3),
    max_leaves=8,
)
tables = st.dictionaries(
    st.sampled_from(SECTIONS),
    st.one_of(st.dictionaries(st.sampled_from(KEYS), toml_values, max_size=4), toml_values),
    max_size=4,
)
envs = st.dictionaries(
    st.sampled_from(
        [
            "DINO_EXPLORER_ANALYSIS_RATE_HZ",
            "DINO_EXPLORER_CLIPS_PORT",
            "DINO_EXPLORER_MAVLINK_ALLOWED_SYSIDS",
            "DINO_EXPLORER_UPLINK_ENABLED",
            "DINO_EXPLORER_MODELS_PROVIDERS",
            "DINO_EXPLORER_X",
            "HOME",
        ]
    ),
    st.text(max_size=12),
    max_size=3,
)
config_bytes = st.one_of(st.binary(max_size=300), tables.map(lambda d: _as_toml(d).encode("utf-8", "replace")))


def _as_toml(d: dict) -> str:
    lines = []
    for sec, body in d.items():
        lines.append(f"[{sec}]")
        if isinstance(body, dict):
            lines += [f"{k} = {json.dumps(v)}" for k, v in body.items()]
    return "\n".join(lines)


def prop_config_table(data: dict, env: dict) -> None:
    try:
        cfg = config_from_dict(data, "<fuzz>", env)
    except UserError as exc:
        assert "\n" not in str(exc)
        return
    assert cfg.analysis.rate_hz > 0


_cfg_dir = Path(tempfile.mkdtemp(prefix="fuzz-config-"))


def prop_config_file(data: bytes) -> None:
    p = _cfg_dir / "c.toml"
    p.write_bytes(data)
    try:
        load_config(p, env={})
    except UserError as exc:
        assert "\n" not in str(exc) and "c.toml" in str(exc)


@fuzz(FAST)
@given(tables, envs)
def test_fuzz_config_tables_and_env(data: dict, env: dict) -> None:
    prop_config_table(data, env)


@fuzz(FAST)
@given(config_bytes)
def test_fuzz_config_files(data: bytes) -> None:
    prop_config_file(data)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(tables, envs)
def test_fuzz_config_tables_and_env_10k(data: dict, env: dict) -> None:
    prop_config_table(data, env)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(config_bytes)
def test_fuzz_config_files_10k(data: bytes) -> None:
    prop_config_file(data)


# ---------------------------------------------------------------- files read at start-up
def _event(seq: int) -> bytes:
    return EventRecord(seq, seq * 1.0, seq * 1000, 0, 1.0, 1.0, 0.5, seq, seq + 0.2).to_json().encode()


pieces = st.one_of(
    st.integers(0, 40).map(_event),
    st.integers(0, 40).map(lambda s: Note("gap", s).to_json().encode()),
    st.integers(0, 40).map(lambda s: Note("clip", s, "written", "x").to_json().encode()),
    st.binary(max_size=80),
    st.just(b""),
    st.just(b'{"seq": 1e400}'),
    st.just(b'{"seq": true}'),
    st.just(b'{"kind": "clip", "seq": 3, "state": "bogus"}'),
    st.just(b"[]"),
    st.just(b"\xff\xfe"),
)
event_logs = st.lists(st.tuples(pieces, st.sampled_from([b"\n", b"\n", b"", b"\r\n"])), max_size=12).map(
    lambda parts: b"".join(a + b for a, b in parts)
)
_log_dir = Path(tempfile.mkdtemp(prefix="fuzz-log-"))


def prop_event_log(data: bytes) -> None:
    p = _log_dir / "events.jsonl"
    p.write_bytes(data)
    for extra in (p.with_name("events.jsonl.reserve"),):
        extra.unlink(missing_ok=True)
    with EventLog(p, exclusive=True) as log:
        seqs = [r.seq for r in log.iter_records()]
        nxt = log.next_seq
        assert seqs == sorted(set(seqs)) and all(s < nxt for s in seqs)
        log.append(EventRecord(nxt, 0.0, 0, 0, 1.0, 1.0, 0.5, 0, 0.0))  # appends still work
    with EventLog(p, exclusive=True) as again:  # the repair is final: nothing more to cut
        assert [r.seq for r in again.iter_records()] == [*seqs, nxt] and again.next_seq == nxt + 1
        assert (again.get(nxt) is not None and again.damaged == 0) or again.damaged > 0


_seg_root = Path(tempfile.mkdtemp(prefix="fuzz-seg-"))
_real_segment = None


def _a_real_segment() -> bytes:
    global _real_segment
    if _real_segment is None:
        import numpy as np

        from dino_explorer.companion.uplink.h264 import H264Encoder
        from dino_explorer.companion.uplink.mp4 import write_mp4

        enc = H264Encoder(32, 32, 10.0, 100_000)
        frames = [f for i in range(5) for f in enc.encode(np.full((32, 32, 3), 40 * i, np.uint8), i, i / 10)]
        frames += enc.flush()
        write_mp4(_seg_root / "real.mp4", frames, enc.extradata, 32, 32, 10.0)
        _real_segment = (_seg_root / "real.mp4").read_bytes()
    return _real_segment


def _mangle(data: bytes, cut: int, flip: int) -> bytes:
    real = _a_real_segment()
    out = bytearray(real[: max(0, len(real) - cut)])
    if out and flip:
        out[flip % len(out)] ^= 0xFF
    return bytes(out) if data == b"real" else data


segments = st.lists(
    st.tuples(st.one_of(st.just(b"real"), st.binary(max_size=200)), st.integers(0, 400), st.integers(0, 5000)),
    min_size=0,
    max_size=3,
)


def prop_segments(parts: list[tuple[bytes, int, int]]) -> None:
    clips = _seg_root / "clips"
    for p in clips.glob("event_*"):
        p.unlink()
    seg = clips / ".event_000001.seg"
    seg.mkdir(parents=True, exist_ok=True)
    for k, (data, cut, flip) in enumerate(parts):
        (seg / f"{k:04d}.mp4").write_bytes(_mangle(data, cut, flip))
    done = finish_interrupted(clips)
    assert not seg.exists() and not list(clips.glob("*.part"))
    for clip, n in done:
        assert n > 0 and clip.name == "event_000001.mp4"
        try:
            with av.open(str(clip)) as c:
                for _ in c.demux(c.streams.video[0]):
                    pass
        except av.FFmpegError:
            # a flipped byte inside a frame's data passes the remux; the container itself is valid
            pytest.fail(f"the finished clip is not a readable MP4: {parts!r}")


def prop_key_and_token(data: bytes) -> None:
    p = _log_dir / "key"
    p.write_bytes(data)
    try:
        key = load_key(p)
        assert len(key) == KEY_LEN
    except UserError as exc:
        assert "\n" not in str(exc)
    try:
        read_token("", str(p))
    except UserError as exc:
        assert "\n" not in str(exc)


@fuzz(FAST)
@given(event_logs)
def test_fuzz_event_log_open(data: bytes) -> None:
    prop_event_log(data)


@fuzz(FAST // 2)
@given(segments)
def test_fuzz_clip_segments(parts) -> None:
    prop_segments(parts)


@fuzz(FAST)
@given(st.binary(max_size=100))
def test_fuzz_key_and_token_files(data: bytes) -> None:
    prop_key_and_token(data)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(event_logs)
def test_fuzz_event_log_open_10k(data: bytes) -> None:
    prop_event_log(data)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(segments)
def test_fuzz_clip_segments_10k(parts) -> None:
    prop_segments(parts)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 10,000 examples: minutes on a loaded 2-core box
@fuzz(BIG)
@given(st.binary(max_size=100))
def test_fuzz_key_and_token_files_10k(data: bytes) -> None:
    prop_key_and_token(data)


def test_the_fuzzed_toml_is_toml() -> None:
    """The structured config cases are real TOML (else they would only test the error path)."""
    assert tomllib.loads(_as_toml({"analysis": {"rate_hz": 5.0}, "clips": {"providers": ["a", 1]}})) == {
        "analysis": {"rate_hz": 5.0},
        "clips": {"providers": ["a", 1]},
    }
