"""The windowed GRU's forward + exact back-propagation through time, weight gradients batched.

The paper's online step re-runs the GRU over the last ``L`` cues and back-propagates ``S_t``
through all of them. PyTorch's CPU GRU records each time step's cell in autograd, so its
backward forms every weight gradient as one outer product per step and layer and sums them
(for ``L = 50``, 2 layers: ~200 small ``[3H, 1] x [1, H]`` products, each followed by an
accumulation into a ``3H x H`` matrix); on the benchmark machine that was ~18 of the ~23 ms of an
online step. :class:`GRULayerBPTT` computes the same gradients with the step-dependent factors
precomputed over the whole window, a recurrence of one ``3H``-vector x ``W_hh`` product per step,
and each weight gradient as a single ``(3H x L) @ (L x in)`` product.

Equations (PyTorch's ``nn.GRU``, gates r, z, n; ``h_0 = 0``)::

    r_t = σ(W_ir x_t + b_ir + W_hr h_{t-1} + b_hr)
    z_t = σ(W_iz x_t + b_iz + W_hz h_{t-1} + b_hz)
    n_t = tanh(W_in x_t + b_in + r_t ⊙ (W_hn h_{t-1} + b_hn))
    h_t = (1 - z_t) ⊙ n_t + z_t ⊙ h_{t-1}

Only the model's parameters are used (the module, its checkpoints and ONNX export stay
``nn.GRU``); ``tests/test_core_predictor.py`` checks outputs and every gradient against
PyTorch's own autograd.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


class GRULayerBPTT(torch.autograd.Function):
    """One GRU layer over a sequence: ``x (L, in) -> h (L, H)`` from ``h_0 = 0``."""

    @staticmethod
    def forward(
        ctx: Any, x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor, b_hh: torch.Tensor
    ) -> torch.Tensor:
        steps, hid = x.shape[0], w_hh.shape[1]
        gi = torch.addmm(b_ih, x, w_ih.t())  # (L, 3H): the input projections of every step at once
        hs = x.new_zeros(steps + 1, hid)  # hs[0] = h_0 = 0, hs[t + 1] = h_t
        rz = x.new_empty(steps, 2 * hid)
        ns = x.new_empty(steps, hid)
        gh = x.new_empty(steps, 3 * hid)  # W_hh h_{t-1} + b_hh of every step (ghn needed for dr)
        w_hh_t, b_hh_row = w_hh.t(), b_hh[None]
        # row views made once (unbind), so the loop runs only the arithmetic
        gi_rz, gi_n = gi[:, : 2 * hid].unbind(0), gi[:, 2 * hid :].unbind(0)
        h_rows, h_mats, rz_rows = hs.unbind(0), hs[:, None].unbind(0), rz.unbind(0)
        r_rows, z_rows, n_rows = rz[:, :hid].unbind(0), rz[:, hid:].unbind(0), ns.unbind(0)
        gh_mats = gh[:, None].unbind(0)
        gh_rz, gh_n = gh[:, : 2 * hid].unbind(0), gh[:, 2 * hid :].unbind(0)
        for t in range(steps):
            torch.addmm(b_hh_row, h_mats[t], w_hh_t, out=gh_mats[t])
            torch.sigmoid(gi_rz[t] + gh_rz[t], out=rz_rows[t])
            torch.tanh(torch.addcmul(gi_n[t], r_rows[t], gh_n[t]), out=n_rows[t])
            # h_t = n + z ⊙ (h_{t-1} - n)
            torch.addcmul(n_rows[t], z_rows[t], h_rows[t] - n_rows[t], out=h_rows[t + 1])
        ctx.save_for_backward(x, w_ih, w_hh, hs, rz, ns, gh[:, 2 * hid :])
        return hs[1:].clone()

    @staticmethod
    def backward(ctx: Any, d_out: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, w_ih, w_hh, hs, rz, ns, ghn = ctx.saved_tensors
        steps, hid = x.shape[0], w_hh.shape[1]
        r, z = rz[:, :hid], rz[:, hid:]
        h_prev = hs[:-1]
        # dL/d(pre-activations) = dh_t ⊙ k_t, with the per-step factors k known from the forward:
        #   n: (1 - z)(1 - n²)   z: (h_{t-1} - n) z (1 - z)   r: [n-factor] ⊙ ghn ⊙ r (1 - r)
        k_n = (1.0 - z) * (1.0 - ns * ns)
        k_z = (h_prev - ns) * z * (1.0 - z)
        k_r = k_n * ghn * r * (1.0 - r)
        k_hh = torch.stack([k_r, k_z, k_n * r], dim=1)  # (L, 3, H): factors of W_hh h_{t-1} + b_hh
        dh_all = x.new_empty(steps, hid)
        d_out = d_out.contiguous()
        dh_rows, out_rows, k_rows, z_rows = dh_all.unbind(0), d_out.unbind(0), k_hh.unbind(0), z.unbind(0)
        dh = x.new_zeros(hid)
        for t in range(steps - 1, -1, -1):
            dh = torch.add(dh, out_rows[t], out=dh_rows[t])  # dL/dh_t
            g = (k_rows[t] * dh).view(1, 3 * hid)  # dL/d(W_hh h_{t-1} + b_hh) at step t
            dh = torch.addmm((dh * z_rows[t])[None], g, w_hh)[0]  # dL/dh_{t-1}
        d_rec = (k_hh * dh_all[:, None]).view(steps, 3 * hid)
        d_in = torch.cat([d_rec[:, : 2 * hid], dh_all * k_n], dim=1)  # input side: n without r
        dx = d_in @ w_ih if ctx.needs_input_grad[0] else None
        return dx, d_in.t() @ x, d_rec.t() @ h_prev, d_in.sum(0), d_rec.sum(0)


def gru_last_output(gru: nn.GRU, window: torch.Tensor) -> torch.Tensor:
    """``gru(window)[0][:, -1]`` for a batch of one ``(1, L, d_in)`` window (``batch_first``)."""
    if window.dim() != 3 or window.shape[0] != 1 or not gru.batch_first or gru.bidirectional:
        raise ValueError(f"gru_last_output takes one batch-first window (1, L, d_in), got {tuple(window.shape)}")
    if not gru.bias or (gru.dropout and gru.training):
        raise ValueError("gru_last_output needs a GRU with biases and no active dropout")
    h = window[0]
    for k in range(gru.num_layers):
        h = GRULayerBPTT.apply(
            h,
            getattr(gru, f"weight_ih_l{k}"),
            getattr(gru, f"weight_hh_l{k}"),
            getattr(gru, f"bias_ih_l{k}"),
            getattr(gru, f"bias_hh_l{k}"),
        )
    return h[-1:]
