"""Strict loading of ONNX model files: metadata, names, shapes, missing/corrupt files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import (
    EncoderMeta,
    MotionMeta,
    PredictorMeta,
    encode_meta,
    load_model,
    parse_meta,
    read_meta,
)
from dino_explorer.companion.perception.encoders.onnx_dinov3 import OnnxDinoEncoder, preprocess
from dino_explorer.companion.perception.motion.raft_onnx import RaftOnnxMotion, to_raft_input

ENC_META = EncoderMeta(
    arch="tiny",
    patch_size=16,
    input_size=(32, 48),
    mean=(0.5, 0.25, 0.125),
    std=(0.5, 0.5, 0.25),
    dim=3,
    num_register_tokens=4,
    checkpoint_sha256="ab" * 32,
    exporter={"torch": "x"},
)


def _encoder_graph(
    path: Path, meta: EncoderMeta | None, in_name: str = "pixel_values", h: int = 32, w: int = 48
) -> Path:
    """A hand-made 'encoder': patches = 16x16 average pool of the input (channels as D=3),
    pooled = mean of the patches. Enough to exercise the runtime wrapper exactly."""
    x = helper.make_tensor_value_info(in_name, TensorProto.FLOAT, ["batch", 3, h, w])
    pooled = helper.make_tensor_value_info("pooled", TensorProto.FLOAT, ["batch", 3])
    patches = helper.make_tensor_value_info("patches", TensorProto.FLOAT, ["batch", h // 16, w // 16, 3])
    nodes = [
        helper.make_node("AveragePool", [in_name], ["grid"], kernel_shape=[16, 16], strides=[16, 16]),
        helper.make_node("Transpose", ["grid"], ["patches"], perm=[0, 2, 3, 1]),
        helper.make_node("ReduceMean", ["grid"], ["pooled"], axes=[2, 3], keepdims=0),
    ]
    graph = helper.make_graph(nodes, "enc", [x], [pooled, patches])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    if meta is not None:
        for k, v in encode_meta(meta).items():
            model.metadata_props.add(key=k, value=v)
    onnx.save(model, str(path))
    return path


def test_metadata_round_trip_all_kinds() -> None:
    metas = [
        ENC_META,
        MotionMeta("raft_small", (128, 160), 6, "cd" * 32, {"torch": "2"}),
        PredictorMeta("comp", 384, 2, 50, "lagged", 256, 2, "ef" * 32, {"onnx": "1"}),
    ]
    for meta in metas:
        props = encode_meta(meta)
        assert props["dino_explorer.kind"] in ("encoder", "motion", "predictor")
        assert props["dino_explorer.arch" if hasattr(meta, "arch") else "dino_explorer.variant"] in (
            "tiny",
            "raft_small",
            "comp",
        )
        assert parse_meta(props, type(meta), "f.onnx") == meta
    assert encode_meta(ENC_META)["dino_explorer.input_size"] == "[32, 48]"


def test_wrong_kind_and_missing_key(tmp_path: Path) -> None:
    props = encode_meta(ENC_META)
    with pytest.raises(UserError, match=r"m\.onnx: expected an exported motion model"):
        parse_meta(props, MotionMeta, "m.onnx")
    del props["dino_explorer.dim"]
    with pytest.raises(UserError, match=r"e\.onnx: metadata key 'dino_explorer\.dim' is missing"):
        parse_meta(props, EncoderMeta, "e.onnx")
    props = encode_meta(ENC_META) | {"dino_explorer.dim": '"big"'}
    with pytest.raises(UserError, match=r"dino_explorer\.dim' is invalid"):
        parse_meta(props, EncoderMeta, "e.onnx")
    path = _encoder_graph(tmp_path / "nometa.onnx", None)
    with pytest.raises(UserError, match=r"nometa\.onnx: expected an exported encoder model.*no dino_explorer"):
        OnnxDinoEncoder(path)


def test_missing_and_corrupt_files(tmp_path: Path) -> None:
    with pytest.raises(UserError, match=r"absent\.onnx: no such file"):
        OnnxDinoEncoder(tmp_path / "absent.onnx")
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"\x08\x07not an onnx file" * 10)
    with pytest.raises(UserError, match=r"corrupt\.onnx: not a loadable ONNX file"):
        OnnxDinoEncoder(bad)
    good = _encoder_graph(tmp_path / "good.onnx", ENC_META)
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(UserError, match=r"truncated\.onnx"):
        RaftOnnxMotion(truncated)


def test_wrong_input_name_and_shape(tmp_path: Path) -> None:
    path = _encoder_graph(tmp_path / "name.onnx", ENC_META, in_name="images")
    with pytest.raises(UserError, match=r"name\.onnx: inputs are \['images'\], expected \['pixel_values'\]"):
        OnnxDinoEncoder(path)
    # metadata says 32x48 but the graph takes 64x48
    path = _encoder_graph(tmp_path / "shape.onnx", ENC_META, h=64)
    with pytest.raises(
        UserError,
        match=r"shape\.onnx: input 'pixel_values' has shape \(\?, 3, 64, 48\), "
        r"expected \(\?, 3, 32, 48\)",
    ):
        OnnxDinoEncoder(path)
    # an encoder file where a motion model is expected
    with pytest.raises(UserError, match="expected an exported motion model"):
        RaftOnnxMotion(_encoder_graph(tmp_path / "enc.onnx", ENC_META))


def test_encoder_wrapper_preprocessing_is_exact(tmp_path: Path) -> None:
    enc = OnnxDinoEncoder(_encoder_graph(tmp_path / "enc.onnx", ENC_META), threads=1)
    assert enc.name == "onnx" and enc.dim == 3
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, size=(32, 48, 3), dtype=np.uint8)  # already at the input size
    out = enc.encode(frame)
    # hand computation: normalise, 16x16 block means, then their mean
    norm = (frame / 255.0 - np.array([0.5, 0.25, 0.125])) / np.array([0.5, 0.5, 0.25])
    blocks = norm.reshape(2, 16, 3, 16, 3).mean(axis=(1, 3))
    assert out.patches.shape == (2, 3, 3)
    np.testing.assert_allclose(out.patches, blocks, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out.pooled, norm.mean(axis=(0, 1)), rtol=1e-5, atol=1e-5)
    # a larger frame is resized to the file's size first
    assert enc.encode(np.zeros((240, 320, 3), np.uint8)).patches.shape == (2, 3, 3)
    np.testing.assert_allclose(
        preprocess(np.full((32, 48, 3), 255, np.uint8), (32, 48), (0.5,) * 3, (0.5,) * 3), np.ones((1, 3, 32, 48))
    )
    np.testing.assert_allclose(to_raft_input(np.zeros((8, 8, 3), np.uint8), (8, 8)), -np.ones((1, 3, 8, 8)))


def test_read_meta_and_load_model(tmp_path: Path) -> None:
    path = _encoder_graph(tmp_path / "enc.onnx", ENC_META)
    assert read_meta(path, EncoderMeta) == ENC_META
    model = load_model(
        path,
        EncoderMeta,
        lambda m: ({"pixel_values": (None, 3, 32, 48)}, {"pooled": (None, 3), "patches": (None, 2, 3, 3)}),
    )
    out = model.run({"pixel_values": np.zeros((2, 3, 32, 48), np.float32)})
    assert set(out) == {"pooled", "patches"} and out["pooled"].shape == (2, 3)
    with pytest.raises(UserError, match=r"outputs are \['pooled', 'patches'\], expected \['pooled'\]"):
        load_model(path, EncoderMeta, lambda m: ({"pixel_values": (None, 3, 32, 48)}, {"pooled": (None, 3)}))
