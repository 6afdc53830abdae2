"""ONNX Runtime session wrapping: load a file, read its metadata, check its interface strictly.

Every model file the vehicle loads goes through :func:`load_model`. A missing or corrupt file,
a file of the wrong kind, missing metadata, or inputs/outputs whose names, element types or
shapes differ from what the caller expects all raise :class:`~dino_explorer.companion.errors.UserError` naming
the file and what was expected.

Metadata lives in the ONNX ``metadata_props`` under the prefix ``dino_explorer.``. Values are
strings; structured values (numbers, lists, dicts) are JSON. ``dino_explorer.kind`` names the
model family (``encoder``, ``motion``, ``predictor``). The typed views are the frozen dataclasses
below; :func:`encode_meta` writes them (used by the exporters) and :func:`parse_meta` reads them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import onnxruntime as ort

from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)

META_PREFIX = "dino_explorer."
KIND_KEY = META_PREFIX + "kind"

#: A dimension the caller expects: an int must match exactly; ``None`` accepts anything
#: (a symbolic/dynamic dimension or any fixed size).
Dim = int | None
Shape = tuple[Dim, ...]

GraphOpt = Literal["disable", "basic", "extended", "all"]
_GRAPH_OPT = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


@dataclass(frozen=True)
class EncoderMeta:
    """Metadata of an exported encoder (``kind = encoder``): DINOv3, or a pretrained CNN / ViT
    imported from a PyPI wheel (``patch_size`` is then the feature map's stride)."""

    arch: str
    patch_size: int
    input_size: tuple[int, int]  # (H, W)
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    dim: int
    num_register_tokens: int
    checkpoint_sha256: str
    exporter: dict[str, str]
    #: where the weights came from (package and file, cut layer); optional so that files
    #: exported before it existed still load
    source: str = ""

    @property
    def grid(self) -> tuple[int, int]:
        return self.input_size[0] // self.patch_size, self.input_size[1] // self.patch_size


@dataclass(frozen=True)
class MotionMeta:
    """Metadata of an exported RAFT flow model (``kind = motion``)."""

    arch: str
    input_size: tuple[int, int]  # (H, W)
    iters: int
    checkpoint_sha256: str
    exporter: dict[str, str]


@dataclass(frozen=True)
class PredictorMeta:
    """Metadata of an exported GRU predictor (``kind = predictor``)."""

    variant: str
    d_latent: int
    d_cue: int
    window: int
    cue_align: str  # "lagged" | "current" (dino_explorer.companion.surprise.predictor_online)
    hidden: int
    layers: int
    checkpoint_sha256: str
    exporter: dict[str, str]


KINDS: dict[str, type] = {"encoder": EncoderMeta, "motion": MotionMeta, "predictor": PredictorMeta}
M = TypeVar("M", EncoderMeta, MotionMeta, PredictorMeta)


def kind_of(meta_cls: type) -> str:
    return next(k for k, v in KINDS.items() if v is meta_cls)


def encode_meta(meta: EncoderMeta | MotionMeta | PredictorMeta) -> dict[str, str]:
    """Typed metadata -> ``metadata_props`` strings (kind included)."""
    out = {KIND_KEY: kind_of(type(meta))}
    for f in dataclasses.fields(meta):
        value = getattr(meta, f.name)
        out[META_PREFIX + f.name] = value if isinstance(value, str) else json.dumps(value)
    return out


def _convert(raw: str, tp: Any) -> Any:
    if tp is str:
        return raw
    value = json.loads(raw)
    origin = typing.get_origin(tp)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"expected an integer, got {raw!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list) or len(value) != len(args):
            raise ValueError(f"expected a list of {len(args)}, got {raw!r}")
        return tuple(_convert(json.dumps(v), a) for v, a in zip(value, args, strict=True))
    if tp is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ValueError(f"expected a number, got {raw!r}")
        return float(value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"expected a JSON object, got {raw!r}")
        return {str(k): str(v) for k, v in value.items()}
    raise TypeError(f"unsupported metadata type {tp}")  # programming error


def parse_meta(props: Mapping[str, str], meta_cls: type[M], path: Path | str) -> M:
    """``metadata_props`` -> typed metadata; wrong kind or missing/invalid keys -> UserError."""
    want = kind_of(meta_cls)
    kind = props.get(KIND_KEY)
    if kind != want:
        got = "no dino_explorer metadata" if kind is None else f"kind {kind!r}"
        raise UserError(f"{path}: expected an exported {want} model ({KIND_KEY}={want!r}), found {got}")
    hints = typing.get_type_hints(meta_cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(meta_cls):
        key = META_PREFIX + f.name
        if key not in props and f.default is not dataclasses.MISSING:
            continue  # optional key: the dataclass default applies
        if key not in props:
            raise UserError(f"{path}: metadata key {key!r} is missing (re-export the file)")
        try:
            values[f.name] = _convert(props[key], hints[f.name])
        except ValueError as exc:
            raise UserError(f"{path}: metadata key {key!r} is invalid: {exc}") from exc
    return meta_cls(**values)


def session_options(threads: int = 0, graph_opt: GraphOpt = "all") -> ort.SessionOptions:
    """Session options: ``threads`` intra-op threads (0 = onnxruntime's default)."""
    if threads < 0:
        raise UserError(f"threads must be >= 0, got {threads}")
    if graph_opt not in _GRAPH_OPT:
        raise UserError(f"graph optimisation {graph_opt!r} unknown; choose one of {', '.join(_GRAPH_OPT)}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = _GRAPH_OPT[graph_opt]
    # No busy-waiting of the intra-op threads between runs: they would burn the cores the frame
    # loop (H.264, flow, GRU) needs right after each encoder run (docs/performance.md, "Why the
    # code is as it is").
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


#: ``[models] providers`` names -> onnxruntime execution providers; the list is in priority order.
PROVIDERS = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
}
#: What :func:`ort.InferenceSession` takes: a provider name or ``(name, options)``.
ProviderSpec = str | tuple[str, dict[str, str]]
CPU_ONLY: tuple[ProviderSpec, ...] = ("CPUExecutionProvider",)


def ort_providers(names: Sequence[str], trt_cache_dir: str = "", trt_fp16: bool = False) -> tuple[ProviderSpec, ...]:
    """``[models] providers`` -> the session's provider list; a name this onnxruntime build lacks
    -> UserError naming the ones it has (``onnxruntime.get_available_providers()``).

    The CPU provider always ends the list: onnxruntime runs there whatever an accelerator's
    provider does not support, so naming it explicitly only makes the order visible."""
    available = ort.get_available_providers()
    out: list[ProviderSpec] = []
    for name in names:
        full = PROVIDERS.get(name)
        if full is None:
            raise UserError(
                f"[models] providers: {name!r} is not a provider name; choose from "
                f"{', '.join(PROVIDERS)} (this onnxruntime has {', '.join(available)})"
            )
        if full not in available:
            raise UserError(
                f"[models] providers: {name!r} ({full}) is not available in this onnxruntime "
                f"{ort.__version__}; available: {', '.join(available)} (docs/models.md, Jetson)"
            )
        if full == "TensorrtExecutionProvider":
            # Without an engine cache TensorRT rebuilds its engines at every start (minutes on a Jetson).
            opts = {"trt_fp16_enable": str(trt_fp16)}
            if trt_cache_dir:
                opts |= {
                    "trt_engine_cache_enable": "True",
                    "trt_engine_cache_path": str(Path(trt_cache_dir).expanduser()),
                }
            out.append((full, opts))
        elif full not in out:
            out.append(full)
    if "CPUExecutionProvider" not in out:
        out.append("CPUExecutionProvider")
    return tuple(out)


def _provider_name(spec: ProviderSpec) -> str:
    return spec if isinstance(spec, str) else spec[0]


def open_session(
    path: Path | str, threads: int = 0, graph_opt: GraphOpt = "all", providers: Sequence[ProviderSpec] = CPU_ONLY
) -> ort.InferenceSession:
    """Open an ONNX file on ``providers`` (from :func:`ort_providers`); missing/unreadable/corrupt
    -> UserError, and so is a provider onnxruntime could not start (it would silently fall back)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"ONNX model {p}: no such file")
    try:
        session = ort.InferenceSession(
            str(p), sess_options=session_options(threads, graph_opt), providers=list(providers)
        )
    except UserError:
        raise
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf/... classes
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise UserError(f"ONNX model {p}: not a loadable ONNX file ({first[:200]})") from exc
    # A provider whose libraries fail to load (CUDA/cuDNN/TensorRT missing or mismatched) is dropped
    # by onnxruntime with only a log line: the user asked for the accelerator, so say so instead.
    started = session.get_providers()
    missing = [_provider_name(s) for s in providers if _provider_name(s) not in started]
    if missing:
        raise UserError(
            f"ONNX model {p}: onnxruntime could not start {', '.join(missing)} (see its log "
            f"above); running on {', '.join(started)}"
        )
    return session


def _fmt(shape: Sequence[Any]) -> str:
    return "(" + ", ".join("?" if d is None or isinstance(d, str) else str(d) for d in shape) + ")"


def check_io(
    session: ort.InferenceSession, path: Path | str, inputs: Mapping[str, Shape], outputs: Mapping[str, Shape]
) -> None:
    """Exact input/output names (and order), float32 element type and shapes, else UserError."""
    for role, got_args, want in (("inputs", session.get_inputs(), inputs), ("outputs", session.get_outputs(), outputs)):
        names = [a.name for a in got_args]
        if names != list(want):
            raise UserError(f"{path}: {role} are {names}, expected {list(want)}")
        for arg in got_args:
            exp = want[arg.name]
            if arg.type != "tensor(float)":
                raise UserError(f"{path}: {role[:-1]} {arg.name!r} has type {arg.type}, expected tensor(float)")
            shape = list(arg.shape)
            ok = len(shape) == len(exp) and all(
                e is None or (isinstance(g, int) and g == e) for g, e in zip(shape, exp, strict=True)
            )
            if not ok:
                raise UserError(f"{path}: {role[:-1]} {arg.name!r} has shape {_fmt(shape)}, expected {_fmt(exp)}")


class OnnxModel:
    """A checked session plus its typed metadata; :meth:`run` returns outputs by name."""

    def __init__(self, path: Path, session: ort.InferenceSession, meta: Any) -> None:
        self.path = path
        self.session = session
        self.meta = meta
        self.output_names = [o.name for o in session.get_outputs()]

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        outs = self.session.run(self.output_names, dict(feeds))
        return dict(zip(self.output_names, outs, strict=True))


def load_model(
    path: Path | str,
    meta_cls: type[M],
    expect: typing.Callable[[M], tuple[Mapping[str, Shape], Mapping[str, Shape]]],
    threads: int = 0,
    graph_opt: GraphOpt = "all",
    providers: Sequence[ProviderSpec] = CPU_ONLY,
) -> OnnxModel:
    """Open ``path``, parse its ``meta_cls`` metadata and check the interface ``expect(meta)``."""
    p = Path(path)
    session = open_session(p, threads, graph_opt, providers)
    meta = parse_meta(session.get_modelmeta().custom_metadata_map, meta_cls, p)
    inputs, outputs = expect(meta)
    check_io(session, p, inputs, outputs)
    log.info(
        "loaded %s model %s (%s) on %s",
        kind_of(meta_cls),
        p,
        getattr(meta, "arch", ""),
        ", ".join(session.get_providers()),
    )
    return OnnxModel(p, session, meta)


def read_meta(path: Path | str, meta_cls: type[M]) -> M:
    """Typed metadata of a file without checking its interface (e.g. for ``D`` checks)."""
    p = Path(path)
    return parse_meta(open_session(p, 1, "disable").get_modelmeta().custom_metadata_map, meta_cls, p)
