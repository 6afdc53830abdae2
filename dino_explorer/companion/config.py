"""Typed, bounded configuration loaded from TOML (``tomllib``) with environment overrides.

Every section is a frozen dataclass; each field may carry ``metadata={"range": (lo, hi)}``.
Loading (:mod:`dino_explorer.companion.tomlconfig`, the loader the simulator's scenarios use too) rejects
unknown sections/keys (naming the valid ones), wrong types, out-of-range values and invalid
``Literal`` choices with a :class:`~dino_explorer.companion.errors.UserError` that names the file, the key
and the value. Environment variables ``DINO_EXPLORER_<SECTION>_<KEY>``
(upper case) override file values, parsed as the field's type; one with the prefix that names
no key is an error like an unknown key in the file (a typo must not be ignored).
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.excess import ExcessParams
from dino_explorer.companion.surprise.extractor import ExtractorParams
from dino_explorer.companion.surprise.onset import OnsetParams
from dino_explorer.companion.surprise.region import RegionParams
from dino_explorer.companion.tomlconfig import Where, build, check_env, rng

ENV_PREFIX = "DINO_EXPLORER_"
# variables with the prefix that are not configuration keys (dino_explorer/sim/ardusub.py's SITL binary)
ENV_OTHER = frozenset({"DINO_EXPLORER_ARDUSUB"})
DEFAULT_CONFIG = Path(__file__).resolve().parent.parent.parent / "config" / "default.toml"


@dataclass(frozen=True)
class AnalysisConfig:
    rate_hz: float = field(default=10.0, metadata=rng(0.5, 60.0))
    when_behind: Literal["skip", "wait"] = "skip"
    overlap: bool = True


@dataclass(frozen=True)
class ModelsConfig:
    encoder: Literal["lite", "onnx", "efficientnet-lite0", "dinov2-s"] = "lite"
    encoder_path: str = ""
    motion: Literal["dis", "raft"] = "dis"
    motion_path: str = ""
    dis_preset: Literal["ultrafast", "fast", "medium"] = "fast"
    flow_width: int = field(default=320, metadata=rng(32, 4096))
    predictor_checkpoint: str = ""
    predictor_onnx: str = ""
    predictor_onnx_naive: str = ""
    threads: int = field(default=0, metadata=rng(0, 256))
    # onnxruntime execution providers for the ONNX encoder and RAFT, in priority order
    # (dino_explorer.companion.model_files.onnx_session.PROVIDERS); CPU always closes the list.
    providers: tuple[Literal["cpu", "cuda", "tensorrt", "openvino"], ...] = ("cpu",)
    trt_cache_dir: str = ""
    trt_fp16: bool = False

    def __post_init__(self) -> None:
        if not self.providers:
            raise ValueError('providers must name at least one provider, e.g. ["cpu"]')
        if len(set(self.providers)) != len(self.providers):
            raise ValueError(f"providers lists a provider twice: {list(self.providers)}")


@dataclass(frozen=True)
class PredictorConfig:
    window: int = field(default=50, metadata=rng(1, 2000))
    hidden: int = field(default=256, metadata=rng(1, 4096))
    layers: int = field(default=2, metadata=rng(1, 8))
    lr: float = field(default=0.001, metadata=rng(0.0, 1.0))
    lam: float = field(default=0.5, metadata=rng(0.0, 100.0))
    adapt: bool = True
    update_every: int = field(default=1, metadata=rng(1, 1000))
    mode: Literal["window", "stream"] = "window"
    seed: int = field(default=0, metadata=rng(0, 2**31 - 1))
    cue_align: Literal["lagged", "current"] = "lagged"
    torch_threads: int = field(default=1, metadata=rng(1, 64))
    naive: Literal["auto", "on", "off"] = "auto"


@dataclass(frozen=True)
class SurpriseConfig:
    """``[surprise]``: which detector the daemon's triggers come from, and each detector family's
    parameters as its own sub-table that is its params dataclass (``[surprise.excess]`` is
    :class:`ExcessParams`, ``[surprise.region]`` :class:`RegionParams`, ``[surprise.onset]``
    :class:`OnsetParams`): a field added there is a
    key, with its bounds, without more wiring."""

    # dino_explorer/companion/surprise/detectors/registry.py: "region" (the region score's excess), "pooled"
    # (the compensated GRU's S_t over its expectation), "paper" (the paper's raw S_comp)
    detector: Literal["region", "pooled", "paper"] = "region"
    excess: ExcessParams = ExcessParams()
    region: RegionParams = RegionParams()
    # the region detector's onset channels (dino_explorer/companion/surprise/onset.py); off by default
    onset: OnsetParams = OnsetParams()


@dataclass(frozen=True)
class CameraConfig:
    source: str = "0"
    width: int = field(default=0, metadata=rng(0, 8192))
    height: int = field(default=0, metadata=rng(0, 8192))
    fps: float = field(default=0.0, metadata=rng(0.0, 240.0))
    realtime: bool = True
    loop: bool = False
    queue_size: int = field(default=4, metadata=rng(1, 256))
    stall_timeout_s: float = field(default=2.0, metadata=rng(0.05, 600.0))
    reconnect_min_s: float = field(default=0.5, metadata=rng(0.01, 600.0))
    reconnect_max_s: float = field(default=10.0, metadata=rng(0.01, 3600.0))
    first_frame_timeout_s: float = field(default=30.0, metadata=rng(0.0, 86400.0))

    def __post_init__(self) -> None:
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ValueError(
                f"reconnect_min_s = {self.reconnect_min_s} is larger than reconnect_max_s = {self.reconnect_max_s}"
            )


@dataclass(frozen=True)
class MavlinkConfig:
    enabled: bool = True
    connection: str = "udpin:0.0.0.0:14555"
    baud: int = field(default=115200, metadata=rng(1200, 4_000_000))
    dialect: Literal["common", "ardupilotmega"] = "ardupilotmega"
    system_id: int = field(default=0, metadata=rng(0, 255))
    component_id: int = field(default=192, metadata=rng(1, 255))
    heartbeat_hz: float = field(default=1.0, metadata=rng(0.1, 50.0))
    link_timeout_s: float = field(default=3.0, metadata=rng(0.1, 600.0))
    wait_vehicle_s: float = field(default=5.0, metadata=rng(0.0, 600.0))
    telemetry: bool = True
    rate_scale_rad_s: float = field(default=3.14159, metadata=rng(1e-6, 1000.0))
    attitude_hz: float = field(default=20.0, metadata=rng(0.0, 200.0))
    position_hz: float = field(default=2.0, metadata=rng(0.0, 200.0))
    servo_hz: float = field(default=5.0, metadata=rng(0.0, 200.0))
    surprise_every: int = field(default=1, metadata=rng(0, 10_000))
    status_hz: float = field(default=1.0, metadata=rng(0.01, 50.0))
    # MAVLink camera protocol component (dino_explorer/companion/mavlink/camera.py); 0 = off. QGroundControl
    # discovers cameras only at MAV_COMP_ID_CAMERA..CAMERA6 (100-105); BlueOS's camera manager
    # numbers its streams from 100 up, so the preferred id is the top one. The id is taken after
    # listening camera_id_probe_s for the other cameras' heartbeats (0: at once); the highest free
    # id when the preferred one is in use, then or later.
    camera_component_id: int = field(default=105, metadata=rng(0, 105))
    camera_id_probe_s: float = field(default=3.0, metadata=rng(0.0, 60.0))
    # Source control (dino_explorer/companion/mavlink/guard.py): systems whose commands are answered; empty =
    # the vehicle's own system id and 255 (GCS).
    allowed_sysids: tuple[int, ...] = ()
    # MAVLink 2 signing key (32-byte file or a MAVProxy passphrase); "" = no signing.
    signing_key_file: str = ""
    # udpin: at most this many peers receive our output, each until silent for the timeout.
    udp_max_peers: int = field(default=8, metadata=rng(1, 64))
    udp_peer_timeout_s: float = field(default=10.0, metadata=rng(0.5, 3600.0))

    def __post_init__(self) -> None:
        bad = [s for s in self.allowed_sysids if not 1 <= s <= 255]
        if bad:
            raise ValueError(f"allowed_sysids: {bad[0]} is not a system id [1, 255]")
        if 0 < self.camera_component_id < 100:
            raise ValueError(
                f"camera_component_id = {self.camera_component_id} is not a camera component "
                "id; use 100-105 (MAV_COMP_ID_CAMERA..CAMERA6, the ones QGroundControl "
                "discovers) or 0 for no camera component"
            )


@dataclass(frozen=True)
class UplinkConfig:
    enabled: bool = True
    host: str = "192.168.2.1"
    # not 5600: BlueOS's camera manager sends its streams to 192.168.2.1:5600, 5602, ... (docs/blueos.md)
    port: int = field(default=5620, metadata=rng(1, 65535))
    codec: Literal["libx264", "h264_v4l2m2m"] = "libx264"
    bitrate: int = field(default=2_000_000, metadata=rng(10_000, 100_000_000))
    width: int = field(default=0, metadata=rng(0, 8192))
    height: int = field(default=0, metadata=rng(0, 8192))
    base_fps: float = field(default=1.0, metadata=rng(0.01, 240.0))
    base_bitrate: int = field(default=240_000, metadata=rng(10_000, 100_000_000))  # the base-rate frames
    window_s: float = field(default=3.0, metadata=rng(0.0, 600.0))
    sdp_path: str = ""


@dataclass(frozen=True)
class ClipsConfig:
    enabled: bool = True
    dir: str = "clips"
    max_count: int = field(default=500, metadata=rng(1, 10**7))
    max_bytes: int = field(default=2_000_000_000, metadata=rng(1, 2**50))
    # raw frames of the seconds before a trigger is confirmed (uplink/ring.py): 8 s of 640x360 I420 at 30 FPS is 83 MB
    ring_mb: int = field(default=256, metadata=rng(8, 1 << 20))
    http_enabled: bool = True
    http_bind: str = "0.0.0.0"
    http_port: int = field(default=8090, metadata=rng(0, 65535))
    url_host: str = ""
    http_token: str = ""
    http_token_file: str = ""
    http_max_connections: int = field(default=8, metadata=rng(1, 1024))
    # from one client address at once: slow clients from one place cannot take every slot
    http_max_per_client: int = field(default=4, metadata=rng(1, 1024))
    http_timeout_s: float = field(default=10.0, metadata=rng(0.1, 600.0))


@dataclass(frozen=True)
class StateConfig:
    dir: str = ""
    event_log: str = "events.jsonl"
    shutdown_timeout_s: float = field(default=10.0, metadata=rng(0.1, 600.0))

    def __post_init__(self) -> None:
        parts = Path(self.event_log).parts
        if not parts or self.event_log.endswith("/") or any(p in (".", "..") for p in self.event_log.split("/")):
            raise ValueError(f"event_log = {self.event_log!r} must name a file inside the state directory")


@dataclass(frozen=True)
class LoggingConfig:
    level: Literal["debug", "info", "warning", "error"] = "info"
    status_interval_s: float = field(default=30.0, metadata=rng(0.0, 86400.0))


@dataclass(frozen=True)
class Config:
    analysis: AnalysisConfig = AnalysisConfig()
    models: ModelsConfig = ModelsConfig()
    predictor: PredictorConfig = PredictorConfig()
    extractor: ExtractorParams = (
        ExtractorParams()
    )  # the extractor's own parameters (dino_explorer/companion/surprise/extractor.py)
    surprise: SurpriseConfig = SurpriseConfig()
    camera: CameraConfig = CameraConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    uplink: UplinkConfig = UplinkConfig()
    clips: ClipsConfig = ClipsConfig()
    state: StateConfig = StateConfig()
    logging: LoggingConfig = LoggingConfig()
    source: str = "<defaults>"


def config_from_dict(data: Mapping[str, Any], source: str = "<dict>", env: Mapping[str, str] | None = None) -> Config:
    env = os.environ if env is None else env
    hints = typing.get_type_hints(Config)
    sections = {f.name for f in dataclasses.fields(Config) if f.name != "source"}
    unknown = sorted(set(data) - sections)
    if unknown:
        raise UserError(f"{source}: unknown section [{unknown[0]}]; valid sections: {', '.join(sorted(sections))}")
    check_env(Config, env, ENV_PREFIX, ENV_OTHER, skip=("source",))
    kwargs: dict[str, Any] = {"source": source}
    for name in sections:
        raw = data.get(name, {})
        if not isinstance(raw, dict):
            raise UserError(f"{source}: [{name}] must be a table, got {raw!r}")
        kwargs[name] = build(hints[name], raw, Where(source, "section"), (name,), env, ENV_PREFIX)
    return Config(**kwargs)


def load_config(path: Path | str | None = None, env: Mapping[str, str] | None = None) -> Config:
    """Load ``path`` (None: built-in defaults, overridable from the environment)."""
    if path is None:
        return config_from_dict({}, "<defaults>", env)
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"config file {path}: no such file") from None
    except OSError as exc:
        raise UserError(f"config file {path}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        line = path.read_bytes()[: exc.start].count(b"\n") + 1
        raise UserError(
            f"config file {path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}, "
            f"line {line}); TOML files are UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"config file {path}: invalid TOML ({exc})") from None
    return config_from_dict(data, str(path), env)
