"""The numpy GRU (the vehicle's runtime, no torch) against torch's nn.GRU, autograd and the torch
online predictor; and the daemon's path importing no torch at all."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from dino_explorer.companion.surprise.gru_numpy import GRUWeights, backward, forward, init_weights, surprise_and_grad
from dino_explorer.companion.surprise.predictor_numpy import NumpyOnlinePredictor, NumpyStreamingPredictor, make_online
from dino_explorer.companion.surprise.predictor_online import OnlinePredictor, build_model
from dino_explorer.companion.surprise.score import surprise_torch
from dino_explorer.companion.surprise.streaming import StreamingPredictor


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _numpy_of(model: torch.nn.Module) -> GRUWeights:
    return GRUWeights.from_state_dict(model.d_latent, model.d_cue, model.hidden, model.layers, model.state_dict())


@pytest.mark.parametrize(
    "d_latent,d_cue,hidden,layers,seed", [(7, 2, 16, 2, 5), (24, 2, 256, 2, 0), (3, 0, 5, 1, 123456)]
)
@pytest.mark.parametrize("zero_head", [False, True])
def test_init_is_torch_seeded_init_bit_for_bit(d_latent, d_cue, hidden, layers, seed, zero_head):
    ref = build_model(d_latent, d_cue, hidden, layers, seed, zero_head=zero_head).state_dict()
    ours = init_weights(d_latent, d_cue, hidden, layers, seed, zero_head=zero_head).arrays
    assert list(ours) == list(ref)  # same names, same order
    for name, t in ref.items():
        assert np.array_equal(ours[name], t.numpy()), name


def test_init_is_deterministic_and_seed_dependent():
    a, b, c = init_weights(5, 2, 8, 2, 1), init_weights(5, 2, 8, 2, 1), init_weights(5, 2, 8, 2, 2)
    assert all(np.array_equal(a.arrays[k], b.arrays[k]) for k in a.arrays)
    assert not np.array_equal(a.arrays["gru.weight_ih_l0"], c.arrays["gru.weight_ih_l0"])


@pytest.mark.parametrize("steps,layers,d_in,hidden", [(1, 1, 3, 4), (2, 2, 5, 3), (17, 2, 7, 6), (50, 2, 26, 32)])
def test_forward_and_every_gradient_match_torch_autograd(steps, layers, d_in, hidden):
    """Δẑ and dS/dθ of S = surprise_torch(z, z_prev + P(window)) for every parameter."""
    d_latent = d_in - 2
    model = build_model(d_latent, 2, hidden, layers, seed=steps)
    rng = np.random.default_rng(steps)
    window = rng.standard_normal((steps, d_in)).astype(np.float32)
    z_prev, z = rng.standard_normal((2, d_latent)).astype(np.float32)
    w = _numpy_of(model)

    delta_t = model(torch.from_numpy(window)[None])
    s_t = surprise_torch(torch.from_numpy(z)[None], torch.from_numpy(z_prev)[None] + delta_t, 0.5)[0]
    names = [n for n, _ in model.named_parameters()]
    grads_t = dict(zip(names, torch.autograd.grad(s_t, list(model.parameters())), strict=True))

    tape = forward(w, window)
    np.testing.assert_allclose(tape.delta, delta_t.detach().numpy()[0], rtol=1e-5, atol=1e-6)
    s, d_zhat = surprise_and_grad(z, z_prev + tape.delta, 0.5)
    assert s == pytest.approx(float(s_t.detach()), rel=1e-5)
    grads = backward(w, tape, d_zhat)
    assert set(grads) == set(grads_t)
    for name, g in grads_t.items():
        np.testing.assert_allclose(grads[name], g.numpy(), rtol=1e-4, atol=1e-6, err_msg=name)


def test_forward_from_a_carried_state_is_torchs_forward_state():
    model = build_model(4, 2, 8, 2, seed=2)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((1, 6)).astype(np.float32)
    h0 = rng.standard_normal((2, 8)).astype(np.float32)
    delta_t, h_t = model.forward_state(torch.from_numpy(x)[None], torch.from_numpy(h0)[:, None])
    tape = forward(_numpy_of(model), x, h0)
    np.testing.assert_allclose(tape.delta, delta_t.detach().numpy()[0], rtol=1e-5, atol=1e-6)
    h_ours = np.stack([t.hs[-1] for t in tape.layers])
    np.testing.assert_allclose(h_ours, h_t.detach().numpy()[:, 0], rtol=1e-5, atol=1e-6)


def test_surprise_gradient_by_hand():
    """z = (1, 0), ẑ = (0, 1): S = 2 + λ, dS/dẑ = -2(z - ẑ) - λ (z/(|z||ẑ|) - cos ẑ/|ẑ|²) = (-2 - λ, 2)."""
    s, g = surprise_and_grad(np.array([1, 0], np.float32), np.array([0, 1], np.float32), 0.5)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(g, [-2.5, 2.0], rtol=1e-6)
    # a zero prediction: torch's clamped norms give the same finite gradient
    z, zh = torch.tensor([[3.0, 4.0]]), torch.zeros(1, 2, requires_grad=True)
    surprise_torch(z, zh, 0.5)[0].backward()
    s0, g0 = surprise_and_grad(np.array([3, 4], np.float32), np.zeros(2, np.float32), 0.5)
    assert s0 == pytest.approx(25.5)
    assert zh.grad is not None
    np.testing.assert_allclose(g0, zh.grad.numpy()[0], rtol=1e-5)


def _trace(p, zs, ms):
    out, zh = [], []
    for z, m in zip(zs, ms, strict=True):
        out.append(p.step(z, m))
        zh.append(np.zeros(zs.shape[1]) if p.z_hat is None else np.array(p.z_hat))
    return np.array(out), np.stack(zh)


@pytest.mark.parametrize("mode", ["window", "stream"])
@pytest.mark.parametrize("align,update_every", [("lagged", 1), ("current", 1), ("lagged", 3)])
def test_online_steps_equal_the_torch_predictors(mode, align, update_every):
    """Scores, predictions and the adapted weights of the numpy online GRU equal the torch one's
    step by step (float32 rounding) while both adapt with a large learning rate."""
    rng = np.random.default_rng(4)
    zs = (rng.standard_normal((45, 6)).cumsum(0) * 0.1).astype(np.float32)
    ms = rng.standard_normal((45, 2)).astype(np.float32)
    torch_cls = OnlinePredictor if mode == "window" else StreamingPredictor
    model = build_model(6, 2, hidden=16, seed=1)
    ref = torch_cls(model, window=12, lr=0.05, update_every=update_every, cue_align=align)
    ours = make_online(init_weights(6, 2, 16, 2, seed=1), mode, 12, 0.05, 0.5, True, update_every, align)
    assert type(ours) is (NumpyOnlinePredictor if mode == "window" else NumpyStreamingPredictor)
    s_ref, zh_ref = _trace(ref, zs, ms)
    s_ours, zh_ours = _trace(ours, zs, ms)
    np.testing.assert_allclose(s_ours, s_ref, rtol=2e-4, atol=1e-6)
    np.testing.assert_allclose(zh_ours, zh_ref, rtol=2e-4, atol=1e-5)
    for name, t in model.state_dict().items():
        np.testing.assert_allclose(ours.weights.arrays[name], t.numpy(), rtol=1e-3, atol=1e-5, err_msg=name)
    start = init_weights(6, 2, 16, 2, 1).arrays["gru.weight_hh_l0"]
    assert not np.array_equal(ours.weights.arrays["gru.weight_hh_l0"], start)  # it did adapt


def test_without_adaptation_no_weight_moves():
    w = init_weights(4, 2, 8, 1, seed=0)
    before = w.copy()
    p = NumpyOnlinePredictor(w, window=5, adapt=False)
    rng = np.random.default_rng(1)
    for _ in range(8):
        p.step(rng.standard_normal(4).astype(np.float32), rng.standard_normal(2).astype(np.float32))
    assert all(np.array_equal(w.arrays[k], before.arrays[k]) for k in w.arrays)
    assert len(p._hist) == 5


def test_a_non_finite_sample_does_not_poison_the_weights():
    p = NumpyOnlinePredictor(init_weights(4, 2, 8, 1, seed=0), window=5, lr=0.1)
    rng = np.random.default_rng(2)
    for _ in range(3):
        p.step(rng.standard_normal(4).astype(np.float32), rng.standard_normal(2).astype(np.float32))
    before = p.weights.copy()
    bad = np.array([np.nan, 0, 0, 0], np.float32)
    assert np.isnan(p.step(bad, np.zeros(2, np.float32)))  # scored as computed (NaN) ...
    assert p.skipped_updates == 1  # ... but no SGD step
    assert all(np.array_equal(p.weights.arrays[k], before.arrays[k]) for k in before.arrays)


def test_hostile_weights_and_arguments_are_refused():
    good = init_weights(3, 0, 4, 1, 0).arrays
    with pytest.raises(ValueError, match=r"head\.bias has shape"):
        GRUWeights(3, 0, 4, 1, {**good, "head.bias": np.zeros(4, np.float32)})
    with pytest.raises(ValueError, match="non-finite"):
        GRUWeights(3, 0, 4, 1, {**good, "gru.weight_hh_l0": np.full((12, 4), np.nan, np.float32)})
    with pytest.raises(ValueError, match="missing"):
        GRUWeights(3, 0, 4, 1, {k: v for k, v in good.items() if k != "head.weight"})
    with pytest.raises(ValueError, match="window must be"):
        forward(GRUWeights(3, 0, 4, 1, dict(good)), np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match="lr must be finite"):
        NumpyOnlinePredictor(init_weights(3, 0, 4, 1, 0), lr=float("nan"))
    with pytest.raises(ValueError, match="mode 'fast' unknown"):
        make_online(init_weights(3, 0, 4, 1, 0), "fast")


_NO_TORCH = """
import importlib.abc, sys
class NoTorch(importlib.abc.MetaPathFinder):  # nor matplotlib: the vehicle install has neither
    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top in ("torch", "matplotlib"):
            raise ModuleNotFoundError(f"No module named {top!r} (made unimportable)", name=top)
