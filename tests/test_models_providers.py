"""``[models] providers``: onnxruntime execution providers by name, errors naming what is available."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from dino_explorer.companion.config import config_from_dict
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import PROVIDERS, ort_providers
from dino_explorer.companion.perception.encoders.onnx_dinov3 import OnnxDinoEncoder
from dino_explorer.companion.perception.registry import build_encoder
from tests.test_models_onnx_session import ENC_META, _encoder_graph

AVAILABLE = ort.get_available_providers()
MISSING = [alias for alias, full in PROVIDERS.items() if full not in AVAILABLE]


def test_default_is_cpu_and_runs(tmp_path: Path) -> None:
    cfg = config_from_dict(
        {"models": {"encoder": "onnx", "encoder_path": str(_encoder_graph(tmp_path / "e.onnx", ENC_META))}}, env={}
    )
    assert cfg.models.providers == ("cpu",)
    enc = build_encoder(cfg.models)
    assert enc.model.session.get_providers() == ["CPUExecutionProvider"]
    frame = np.full((32, 48, 3), 255, np.uint8)  # normalised: (1 - mean) / std per channel
    z = enc.encode(frame).pooled
    np.testing.assert_allclose(z, [(1 - 0.5) / 0.5, (1 - 0.25) / 0.5, (1 - 0.125) / 0.25], rtol=1e-6)


def test_cpu_always_closes_the_list() -> None:
    assert ort_providers(["cpu"]) == ("CPUExecutionProvider",)
    if "CUDAExecutionProvider" in AVAILABLE:
        assert ort_providers(["cuda"]) == ("CUDAExecutionProvider", "CPUExecutionProvider")


@pytest.mark.skipif(not MISSING, reason="every provider alias is available in this onnxruntime build")
def test_unavailable_provider_names_the_available_ones(tmp_path: Path) -> None:
    alias = MISSING[0]
    cfg = config_from_dict(
        {
            "models": {
                "encoder": "onnx",
                "providers": [alias, "cpu"],
                "encoder_path": str(_encoder_graph(tmp_path / "e.onnx", ENC_META)),
            }
        },
        env={},
    )
    with pytest.raises(UserError) as err:
        build_encoder(cfg.models)
    msg = str(err.value)
    assert "\n" not in msg
    assert f"{alias!r} ({PROVIDERS[alias]}) is not available" in msg
    assert f"available: {', '.join(AVAILABLE)}" in msg


def test_unknown_provider_name() -> None:
    with pytest.raises(UserError, match=r"providers\[1\] = 'gpu' is not valid; choose one of 'cpu', 'cuda'"):
        config_from_dict({"models": {"providers": ["cpu", "gpu"]}}, env={})
    with pytest.raises(UserError) as err:  # the library function, called without the config's check
        ort_providers(["gpu"])
    assert "'gpu' is not a provider name" in str(err.value)
    assert f"this onnxruntime has {', '.join(AVAILABLE)}" in str(err.value)


def test_provider_list_bounds_and_env() -> None:
    with pytest.raises(UserError, match="at least one provider"):
        config_from_dict({"models": {"providers": []}}, env={})
    with pytest.raises(UserError, match="twice"):
        config_from_dict({"models": {"providers": ["cpu", "cpu"]}}, env={})
    cfg = config_from_dict({}, env={"DINO_EXPLORER_MODELS_PROVIDERS": "tensorrt, cuda"})
    assert cfg.models.providers == ("tensorrt", "cuda")


@pytest.mark.skipif("TensorrtExecutionProvider" not in AVAILABLE, reason="no TensorRT in this onnxruntime")
def test_tensorrt_options(tmp_path: Path) -> None:
    (spec, *_rest) = ort_providers(["tensorrt"], str(tmp_path), trt_fp16=True)
    assert spec == (
        "TensorrtExecutionProvider",
        {"trt_fp16_enable": "True", "trt_engine_cache_enable": "True", "trt_engine_cache_path": str(tmp_path)},
    )


def test_dropped_provider_is_an_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """onnxruntime drops a provider whose libraries fail to load with only a log line; the wrapper
    turns that into an error. Simulated: the session reports only CPU for a CUDA request."""
    from dino_explorer.companion.model_files import onnx_session

    real = ort.InferenceSession

    def fake(path: str, sess_options: ort.SessionOptions, providers: list) -> ort.InferenceSession:
        return real(path, sess_options=sess_options, providers=["CPUExecutionProvider"])

    monkeypatch.setattr(onnx_session.ort, "InferenceSession", fake)
    with pytest.raises(UserError, match=r"could not start CUDAExecutionProvider .*running on CPUExecutionProvider"):
        OnnxDinoEncoder(
            _encoder_graph(tmp_path / "e.onnx", ENC_META), providers=("CUDAExecutionProvider", "CPUExecutionProvider")
        )
