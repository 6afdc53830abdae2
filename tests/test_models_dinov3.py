"""DINOv3 export: a tiny randomly initialised DINOv3ViTModel (real token layout: CLS + 4 register
tokens + patches) exported to ONNX, checked against torch, the official key layout, and the
runtime encoder."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import torch

from dino_explorer.companion.cli import main as cli_main
from dino_explorer.companion.errors import UserError
from dino_explorer.companion.model_files.onnx_session import EncoderMeta, read_meta
from dino_explorer.companion.perception.encoders.onnx_dinov3 import OnnxDinoEncoder
from dino_explorer.export.dinov3 import LoadedDino, build_from_official, export_dinov3, load_dinov3
from dino_explorer.export.official_keys import ArchSpec

transformers = pytest.importorskip("transformers")

H, W, REG, D = 64, 96, 4, 64
MEAN = np.array([0.485, 0.456, 0.406])
STD = np.array([0.229, 0.224, 0.225])


def tiny_model(gated: bool, seed: int = 0) -> torch.nn.Module:
    cfg = transformers.DINOv3ViTConfig(
        hidden_size=D,
        intermediate_size=96,
        num_hidden_layers=2,
        num_attention_heads=4,
        patch_size=16,
        image_size=H,
        num_register_tokens=REG,
        use_gated_mlp=gated,
        hidden_act="silu" if gated else "gelu",
        attn_implementation="eager",
    )
    torch.manual_seed(seed)
    model = transformers.DINOv3ViTModel(cfg).eval()
    with torch.no_grad():  # make every tensor non-trivial (default init leaves norms at 1/0, scales at 1)
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def to_official(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Independent inverse of the documented mapping: HF tensors -> facebookresearch names."""
    sd = model.state_dict()
    d = model.config.hidden_size
    out = {
        "cls_token": sd["embeddings.cls_token"],
        "storage_tokens": sd["embeddings.register_tokens"],
        "mask_token": sd["embeddings.mask_token"][0],
        "patch_embed.proj.weight": sd["embeddings.patch_embeddings.weight"],
        "patch_embed.proj.bias": sd["embeddings.patch_embeddings.bias"],
        "norm.weight": sd["norm.weight"],
        "norm.bias": sd["norm.bias"],
        "rope_embed.periods": torch.ones(d // 16),
    }
    gated = model.config.use_gated_mlp
    for i in range(model.config.num_hidden_layers):
        p, a = f"model.layer.{i}.", f"model.layer.{i}.attention."
        b = f"blocks.{i}."
        out[b + "attn.qkv.weight"] = torch.cat([sd[a + f"{x}_proj.weight"] for x in "qkv"])
        # a random k bias that the official mask zeroes out, as in the released checkpoints
        out[b + "attn.qkv.bias"] = torch.cat([sd[a + "q_proj.bias"], torch.randn(d), sd[a + "v_proj.bias"]])
        out[b + "attn.qkv.bias_mask"] = torch.cat([torch.ones(d), torch.zeros(d), torch.ones(d)])
        out[b + "attn.proj.weight"], out[b + "attn.proj.bias"] = sd[a + "o_proj.weight"], sd[a + "o_proj.bias"]
        for n in (1, 2):
            out[b + f"norm{n}.weight"], out[b + f"norm{n}.bias"] = sd[p + f"norm{n}.weight"], sd[p + f"norm{n}.bias"]
            out[b + f"ls{n}.gamma"] = sd[p + f"layer_scale{n}.lambda1"]
        names = (
            {"w1": "gate_proj", "w2": "up_proj", "w3": "down_proj"} if gated else {"fc1": "up_proj", "fc2": "down_proj"}
        )
        for off, hf in names.items():
            for kind in ("weight", "bias"):
                out[b + f"mlp.{off}.{kind}"] = sd[p + f"mlp.{hf}.{kind}"]
    return {k: v.clone() for k, v in out.items()}


def reference(model: torch.nn.Module, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pooled = mean of patch tokens of last_hidden_state, computed straight from transformers."""
    with torch.no_grad():
        hs = model(pixel_values=torch.from_numpy(x).float()).last_hidden_state.numpy()
    assert hs.shape[1] == 1 + REG + (H // 16) * (W // 16)
    patches = hs[:, 1 + REG :]
    return patches.mean(axis=1), patches.reshape(len(x), H // 16, W // 16, D)


def cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


@pytest.fixture(scope="module")
def hf_export(tmp_path_factory: pytest.TempPathFactory) -> tuple[torch.nn.Module, Path, Path]:
    root = tmp_path_factory.mktemp("dino")
    model = tiny_model(gated=False)
    folder = root / "hf"
    model.save_pretrained(str(folder))
    out = root / "enc.onnx"
    export_dinov3(load_dinov3(folder, None), out, (H, W))
    return model, folder, out


@pytest.mark.slow  # exports a random DINOv3 to ONNX (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_onnx_matches_torch_with_dynamic_batch(hf_export) -> None:
    import onnxruntime as ort

    model, _folder, out = hf_export
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["pixel_values"]
    assert [o.name for o in sess.get_outputs()] == ["pooled", "patches"]
    x = np.random.default_rng(0).normal(size=(3, 3, H, W)).astype(np.float32)  # batch 3, exported with 2
    pooled, patches = sess.run(None, {"pixel_values": x})
    ref_pooled, ref_patches = reference(model, x)
    assert pooled.shape == (3, D) and patches.shape == (3, H // 16, W // 16, D)
    assert cosine(pooled, ref_pooled).min() > 0.9999
    np.testing.assert_allclose(patches, ref_patches, atol=1e-4)
    # pooled is the patch mean, not the CLS token
    with torch.no_grad():
        cls = model(pixel_values=torch.from_numpy(x)).last_hidden_state[:, 0].numpy()
    assert np.abs(pooled - cls).max() > 1e-2
    np.testing.assert_allclose(pooled, patches.mean(axis=(1, 2)), atol=1e-5)


@pytest.mark.slow  # exports a random DINOv3 to ONNX (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_metadata_round_trip(hf_export) -> None:
    _model, folder, out = hf_export
    meta = read_meta(out, EncoderMeta)
    sha = hashlib.sha256((folder / "model.safetensors").read_bytes()).hexdigest()
    assert (meta.patch_size, meta.input_size, meta.dim, meta.num_register_tokens) == (16, (H, W), D, REG)
    assert meta.mean == tuple(MEAN) and meta.std == tuple(STD)
    assert meta.checkpoint_sha256 == sha
    assert meta.exporter["torch"].split("+")[0] == torch.__version__.split("+")[0] and "onnx" in meta.exporter
    assert meta.arch.startswith("custom-d64-l2")


@pytest.mark.slow  # exports a random DINOv3 to ONNX (module fixture): 1.4-4.1 s of the quick loop on the 2-core box
def test_runtime_encoder_runs_exported_file(hf_export) -> None:
    model, _folder, out = hf_export
    enc = OnnxDinoEncoder(out, threads=1)
    assert enc.dim == D
    frame = np.random.default_rng(2).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    got = enc.encode(frame)
    x = ((frame / 255.0 - MEAN) / STD).transpose(2, 0, 1)[None].astype(np.float32)
    ref_pooled, _ref_patches = reference(model, x)
    assert got.pooled.shape == (D,) and got.patches.shape == (H // 16, W // 16, D)
    assert cosine(got.pooled, ref_pooled[0]) > 0.9999
    assert enc.encode(np.zeros((480, 640, 3), np.uint8)).pooled.shape == (D,)


def converted_pair(gated: bool) -> tuple[torch.nn.Module, torch.nn.Module]:
    """A tiny model and its official-layout state dict converted back."""
    model = tiny_model(gated, seed=3)
    spec = ArchSpec(hidden=D, layers=2, heads=4, gated_mlp=gated, act="silu" if gated else "gelu")
    return model, build_from_official(to_official(model), spec, "tiny")


@pytest.mark.parametrize("gated", [False, True])
def test_official_state_dict_converts_to_the_same_model(gated: bool) -> None:
    model, converted = converted_pair(gated)
    assert not converted.config.key_bias  # the masked k bias is dropped, as transformers does
    x = np.random.default_rng(4).normal(size=(2, 3, H, W)).astype(np.float32)
    (pa, ta), (pb, tb) = reference(model, x), reference(converted, x)
    np.testing.assert_allclose(ta, tb, atol=1e-5)
    np.testing.assert_allclose(pa, pb, atol=1e-5)


@pytest.mark.slow  # two ONNX exports: 2-3 s of the quick loop on the 2-core box
def test_official_state_dict_exports_the_same(tmp_path: Path) -> None:
    model, converted = converted_pair(gated=True)
    a, b = tmp_path / "hf.onnx", tmp_path / "official.onnx"
    mean, std = tuple(MEAN), tuple(STD)
    export_dinov3(LoadedDino(model, "tiny", "0" * 64, mean, std), a, (H, W))
    export_dinov3(LoadedDino(converted, "tiny", "1" * 64, mean, std), b, (H, W))
    frame = np.random.default_rng(4).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    ea, eb = OnnxDinoEncoder(a).encode(frame), OnnxDinoEncoder(b).encode(frame)
    np.testing.assert_allclose(ea.patches, eb.patches, atol=1e-5)
    np.testing.assert_allclose(ea.pooled, eb.pooled, atol=1e-5)


def test_official_pth_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pth = tmp_path / "dinov3_tiny.pth"
    torch.save(to_official(tiny_model(False)), pth)
    out = tmp_path / "enc.onnx"
    # the tiny model is not a released variant: the arch check names the mismatch and choices
    assert cli_main(["export", "dinov3", "--checkpoint", str(pth), "--arch", "vits16", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "does not match --arch vits16" in err and "vitl16" in err and not out.exists()
    assert cli_main(["export", "dinov3", "--checkpoint", str(pth), "--out", str(out)]) == 2
    assert "--arch" in capsys.readouterr().err
    with pytest.raises(UserError, match=r"unexpected keys.*head\.weight"):
        build_from_official(
            to_official(tiny_model(False)) | {"head.weight": torch.zeros(1)}, ArchSpec(D, 2, 4, False, "gelu"), "tiny"
        )


@pytest.mark.slow  # export CLI + INT8 quantization (offline tooling): 1.1 s wall of the quick loop (20:05, load 9)
def test_cli_exports_folder_with_int8(hf_export, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _model, folder, _out = hf_export
    out = tmp_path / "cli.onnx"
    assert (
        cli_main(["export", "dinov3", "--checkpoint", str(folder), "--out", str(out), "--size", f"{H}x{W}", "--int8"])
        == 0
    )
    text = capsys.readouterr().out
    assert f"D={D}" in text and "pooled cosine vs fp32" in text and "speed-up" in text
    int8 = tmp_path / "cli.int8.onnx"
    assert read_meta(int8, EncoderMeta) == read_meta(out, EncoderMeta)
    frame = np.random.default_rng(5).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    a, b = OnnxDinoEncoder(out).encode(frame).pooled, OnnxDinoEncoder(int8).encode(frame).pooled
    assert cosine(a, b) > 0.99
    assert cli_main(["export", "dinov3", "--checkpoint", str(folder), "--out", str(out), "--size", "70"]) == 2
    assert "multiples of the patch size 16" in capsys.readouterr().err


@pytest.mark.slow
def test_release_sized_vits16plus_pth_via_cli(tmp_path: Path) -> None:
    """A randomly initialised model with the shapes of the released ViT-S+/16 (SwiGLU), saved in
    the official layout and exported by the CLI with ``--arch vits16plus`` at 224."""
    cfg = transformers.DINOv3ViTConfig(
        hidden_size=384,
        intermediate_size=1536,
        num_hidden_layers=12,
        num_attention_heads=6,
        patch_size=16,
        num_register_tokens=4,
        use_gated_mlp=True,
        hidden_act="silu",
        attn_implementation="eager",
    )
    torch.manual_seed(7)
    model = transformers.DINOv3ViTModel(cfg).eval()
    pth, out = tmp_path / "dinov3_vits16plus.pth", tmp_path / "vits16plus.onnx"
    torch.save(to_official(model), pth)
    assert cli_main(["export", "dinov3", "--checkpoint", str(pth), "--arch", "vits16plus", "--out", str(out)]) == 0
    meta = read_meta(out, EncoderMeta)
    assert (meta.arch, meta.input_size, meta.dim, meta.grid) == ("vits16plus", (224, 224), 384, (14, 14))
    frame = np.random.default_rng(8).integers(0, 256, size=(224, 224, 3), dtype=np.uint8)
    x = ((frame / 255.0 - MEAN) / STD).transpose(2, 0, 1)[None].astype(np.float32)
    with torch.no_grad():
        ref = model(pixel_values=torch.from_numpy(x)).last_hidden_state[0, 5:].mean(0).numpy()
    assert cosine(OnnxDinoEncoder(out).encode(frame).pooled, ref) > 0.9999
