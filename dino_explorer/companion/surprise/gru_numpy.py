"""The GRU predictor ``P_θ`` in numpy: weights, PyTorch's seeded initialisation, forward and exact BPTT.

The vehicle runs no torch (docs/blueos.md): this module is what the daemon's online GRU computes
with. It holds the same parameters as :class:`dino_explorer.companion.surprise.gru.GRUPredictor` (``nn.GRU``
with biases, batch-first, then ``nn.Linear``), under the same names, so a torch state dict loads
into it and back. The equations are PyTorch's (gates r, z, n)::

    r_t = σ(W_ir x_t + b_ir + W_hr h_{t-1} + b_hr)
    z_t = σ(W_iz x_t + b_iz + W_hz h_{t-1} + b_hz)
    n_t = tanh(W_in x_t + b_in + r_t ⊙ (W_hn h_{t-1} + b_hn))
    h_t = (1 - z_t) ⊙ n_t + z_t ⊙ h_{t-1}

and the backward pass is the batched form of :mod:`dino_explorer.companion.surprise.gru_bptt` (the step factors
over the whole window, one ``3H`` x ``W_hh`` product per step, each weight gradient one matrix
product). ``tests/test_gru_numpy.py`` checks outputs and every gradient against torch's autograd.

:func:`init_weights` reproduces ``torch.manual_seed(seed); GRUPredictor(...)`` bit for bit: torch's
CPU generator is MT19937 seeded with ``init_genrand(seed)`` (numpy's legacy ``RandomState(seed)``
is the same generator), and ``uniform_(a, b)`` on float32 draws one 32-bit word per element, keeps
its low 24 bits ``u`` and returns ``u · 2⁻²⁴ · (b - a) + a`` (in double, rounded to float32),
in parameter order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

F32 = np.float32


def _torch_uniform(rs: np.random.RandomState, shape: tuple[int, ...], bound: float) -> np.ndarray:
    """``torch.nn.init.uniform_(t, -bound, bound)`` on a float32 CPU tensor, drawing from ``rs``."""
    words = rs.randint(0, 2**32, size=math.prod(shape), dtype=np.uint32)
    u = (words & np.uint32(0xFFFFFF)).astype(np.float64) * 2.0**-24
    lo, hi = F32(-bound), F32(bound)
    # torch accumulates in double on the CPU (dist_acctype<float>); the width is a float32 difference
    return (u * np.float64(hi - lo) + np.float64(lo)).astype(F32).reshape(shape)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # tanh form: no overflow warning for large |x|, same value as 1 / (1 + e^-x)
    return F32(0.5) * (np.tanh(F32(0.5) * x) + F32(1.0))


def param_shapes(d_latent: int, d_cue: int, hidden: int, layers: int) -> dict[str, tuple[int, ...]]:
    """Every parameter's shape, in ``GRUPredictor.named_parameters()`` order."""
    h3 = 3 * hidden
    out: dict[str, tuple[int, ...]] = {}
    for k in range(layers):
        out[f"gru.weight_ih_l{k}"] = (h3, d_latent + d_cue if k == 0 else hidden)
        out[f"gru.weight_hh_l{k}"] = (h3, hidden)
        out[f"gru.bias_ih_l{k}"] = (h3,)
        out[f"gru.bias_hh_l{k}"] = (h3,)
    out["head.weight"] = (d_latent, hidden)
    out["head.bias"] = (d_latent,)
    return out


