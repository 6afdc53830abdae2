"""The video output encodes a camera frame only when it goes up live or into a clip, and a live
frame's one encode feeds both the RTP uplink and the clips that cover it.

The real peer is ffmpeg (the Debian CLI, its own libavcodec): it receives the RTP stream via
the SDP and prints a CRC of every decoded picture (``-f framecrc``). The expectation is
independent of our code's bookkeeping: the same encoded stream, every frame of it, remuxed to
MP4 and decoded by the same ffmpeg. A throttled receiver that got every reference it needed
shows exactly those pictures for the frames the ledger says went live; one that missed a
reference shows concealed pictures (ffmpeg's H.264 decoder hides a missing reference without
any message above ``debug``, so the CRC is the check: the control case below shows it fails).
"""

from __future__ import annotations

import functools
import shutil
import signal
import subprocess
import zlib
from pathlib import Path

import av
import numpy as np
import pytest

from dino_explorer.companion.config import ClipsConfig, UplinkConfig
from dino_explorer.companion.uplink import h264
from dino_explorer.companion.uplink.clips import write_mp4
from dino_explorer.companion.uplink.h264 import EncodedFrame, H264Encoder
from dino_explorer.companion.uplink.policy import UplinkPolicy
from dino_explorer.companion.uplink.ring import FrameRing, seconds_held
from dino_explorer.companion.uplink.rtp import PAYLOAD_TYPE, RtpSender, write_sdp
from dino_explorer.companion.uplink.video_out import VideoOut
from tests.ports import free_udp_port, udp_bound, udp_unread
from tests.waiting import pace, wait_until

FFMPEG, FFPROBE, GST = shutil.which("ffmpeg"), shutil.which("ffprobe"), shutil.which("gst-launch-1.0")
needs_ffmpeg = pytest.mark.skipif(FFMPEG is None or FFPROBE is None, reason="ffmpeg/ffprobe (Debian) not installed")
W, H, FPS = 160, 96, 30.0


