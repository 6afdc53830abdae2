"""GRU predictor: online adaptation and ego-motion compensation (paper Eqs. 3-8)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dino_explorer.companion.errors import UserError
from dino_explorer.companion.surprise.gru import GRUPredictor
from dino_explorer.companion.surprise.predictor_online import (
    OnlinePredictor,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from dino_explorer.companion.surprise.score import direct_surprise, surprise, surprise_torch
from tests.torch_support import assert_tensors_close


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """The runtime's GRU setting (``[predictor] torch_threads = 1``): with torch's default of one
    thread per core, a test's online steps slowed ~20x on a loaded 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_surprise_matches_hand_computation():
    z = np.array([1.0, 0.0])
    zh = np.array([0.0, 1.0])
    # ||z - ẑ||² = 2, cos = 0 -> S = 2 + 0.5·1
    assert surprise(z, zh, 0.5) == pytest.approx(2.5)
    assert surprise(z, 2 * z, 0.5) == pytest.approx(1.0)  # cos = 1
    assert surprise(z, -z, 1.0) == pytest.approx(4.0 + 2.0)
    t = surprise_torch(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]]), 0.5)
    assert float(t[0]) == pytest.approx(2.5)
    assert direct_surprise(z, z) == 0.0


def test_prediction_is_residual_on_previous_state():
    torch.manual_seed(0)
    m = build_model(4, 2, hidden=16, seed=3)
    p = OnlinePredictor(m, window=5, adapt=False)
    zs = np.random.default_rng(0).normal(size=(4, 4)).astype(np.float32)
    cues = np.random.default_rng(1).normal(size=(4, 2)).astype(np.float32)
    for z, c in zip(zs[:3], cues[:3]):
        p.step(z, c)
    window = torch.from_numpy(np.concatenate([zs[:3], cues[:3]], axis=1))[None]
    expect = zs[2] + m(window).detach().numpy()[0]
    s = p.step(zs[3], cues[3])
    np.testing.assert_allclose(p.z_hat, expect, rtol=1e-5, atol=1e-6)
    assert s == pytest.approx(surprise(zs[3], expect, 0.5), rel=1e-5)


def test_window_keeps_last_L():
    p = OnlinePredictor(build_model(3, 0, hidden=8), window=4, adapt=False)
    for k in range(10):
        p.step(np.full(3, float(k), np.float32))
    assert len(p._hist) == 4 and p._hist[0][0] == 6.0


def test_seeded_models_are_identical_and_deterministic():
    a, b = build_model(8, 2, seed=7), build_model(8, 2, seed=7)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    seq = np.random.default_rng(2).normal(size=(30, 8)).astype(np.float32)
    runs = []
    for _ in range(2):
        p = OnlinePredictor(build_model(8, 2, hidden=32, seed=7), window=10)
        runs.append([p.step(z, np.ones(2, np.float32)) for z in seq])
    assert runs[0] == runs[1]


def _repeating(n_cycles: int, d: int = 8) -> np.ndarray:
    pat = np.random.default_rng(0).normal(0, 0.5, (5, d)).astype(np.float32)
    return np.tile(pat, (n_cycles, 1))


# slow: 1,000 online SGD steps, 1.4 s CPU / 2.0 s wall of the quick loop (20:10, load 9 on the 2-core box);
# the quick loop keeps the online step's exactness (test_online_predictor_signal_is_the_same_with_pytorchs_backward)
@pytest.mark.slow
def test_online_adaptation_lowers_surprise_on_repeating_sequence():
    """η = 0.01, hidden 64 so that 500 steps suffice to show the mechanism clearly."""
    seq = _repeating(100)
    res = {}
    for adapt in (True, False):
        p = OnlinePredictor(build_model(8, 0, hidden=64, seed=0), window=20, lr=1e-2, adapt=adapt)
        res[adapt] = np.array([p.step(z) for z in seq])
    assert res[True][-50:].mean() < 0.8 * res[True][5:55].mean()
    assert res[True][-50:].mean() < 0.8 * res[False][-50:].mean()


@pytest.mark.slow
def test_online_adaptation_at_paper_settings():
    """η = 0.001, hidden 256, as deployed: slower, but surprise still falls below the frozen net's."""
    seq = _repeating(100)
    res = {}
    for adapt in (True, False):
        p = OnlinePredictor(build_model(8, 0, hidden=256, seed=0), window=20, lr=1e-3, adapt=adapt)
        res[adapt] = np.array([p.step(z) for z in seq])
    assert res[True][-50:].mean() < 0.99 * res[False][-50:].mean()
    assert res[True][-50:].mean() < res[True][5:55].mean()