@dataclass
class GRUWeights:
    """The parameters of a ``layers``-deep GRU and its linear head (float32, mutable in place)."""

    d_latent: int
    d_cue: int
    hidden: int
    layers: int
    arrays: dict[str, np.ndarray]  # torch's names: gru.weight_ih_l0, ..., head.weight, head.bias

    def __post_init__(self) -> None:
        if self.d_latent < 1 or self.d_cue < 0 or self.hidden < 1 or self.layers < 1:
            raise ValueError(
                f"invalid GRU sizes: d_latent={self.d_latent} d_cue={self.d_cue} "
                f"hidden={self.hidden} layers={self.layers}"
            )
        want = self.shapes()
        if set(self.arrays) != set(want):
            missing, extra = sorted(set(want) - set(self.arrays)), sorted(set(self.arrays) - set(want))
            raise ValueError(f"GRU weights: missing {missing}, unexpected {extra}")
        for name, shape in want.items():
            a = np.ascontiguousarray(self.arrays[name], dtype=F32)
            if a.shape != shape:
                raise ValueError(f"GRU weights: {name} has shape {a.shape}, expected {shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"GRU weights: {name} has non-finite values")
            self.arrays[name] = a

    @property
    def d_in(self) -> int:
        return self.d_latent + self.d_cue

    def shapes(self) -> dict[str, tuple[int, ...]]:
        return param_shapes(self.d_latent, self.d_cue, self.hidden, self.layers)

    def layer(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        a = self.arrays
        return a[f"gru.weight_ih_l{k}"], a[f"gru.weight_hh_l{k}"], a[f"gru.bias_ih_l{k}"], a[f"gru.bias_hh_l{k}"]

    def copy(self) -> GRUWeights:
        arrays = {k: v.copy() for k, v in self.arrays.items()}
        return GRUWeights(self.d_latent, self.d_cue, self.hidden, self.layers, arrays)

    @classmethod
    def from_state_dict(
        cls, d_latent: int, d_cue: int, hidden: int, layers: int, state: Mapping[str, object]
    ) -> GRUWeights:
        """From a ``GRUPredictor.state_dict()`` (tensors or arrays; torch tensors need ``.numpy()``)."""
        arrays: dict[str, np.ndarray] = {}
        for name, value in state.items():
            numpy = getattr(value, "numpy", None)  # a torch tensor, without importing torch here
            arrays[name] = np.array(numpy() if callable(numpy) else value, dtype=F32)
        return cls(d_latent, d_cue, hidden, layers, arrays)


def init_weights(
    d_latent: int, d_cue: int = 0, hidden: int = 256, layers: int = 2, seed: int = 0, zero_head: bool = False
) -> GRUWeights:
    """The weights ``dino_explorer.companion.surprise.predictor_online.build_model`` gives for the same arguments.

    ``nn.GRU`` draws every parameter from U(-1/√H, 1/√H); ``nn.Linear`` its weight by
    ``kaiming_uniform_(a=√5)`` and its bias from U(-1/√fan_in, 1/√fan_in) (``zero_head``: zeros,
    still drawn so that nothing else moves)."""
    if not 0 <= seed < 2**32:
        raise ValueError(f"seed must be in [0, 2^32), got {seed}")
    if d_latent < 1 or d_cue < 0 or hidden < 1 or layers < 1:
        raise ValueError(f"invalid GRU sizes: d_latent={d_latent} d_cue={d_cue} hidden={hidden} layers={layers}")
    rs = np.random.RandomState(seed)
    stdv = 1.0 / math.sqrt(hidden)
    # the same float64 expressions torch.nn.init evaluates (the bound is rounded to float32 after)
    gain = math.sqrt(2.0 / (1 + math.sqrt(5) ** 2))
    head_w_bound = math.sqrt(3.0) * (gain / math.sqrt(hidden))
    arrays: dict[str, np.ndarray] = {}
    for name, shape in param_shapes(d_latent, d_cue, hidden, layers).items():
        bound = head_w_bound if name == "head.weight" else stdv  # head.bias: 1/√fan_in = stdv
        arrays[name] = _torch_uniform(rs, shape, bound)
    if zero_head:
        arrays["head.weight"][:] = 0.0
        arrays["head.bias"][:] = 0.0
    return GRUWeights(d_latent, d_cue, hidden, layers, arrays)


@dataclass
class LayerTape:
    """What one layer's forward keeps for its backward."""

    x: np.ndarray  # (L, in)
    hs: np.ndarray  # (L + 1, H): h_0 .. h_L
    rz: np.ndarray  # (L, 2H)
    n: np.ndarray  # (L, H)
    ghn: np.ndarray  # (L, H): W_hn h_{t-1} + b_hn


def layer_forward(
    x: np.ndarray, w_ih: np.ndarray, w_hh: np.ndarray, b_ih: np.ndarray, b_hh: np.ndarray, h0: np.ndarray | None
) -> LayerTape:
    """One GRU layer over ``x (L, in)`` from ``h0`` (zeros when None)."""
    steps, hid = x.shape[0], w_hh.shape[1]
    gi = x @ w_ih.T + b_ih  # (L, 3H): the input projections of every step at once
    hs = np.zeros((steps + 1, hid), F32)
    if h0 is not None:
        hs[0] = h0
    rz = np.empty((steps, 2 * hid), F32)
    ns = np.empty((steps, hid), F32)
    ghn = np.empty((steps, hid), F32)
    w_hh_t = np.ascontiguousarray(w_hh.T)
    for t in range(steps):
        gh = hs[t] @ w_hh_t + b_hh
        rz[t] = _sigmoid(gi[t, : 2 * hid] + gh[: 2 * hid])
        ghn[t] = gh[2 * hid :]
        ns[t] = np.tanh(gi[t, 2 * hid :] + rz[t, :hid] * ghn[t])
        hs[t + 1] = ns[t] + rz[t, hid:] * (hs[t] - ns[t])
    return LayerTape(x, hs, rz, ns, ghn)


def layer_backward(
    tape: LayerTape, w_ih: np.ndarray, w_hh: np.ndarray, d_out: np.ndarray, need_dx: bool
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(dx, dW_ih, dW_hh, db_ih, db_hh)`` for ``d_out = dL/dh_{1..L}`` (L, H); ``h_0`` is a constant."""
    x, hs, ns, ghn = tape.x, tape.hs, tape.n, tape.ghn
    steps, hid = x.shape[0], w_hh.shape[1]
    r, z = tape.rz[:, :hid], tape.rz[:, hid:]
    h_prev = hs[:-1]
    # dL/d(pre-activations) = dh_t ⊙ k_t, with the per-step factors k known from the forward:
    #   n: (1 - z)(1 - n²)   z: (h_{t-1} - n) z (1 - z)   r: [n-factor] ⊙ ghn ⊙ r (1 - r)
    k_n = (1.0 - z) * (1.0 - ns * ns)
    k_z = (h_prev - ns) * z * (1.0 - z)
    k_r = k_n * ghn * r * (1.0 - r)
    k_hh = np.concatenate([k_r, k_z, k_n * r], axis=1)  # (L, 3H): factors of W_hh h_{t-1} + b_hh
    dh_all = np.empty((steps, hid), F32)
    dh = np.zeros(hid, F32)
    for t in range(steps - 1, -1, -1):
        dh = dh + d_out[t]  # dL/dh_t
        dh_all[t] = dh
        g = k_hh[t] * np.tile(dh, 3)  # dL/d(W_hh h_{t-1} + b_hh) at step t
        dh = dh * z[t] + g @ w_hh  # dL/dh_{t-1}
    d_rec = k_hh * np.tile(dh_all, (1, 3))
    d_in = np.concatenate([d_rec[:, : 2 * hid], dh_all * k_n], axis=1)  # input side: n without r
    dx = d_in @ w_ih if need_dx else None
    return dx, d_in.T @ x, d_rec.T @ h_prev, d_in.sum(0), d_rec.sum(0)


@dataclass
class Tape:
    """A forward pass over one window: the layers' tapes and the last top-layer state."""

    layers: list[LayerTape]
    h_last: np.ndarray  # (H,)
    delta: np.ndarray  # (D,) = head(h_last)


def forward(w: GRUWeights, window: np.ndarray, h0: np.ndarray | None = None) -> Tape:
    """``Δẑ = head(GRU(window)[-1])`` for ``window (L, d_in)``; ``h0 (layers, H)`` or zeros."""
    if window.ndim != 2 or window.shape[1] != w.d_in or window.shape[0] < 1:
        raise ValueError(f"GRU window must be (L >= 1, {w.d_in}), got {window.shape}")
    h = np.ascontiguousarray(window, dtype=F32)
    tapes = []
    for k in range(w.layers):
        tape = layer_forward(h, *w.layer(k), None if h0 is None else h0[k])
        tapes.append(tape)
        h = tape.hs[1:]
    h_last = h[-1]
    delta = w.arrays["head.weight"] @ h_last + w.arrays["head.bias"]
    return Tape(tapes, h_last, delta)


def final_states(tape: Tape) -> np.ndarray:
    """The hidden state of every layer after the window, (layers, H): the streaming carry."""
    return np.stack([t.hs[-1] for t in tape.layers])


def backward(w: GRUWeights, tape: Tape, d_delta: np.ndarray) -> dict[str, np.ndarray]:
    """``dL/dθ`` for every parameter given ``dL/dΔẑ`` (the window and ``h0`` are constants)."""
    grads: dict[str, np.ndarray] = {
        "head.weight": np.outer(d_delta, tape.h_last).astype(F32),
        "head.bias": d_delta.astype(F32),
    }
    steps = tape.layers[0].x.shape[0]
    d_out = np.zeros((steps, w.hidden), F32)
    d_out[-1] = d_delta @ w.arrays["head.weight"]
    for k in range(w.layers - 1, -1, -1):
        w_ih, w_hh, _, _ = w.layer(k)
        dx, gw_ih, gw_hh, gb_ih, gb_hh = layer_backward(tape.layers[k], w_ih, w_hh, d_out, need_dx=k > 0)
        grads[f"gru.weight_ih_l{k}"], grads[f"gru.weight_hh_l{k}"] = gw_ih, gw_hh
        grads[f"gru.bias_ih_l{k}"], grads[f"gru.bias_hh_l{k}"] = gb_ih, gb_hh
        if dx is not None:
            d_out = dx
    return grads


def surprise_and_grad(z: np.ndarray, z_hat: np.ndarray, lam: float) -> tuple[float, np.ndarray]:
    """``S = ||z - ẑ||² + λ (1 - cos(z, ẑ))`` and ``dS/dẑ``:
    :func:`dino_explorer.companion.surprise.score.surprise_torch`
    and its autograd, for one pair. ``cos`` is torch's ``cosine_similarity``: each norm clamped
    below at 1e-8 (a zero ``ẑ`` then has the gradient ``z / (|z| · 1e-8)`` there too)."""
    eps = 1e-8
    diff = z - z_hat
    nz, nh = max(float(np.linalg.norm(z)), eps), float(np.linalg.norm(z_hat))
    nh_c = max(nh, eps)
    cos = float(np.dot(z, z_hat)) / (nz * nh_c)
    s = float(np.dot(diff, diff)) + lam * (1.0 - cos)
    d_cos = z / (nz * nh_c)
    if nh > eps:
        d_cos = d_cos - cos * z_hat / (nh * nh)
    return s, (-2.0 * diff - lam * d_cos).astype(F32)