def picture(i: int) -> np.ndarray:
    """A moving texture: each frame differs from the last, so P-frames carry real residuals."""
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.empty((H, W, 3), np.uint8)
    img[..., 0] = (xx * 3 + 5 * i) % 256
    img[..., 1] = (yy * 4 + 3 * i + (xx // 16) * 20) % 256
    img[..., 2] = ((xx + yy) * 2 + 7 * i) % 256
    return img


def framecrc_command(args: list[str]) -> list[str]:
    """ffmpeg decoding ``args`` (input options + -i ...) and printing each picture's CRC."""
    head = [FFMPEG, "-hide_banner", "-loglevel", "error", "-threads", "1"]
    return [*head, *args, "-fps_mode", "passthrough", "-f", "framecrc", "-"]


def crcs_of(framecrc_output: bytes) -> list[str]:
    lines = [ln for ln in framecrc_output.decode().splitlines() if ln and not ln.startswith("#")]
    return [ln.rsplit(",", 1)[1].strip() for ln in lines]


def framecrc(args: list[str], timeout: float = 30.0) -> tuple[list[str], str]:
    """ffmpeg's per-picture CRCs of what it decodes from ``args`` (input options + -i ...)."""
    proc = subprocess.run(
        framecrc_command(args), capture_output=True, timeout=timeout, check=False, stdin=subprocess.DEVNULL
    )
    return crcs_of(proc.stdout), proc.stderr.decode()


class Receiver:
    """ffmpeg reading the uplink from its SDP, as a topside computer would, until the sender's
    RTCP BYE; :meth:`stop` returns the CRC of each picture it decoded and what it printed at
    level ``error``."""

    def __init__(self, sdp: Path, port: int) -> None:
        rtp_input = ["-reorder_queue_size", "0", "-analyzeduration", "100000", "-probesize", "32",
                     "-protocol_whitelist", "file,rtp,udp", "-i", str(sdp)]  # fmt: skip
        self.proc = subprocess.Popen(
            framecrc_command(rtp_input), stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL
        )
        wait_until(lambda: udp_bound(port) or self.proc.poll() is not None, 20.0, "ffmpeg listening on the RTP port")

    def stop(self) -> tuple[list[str], str]:
        try:
            out, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=10)
            err += b"(no end of stream within 20 s of the sender's close)"
        return crcs_of(out), err.decode()


def reference_crcs(tmp: Path, frames: list[EncodedFrame], extradata: bytes) -> dict[int, str]:
    """CRC of every frame of the whole stream (all of it remuxed to MP4, decoded by ffmpeg)."""
    tmp.mkdir(parents=True, exist_ok=True)
    path = tmp / "whole.mp4"
    assert write_mp4(path, frames, extradata, W, H, FPS) == len(frames)
    crcs, err = framecrc(["-i", str(path)])
    assert err == "" and len(crcs) == len(frames)
    return {f.index: c for f, c in zip(frames, crcs, strict=True)}


# 30 FPS for 5 s, 1 FPS base, +-0.5 s windows; triggers confirmed mid-window (0.3 s after t*),
# so each live window starts in the middle of a second, between two base-rate frames
TRIGGERS = ((1.55, 1.85), (3.4, 3.7))  # (t*, confirmed at)
N = 150
# hand-computed: base frames 0, 30, .., 120; trigger 1 (window [1.05, 2.05]) is registered
# after frame 56 (1.867 s >= 1.85), so 57..61 go live; trigger 2 ([2.9, 3.9]) after frame
# 111 (3.7 s), so 112..117 (3.9 s) go live
LIVE = [0, 30, 57, 58, 59, 60, 61, 90, 112, 113, 114, 115, 116, 117, 120]


class EncodeLog:
    """Every H.264 encoder the video output builds, what each was asked to encode and what it
    gave back (patched in, the real encoder runs)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.encoders: list[H264Encoder] = []
        self.asked: dict[int, list[int]] = {}  # encoder number -> frame indices
        self.out: dict[int, list[EncodedFrame]] = {}
        real_init, real_encode, real_flush = H264Encoder.__init__, H264Encoder.encode, H264Encoder.flush
        log = self

        def init(self: H264Encoder, *a: object, **k: object) -> None:
            real_init(self, *a, **k)  # type: ignore[arg-type]
            log.asked[len(log.encoders)], log.out[len(log.encoders)] = [], []
            log.encoders.append(self)

        def encode(self: H264Encoder, rgb: np.ndarray, index: int, t_s: float, keyframe: bool = False) -> list:
            n = log.encoders.index(self)
            log.asked[n].append(index)
            got = real_encode(self, rgb, index, t_s, keyframe)
            log.out[n].extend(got)
            return got

        def flush(self: H264Encoder) -> list:
            got = real_flush(self)
            log.out[log.encoders.index(self)].extend(got)
            return got

        monkeypatch.setattr(H264Encoder, "__init__", init)
        monkeypatch.setattr(H264Encoder, "encode", encode)
        monkeypatch.setattr(H264Encoder, "flush", flush)


def probe_frames(clip: Path) -> tuple[str, int, int, int]:
    """ffprobe's codec, size and count of decoded pictures of ``clip`` (it must print no error)."""
    probe = subprocess.run(
        [FFPROBE, "-v", "error", "-count_frames", "-show_entries", "stream=codec_name,width,height,nb_read_frames",
         "-of", "csv=p=0", str(clip)],
        capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert probe.stderr == ""
    codec, w, h, n = probe.stdout.strip().split(",")
    return codec, int(w), int(h), int(n)


@needs_ffmpeg
@pytest.mark.integration
def test_throttled_uplink_and_clips_encode_only_what_they_take_and_decode_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    port = free_udp_port()
    sdp = tmp_path / "uplink.sdp"
    write_sdp(sdp, "127.0.0.1", port)
    enc = EncodeLog(monkeypatch)
    up = UplinkConfig(host="127.0.0.1", port=port, base_fps=1.0, window_s=0.5)
    out = VideoOut(up, ClipsConfig(), tmp_path / "clips", sdp, FPS, (W, H))
    rx = Receiver(sdp, port)
    live = play(out)
    got, err = rx.stop()

    assert live == LIVE
    assert out.ledger().live == len(live)
    # the live encoder (the first built) encodes the frames in a trigger's window and nothing
    # else: every frame a clip takes after its trigger is live here; the base encoder (the
    # second) the base-rate frames outside the windows. Each clip's encoder encodes its frames
    # from before the trigger was confirmed, from the raw ring: clip 1 [1.05, 2.05] s, confirmed
    # after frame 56: 32..56; clip 2 [2.9, 3.9] s, after frame 111: 87..111 (base frame 90 a
    # second time)
    assert len(enc.encoders) == 4
    window = [57, 58, 59, 60, 61, 112, 113, 114, 115, 116, 117]
    assert enc.asked == {0: window, 1: [0, 30, 90, 120], 2: list(range(32, 57)), 3: list(range(87, 112))}
    assert [f.index for f in enc.out[0]] == window
    # IDRs: where the receiver's last picture came from the other encoder (57, 112; the base
    # encoder's frames at 1 FPS are all IDRs anyway) and every second of each encoder's frames
    assert [f.index for f in enc.out[0] if f.keyframe] == [57, 60, 112]
    assert [f.index for f in enc.out[1] if f.keyframe] == [0, 30, 90, 120]
    assert [f.index for f in enc.out[2] if f.keyframe] == [32]
    assert [f.index for f in enc.out[3] if f.keyframe] == [87, 90]
    assert enc.encoders[2].extradata == enc.encoders[3].extradata == enc.encoders[0].extradata  # same SPS/PPS
    ref = reference_crcs(tmp_path / "full", enc.out[0], enc.encoders[0].extradata)
    ref |= reference_crcs(tmp_path / "base", enc.out[1], enc.encoders[1].extradata)
    assert err == "", f"ffmpeg reported decode errors: {err}"
    assert got == [ref[i] for i in live], "the receiver must show exactly the encoders' pictures"
    # each clip is its past part then the live part, exactly [t* - w, t* + w] at the full rate;
    # the live part decodes in the clip as it did at the receiver (the splice loses nothing)
    clips = sorted((tmp_path / "clips").glob("event_*.mp4"))
    assert [c.name for c in clips] == ["event_000000.mp4", "event_000001.mp4"]
    for clip, first, last, live_from in zip(clips, (32, 87), (61, 117), (57, 112), strict=True):
        assert probe_frames(clip) == ("h264", W, H, last - first + 1)
        crcs, err = framecrc(["-i", str(clip)])
        assert err == "" and len(crcs) == last - first + 1
        assert crcs[live_from - first :] == [ref[i] for i in range(live_from, last + 1)]


def play(out: VideoOut) -> list[int]:
    """The camera of the tests above through ``out``; returns the live indices."""
    live, pending = [], list(TRIGGERS)
    for i in range(N):
        t = i / FPS
        if out.frame(i, t, picture(i)):
            live.append(i)
        while pending and t >= pending[0][1]:
            out.trigger(len(TRIGGERS) - len(pending), pending.pop(0)[0])
        pace(0.002)  # the camera's rate: the receiver reads what loopback's small UDP buffer holds
    out.close()
    return live


@needs_ffmpeg
@pytest.mark.skipif(GST is None, reason="gst-launch-1.0 (Debian gstreamer1.0-tools) not installed")
@pytest.mark.integration
def test_throttled_uplink_decodes_exactly_in_qgroundcontrols_gstreamer_chain(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """QGroundControl's receive chain (udpsrc ! rtph264depay ! h264parse ! avdec_h264) shows the
    same pictures; each decoded I420 frame is hashed as ffmpeg's framecrc does (Adler-32 from 0)."""
    probe = subprocess.run(["gst-inspect-1.0", "avdec_h264"], capture_output=True, check=False, timeout=30)
    if probe.returncode != 0:
        pytest.skip("GStreamer's avdec_h264 (gstreamer1.0-libav) is not installed")
    port = free_udp_port()
    caps = f"application/x-rtp,media=video,clock-rate=90000,encoding-name=H264,payload={PAYLOAD_TYPE}"
    rx = subprocess.Popen(
        [
            GST,
            "-e",
            "-q",
            "udpsrc",
            f"port={port}",
            f"caps={caps}",
            "!",
            "rtph264depay",
            "!",
            "h264parse",
            "!",
            "avdec_h264",
            "max-threads=1",
            "!",
            "video/x-raw,format=I420",
            "!",
            "multifilesink",
            f"location={tmp_path}/gst%05d.yuv",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    wait_until(lambda: udp_bound(port) or rx.poll() is not None, 20.0, "udpsrc bound the port")
    enc = EncodeLog(monkeypatch)
    up = UplinkConfig(host="127.0.0.1", port=port, base_fps=1.0, window_s=0.5)
    live = play(VideoOut(up, ClipsConfig(), tmp_path / "clips", tmp_path / "x.sdp", FPS, (W, H)))
    # udpsrc has read every datagram: the end of stream (-e) drains the rest of the pipeline
    wait_until(lambda: udp_unread(port) == 0, 20.0, "udpsrc read everything sent")
    rx.send_signal(signal.SIGINT)  # -e: end of stream, the pipeline drains
    _out, err = rx.communicate(timeout=30)
    got = [f"0x{zlib.adler32(f.read_bytes(), 0):08x}" for f in sorted(tmp_path.glob("gst*.yuv"))]
    ref = reference_crcs(tmp_path / "full", enc.out[0], enc.encoders[0].extradata)
    ref |= reference_crcs(tmp_path / "base", enc.out[1], enc.encoders[1].extradata)
    assert live == LIVE and err.decode() == ""
    assert got == [ref[i] for i in live]


@needs_ffmpeg
@pytest.mark.integration
def test_control_without_run_start_idr_the_receiver_shows_other_pictures(tmp_path: Path) -> None:
    """The same stream without the IDR at a run's start (keyframes only every second, as a
    plain encoder makes them): frames sent after unsent ones reference pictures the receiver
    never got, and it decodes them wrongly -- the check above would catch that."""
    port = free_udp_port()
    sdp = tmp_path / "uplink.sdp"
    write_sdp(sdp, "127.0.0.1", port)
    enc = H264Encoder(W, H, FPS, 2_000_000)
    sender = RtpSender("127.0.0.1", port, enc.extradata, W, H)
    policy = UplinkPolicy(1.0, 0.5)
    rx = Receiver(sdp, port)
    frames, live, pending = [], [], list(TRIGGERS)
    for i in range(N):
        t = i / FPS
        send = policy.on_frame(i, t)
        for f in enc.encode(picture(i), i, t):  # no keyframe= at run starts
            frames.append(f)
            if send:
                sender.send(f.packets)
                live.append(i)
        while pending and t >= pending[0][1]:
            policy.on_trigger(pending.pop(0)[0])
        pace(0.002)  # the camera's rate, as in play()
    sender.close()
    got, _err = rx.stop()
    assert live == LIVE
    ref = reference_crcs(tmp_path, frames, enc.extradata)
    want = [ref[i] for i in live]
    assert got != want  # fewer pictures, or other ones
    assert got[:2] == want[:2]  # the base frames before the first window still decode right


def test_keyframe_interval_without_requests_is_one_second() -> None:
    """The simulated camera / a clip-only stream: an IDR every second of capture time, no other."""
    enc = H264Encoder(64, 48, 10.0, 300_000)
    keys = [f.index for i in range(35) for f in enc.encode(picture(i)[:48, :64], i, i / 10) if f.keyframe]
    assert keys == [0, 10, 20, 30]
    assert h264.KEYFRAME_INTERVAL_S == 1.0


def test_without_the_uplink_only_clip_frames_are_encoded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Nothing goes up live: the live encoder encodes only the frames after a trigger that its
    clip covers (the first an IDR), the clip's encoder the ones before, and nothing else is encoded."""
    enc = EncodeLog(monkeypatch)
    out = VideoOut(
        UplinkConfig(enabled=False, base_fps=1.0, window_s=0.5),
        ClipsConfig(),
        tmp_path / "c",
        tmp_path / "x.sdp",
        10.0,
        (64, 48),
    )
    for i in range(25):
        out.frame(i, i / 10, picture(i)[:48, :64])
        if i == 12:
            out.trigger(0, 1.1)  # window [0.6, 1.6] s: frames 6..12 are past, 13..16 to come
    out.close()
    assert enc.asked == {0: [13, 14, 15, 16], 1: [6, 7, 8, 9, 10, 11, 12]}
    assert [f.index for f in enc.out[0] if f.keyframe] == [13]
    assert [f.index for f in enc.out[1] if f.keyframe] == [6, 10]  # its first, then every second
    with av.open(str(tmp_path / "c" / "event_000000.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 11


def test_raw_ring_keeps_the_last_seconds_within_its_bytes() -> None:
    """By time (capacity_s) and by bytes (max_bytes), whichever holds fewer frames; no copy."""
    frame = np.zeros((4, 5, 3), np.uint8)  # 60 bytes
    ring = FrameRing(capacity_s=1.0, max_bytes=10**6)
    for i in range(30):
        ring.add(i, i / 10, frame)
    assert [f.index for f in ring.span(-1.0, 99.0)] == list(range(19, 30))  # t >= 2.9 - 1.0
    assert ring.span(2.0, 2.25)[0].yuv is frame and [f.index for f in ring.span(2.0, 2.25)] == [20, 21, 22]
    small = FrameRing(capacity_s=10.0, max_bytes=5 * 60)
    for i in range(30):
        small.add(i, i / 10, frame)
    assert len(small) == 5 and small.nbytes == 300
    assert seconds_held(300, 60, 10.0) == 0.5


def test_frames_are_encoded_at_the_uplink_size(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A camera larger than [uplink] width/height: the ring and both encoders get the smaller frames."""
    enc = EncodeLog(monkeypatch)
    out = VideoOut(UplinkConfig(enabled=False, width=32, height=24, window_s=0.2), ClipsConfig(),
                   tmp_path / "c", tmp_path / "x.sdp", 10.0, (64, 48))  # fmt: skip
    for i in range(8):
        out.frame(i, i / 10, picture(i)[:48, :64])
        if i == 3:
            out.trigger(0, 0.3)
    out.close()
    assert all((e.width, e.height) == (32, 24) for e in enc.encoders)
    with av.open(str(tmp_path / "c" / "event_000000.mp4")) as c:
        pics = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert [p.shape for p in pics] == [(24, 32, 3)] * 5  # [0.1, 0.5] s


@functools.cache
def smoothed_noise(w: int, h: int) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(7)
    return cv2.GaussianBlur((rng.random((h, w + 400, 3)) * 255).astype(np.uint8), (0, 0), 1.5)


def texture(i: int, w: int = 640, h: int = 360) -> np.ndarray:
    """Camera-like content: smoothed noise drifting 2 px a frame, so that a picture costs real
    bits (a 2 Mbit/s stream at 30 FPS is ~67 kbit a frame at 640x360)."""
    return np.ascontiguousarray(smoothed_noise(w, h)[:, 2 * i : 2 * i + w])


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(255**2 / np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)))


def decoded(frames: list[EncodedFrame], extradata: bytes) -> dict[int, np.ndarray]:
    cc = av.CodecContext.create("h264", "r")
    cc.extradata = extradata
    out = {}
    for f in frames:
        for pic in cc.decode(av.Packet(b"".join(p.data for p in f.packets))):
            out[f.index] = pic.to_ndarray(format="rgb24")
    return out


def test_base_rate_frames_are_not_starved_of_bits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two references, real encoders on the same frames: one encoder seeing every camera frame at
    the full bit rate, each base-rate frame forced to an IDR (the design before frames were
    encoded only when taken), and one encoder at the camera's rate seeing only the base-rate
    frames (x264's average bit rate then gives each a thirtieth of a second's bits). The
    base-rate pictures that go up are within 1.5 dB PSNR of the first, for about as many bits,
    and 2 dB above the second. (320x180 at a quarter of the default rates: the same bits per
    pixel as 640x360 at the defaults.)"""
    n, fps, w, h, full, base_rate = 90, 30.0, 320, 180, 250_000, 30_000
    base = [i for i in range(n) if i % 30 == 0]

    def quality(enc: H264Encoder, indices: list[int]) -> tuple[float, float]:
        frames = [f for i in indices for f in enc.encode(texture(i, w, h), i, i / fps, keyframe=i in base)]
        pics = decoded(frames, enc.extradata)
        bits = [sum(len(p.data) for p in f.packets) * 8 for f in frames if f.index in base]
        return float(np.mean([psnr(texture(i, w, h), pics[i]) for i in base])), float(np.mean(bits))

    every_psnr, every_bits = quality(H264Encoder(w, h, fps, full), list(range(n)))
    starved_psnr, _ = quality(H264Encoder(w, h, fps, full), base)

    enc = EncodeLog(monkeypatch)
    up = UplinkConfig(host="127.0.0.1", port=free_udp_port(), bitrate=full, base_bitrate=base_rate)
    out = VideoOut(up, ClipsConfig(enabled=False), tmp_path / "c", tmp_path / "x.sdp", fps, (w, h))
    assert [i for i in range(n) if out.frame(i, i / fps, texture(i, w, h))] == base
    out.close()
    assert enc.asked == {0: [], 1: base}  # the base encoder alone
    pics = decoded(enc.out[1], enc.encoders[1].extradata)
    got_psnr = float(np.mean([psnr(texture(i, w, h), pics[i]) for i in base]))
    got_bits = float(np.mean([sum(len(p.data) for p in f.packets) * 8 for f in enc.out[1]]))
    assert got_psnr >= every_psnr - 1.5, (got_psnr, every_psnr)
    assert got_psnr >= starved_psnr + 2.0, (got_psnr, starved_psnr)
    assert got_bits <= 1.25 * every_bits, (got_bits, every_bits)


def test_a_clip_confirmed_after_the_ring_let_its_start_go_starts_later(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The ring is given 10 frames' bytes (1 s at 10 FPS) of the 2 s a clip needs before t*:
    window [0.4, 4.4] s, confirmed after frame 25 (2.5 s); the ring then holds frames 16..25,
    and the camera stops after frame 39, so the clip is frames 16..39 (24), from 1.6 s."""
    out = VideoOut(UplinkConfig(enabled=False, window_s=2.0), ClipsConfig(), tmp_path / "c", tmp_path / "x.sdp",
                   10.0, (64, 48))  # fmt: skip
    out.ring.max_bytes = 10 * 64 * 48 * 3 // 2
    with caplog.at_level("INFO", logger="dino_explorer.companion.uplink.clips"):
        for i in range(40):
            out.frame(i, i / 10, picture(i)[:48, :64])
            if i == 25:
                out.trigger(0, 2.4)
        out.close()
    with av.open(str(tmp_path / "c" / "event_000000.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 24
    assert "clip #0: event_000000.mp4, 24 frames [1.60, 3.90] s" in caplog.text


def test_the_ring_cap_warning_names_the_seconds_it_holds(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """640x360 I420 at 30 FPS is 345,600 bytes a frame: ring_mb = 8 holds 8 MiB / 345,600 B /
    30 FPS = 0.81 s of the window_s + 5 s = 8 s a clip needs before its trigger."""
    with caplog.at_level("WARNING", logger="dino_explorer.companion.uplink.video_out"):
        VideoOut(UplinkConfig(enabled=False), ClipsConfig(ring_mb=8), tmp_path / "c", tmp_path / "x.sdp",
                 30.0, (640, 360)).close()  # fmt: skip
    assert "ring_mb = 8 holds 0.8 s of 640x360 at 30 FPS, a clip needs 8.0 s" in caplog.text