def _motion_world(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """z shifts in proportion to a smooth motion m (AR(1)); z also carries observation noise."""
    rng = np.random.default_rng(seed)
    d = 6
    a = np.random.default_rng(99).normal(0, 1.0, (2, d)).astype(np.float32)  # shared mapping
    m = np.zeros((n, 2), np.float32)
    for t in range(1, n):
        m[t] = 0.9 * m[t - 1] + rng.normal(0, 0.1, 2)
    z = np.zeros((n, d), np.float32)
    z[0] = rng.normal(0, 1, d)
    for t in range(1, n):
        z[t] = z[t - 1] + m[t] @ a
    z_obs = z + rng.normal(0, 0.05, z.shape).astype(np.float32)
    return z_obs, m


def _windows(
    z: np.ndarray, m: np.ndarray | None, L: int, align: str = "lagged"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    if m is not None and align == "current":  # z_i paired with m_{i+1}
        m = np.concatenate([m[1:], np.zeros((1, m.shape[1]), m.dtype)])
    c = z if m is None else np.concatenate([z, m], axis=1)
    idx = np.arange(L, len(z))
    w = np.stack([c[i - L : i] for i in idx])
    return torch.from_numpy(w), torch.from_numpy(z[idx - 1]), torch.from_numpy(z[idx])


def _train(model: GRUPredictor, z: np.ndarray, m: np.ndarray | None, L: int, steps: int, align: str = "lagged") -> None:
    w, zp, zt = _windows(z, m, L, align)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(steps):
        b = torch.randint(0, len(w), (64,), generator=g)
        loss = surprise_torch(zt[b], zp[b] + model(w[b]), 0.5).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.slow  # two offline trainings: 3.4 s per case on the 2-core box (load 2.3)
@pytest.mark.parametrize(("align", "ratio"), [("lagged", 0.8), ("current", 0.8)])
def test_compensated_beats_naive_when_z_shifts_with_motion(align, ratio):
    """Trained offline on the hybrid loss; the lagged (paper-literal) cue sees only m_{t-1}."""
    L = 10
    z_tr, m_tr = _motion_world(1500, seed=1)
    comp = build_model(6, 2, hidden=32, seed=0)
    naive = build_model(6, 0, hidden=32, seed=0)
    _train(comp, z_tr, m_tr, L, 300, align)
    _train(naive, z_tr, None, L, 300)
    z_te, m_te = _motion_world(400, seed=2)
    pc = OnlinePredictor(comp, window=L, adapt=False, cue_align=align)
    pn = OnlinePredictor(naive, window=L, adapt=False)
    sc = np.array([pc.step(z, mm) for z, mm in zip(z_te, m_te)])
    sn = np.array([pn.step(z) for z in z_te])
    moving = np.linalg.norm(m_te, axis=1) > np.quantile(np.linalg.norm(m_te, axis=1), 0.5)
    moving[:L] = False
    assert sc[moving].mean() < ratio * sn[moving].mean()


def test_checkpoint_round_trip(tmp_path):
    models = {"comp": build_model(5, 2, hidden=16, seed=1), "naive": build_model(5, 0, hidden=16, seed=2)}
    path = tmp_path / "p.pt"
    save_checkpoint(path, models, {"encoder": "lite"})
    loaded, meta = load_checkpoint(path)
    assert meta == {"encoder": "lite"}
    for k in models:
        for a, b in zip(models[k].parameters(), loaded[k].parameters()):
            assert torch.equal(a, b)
    assert loaded["comp"].d_cue == 2 and loaded["naive"].d_cue == 0


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(UserError, match="nope.pt: no such file"):
        load_checkpoint(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="bad.pt"):
        load_checkpoint(bad)


def test_zero_head_starts_as_the_no_change_predictor():
    """The runtime's untrained GRU scores exactly the Direct Δz baseline on its first steps."""
    p = OnlinePredictor(build_model(4, 2, hidden=8, seed=0, zero_head=True), window=5, adapt=False)
    zs = np.random.default_rng(3).normal(size=(6, 4)).astype(np.float32)
    scores = [p.step(z, np.ones(2, np.float32)) for z in zs]
    assert scores[0] == 0.0
    for k in range(1, 6):
        assert scores[k] == pytest.approx(direct_surprise(zs[k], zs[k - 1]), rel=1e-5)


# ------------------------------------------------------------------ batched BPTT of the window
@pytest.mark.parametrize("steps,layers,d_in,hidden", [(1, 1, 3, 4), (2, 2, 5, 3), (17, 2, 7, 6), (50, 1, 26, 8)])
def test_bptt_matches_pytorch_autograd_exactly(steps, layers, d_in, hidden):
    """Outputs and every gradient (input, all weights and biases) against nn.GRU + autograd, float64."""
    from dino_explorer.companion.surprise.gru_bptt import gru_last_output

    torch.manual_seed(steps + layers)
    gru = torch.nn.GRU(d_in, hidden, num_layers=layers, batch_first=True).double()
    x = torch.randn(1, steps, d_in, dtype=torch.float64, requires_grad=True)
    w = torch.randn(hidden, dtype=torch.float64)  # a loss that weights every unit differently
    ref = gru(x)[0][:, -1]
    fast = gru_last_output(gru, x)
    assert_tensors_close(fast, ref, rtol=1e-12, atol=1e-13)
    params = [x] + list(gru.parameters())
    g_ref = torch.autograd.grad((ref * w).sum() + ref.pow(2).sum(), params)
    g_fast = torch.autograd.grad((fast * w).sum() + fast.pow(2).sum(), params)
    for a, b in zip(g_fast, g_ref):
        assert_tensors_close(a, b, rtol=1e-10, atol=1e-12)


def test_bptt_rejects_batches():
    from dino_explorer.companion.surprise.gru_bptt import gru_last_output

    gru = torch.nn.GRU(3, 4, batch_first=True)
    with pytest.raises(ValueError, match="one batch-first window"):
        gru_last_output(gru, torch.zeros(2, 5, 3))


def test_online_predictor_signal_is_the_same_with_pytorchs_backward():
    """The adapting windowed predictor gives the same S_t with either backward (float32 rounding)."""
    rng = np.random.default_rng(4)
    zs = rng.standard_normal((40, 6)).cumsum(0).astype(np.float32) * 0.1
    ms = rng.standard_normal((40, 2)).astype(np.float32)
    runs = []
    for fast in (True, False):
        p = OnlinePredictor(build_model(6, 2, hidden=16, seed=1), window=20, lr=0.05)
        p.fast_bptt = fast
        runs.append([p.step(z, m) for z, m in zip(zs, ms)])
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-4, atol=1e-7)
    assert runs[0][-1] < runs[0][20]  # it did adapt (lr 0.05)


@pytest.mark.slow  # torch.optim.SGD imports torch._dynamo: 0.9-1.4 s of the quick loop on the 2-core box
def test_online_sgd_step_equals_torch_optim_sgd():
    """One adapting step moves every parameter exactly as torch.optim.SGD(lr) would."""
    import copy

    model = build_model(5, 2, hidden=8, seed=3)
    twin = copy.deepcopy(model)
    p = OnlinePredictor(model, window=4, lr=0.01)
    rng = np.random.default_rng(0)
    zs, ms = rng.standard_normal((3, 5)).astype(np.float32), rng.standard_normal((3, 2)).astype(np.float32)
    p.step(zs[0], ms[0])  # no history: no step
    p.step(zs[1], ms[1])  # one SGD step on S_1
    opt = torch.optim.SGD(twin.parameters(), lr=0.01)
    window = torch.from_numpy(np.concatenate([zs[0], ms[0]]))[None, None]
    z_hat = torch.from_numpy(zs[0])[None] + twin(window)
    surprise_torch(torch.from_numpy(zs[1])[None], z_hat, 0.5)[0].backward()
    opt.step()
    for a, b in zip(model.parameters(), twin.parameters()):
        assert_tensors_close(a, b, rtol=1e-6, atol=1e-7)
    assert any(
        not torch.equal(a, b) for a, b in zip(model.parameters(), build_model(5, 2, hidden=8, seed=3).parameters())
    )


@pytest.mark.slow  # a fresh interpreter importing torch: 2.1 s on the 2-core box (load 2.3)
def test_online_predictor_does_not_import_dynamo():
    """torch.optim.SGD imports torch._dynamo (+72 MB resident measured); the runtime avoids it."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from dino_explorer.companion.surprise.predictor_online import OnlinePredictor, build_model\n"
        "p = OnlinePredictor(build_model(4, 0, hidden=4))\n"
        "[p.step(np.full(4, float(k), np.float32)) for k in range(3)]\n"
        "print('torch._dynamo' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