sys.meta_path.insert(0, NoTorch())
"""


def _run_without_torch(body: str) -> subprocess.CompletedProcess[str]:
    code = _NO_TORCH + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.slow  # a fresh interpreter importing the daemon (OpenCV, onnxruntime, PyAV): ~2 s
def test_daemon_path_imports_no_torch(tmp_path):
    """The daemon, replay and the ONNX predictor import and run with torch (and matplotlib)
    unimportable; a torch checkpoint then fails with a one-line error naming the extra."""
    from tests.daemon_support import make_video

    video = make_video(tmp_path / "v.mp4", seconds=3.0, fps=10)
    out = _run_without_torch(f"""
        import numpy as np
        import dino_explorer.companion.daemon, dino_explorer.companion.daemon_cli
        import dino_explorer.companion.replay, dino_explorer.companion.surprise.predictor_onnx
        from dino_explorer.companion.config import config_from_dict
        from dino_explorer.companion.engine import Engine
        from dino_explorer.companion.errors import UserError
        gru = ("naive", "paper")  # baselines that step both GRUs
        eng = Engine.from_config(config_from_dict({{"predictor": {{"hidden": 16}}}}, env={{}}), baselines=gru)
        rng = np.random.default_rng(0)
        for k in range(4):
            eng.step(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8), k / 10)
        assert eng.n == 4, eng.n
        cfg = config_from_dict({{}}, env={{}})
        res = dino_explorer.companion.replay.run_replay("{video}", "{tmp_path}/replay", cfg, False)
        print("REPLAY", res.n_samples, sorted(res.files))
        try:
            ckpt = config_from_dict({{"models": {{"predictor_checkpoint": "{tmp_path}/x.pt"}}}}, env={{}})
            Engine.from_config(ckpt, baselines=gru)
        except UserError as exc:
            print("ERR", exc)
        print("TORCH", sorted(m for m in sys.modules if m == "torch" or m.startswith("torch.")))
    """)
    assert out.returncode == 0, out.stderr
    assert "TORCH []" in out.stdout
    assert "REPLAY 30 ['latents', 'regions', 'signals', 'triggers']" in out.stdout  # no plot without matplotlib
    assert "ERR predictor checkpoint" in out.stdout and "dino-explorer[torch]" in out.stdout
