"""The paper's hybrid surprise ``S_t = ||z_t - ẑ_t||² + λ (1 - cos(z_t, ẑ_t))`` (Eq. hybrid_loss)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch only where training / the torch reference call surprise_torch
    import torch

EPS = 1e-12


def surprise(z: np.ndarray, z_hat: np.ndarray, lam: float = 0.5) -> float:
    """Numpy form for one pair of vectors. ``cos`` of a zero vector is taken as 0."""
    z = np.asarray(z, dtype=np.float64)
    z_hat = np.asarray(z_hat, dtype=np.float64)
    if z.shape != z_hat.shape:
        raise ValueError(f"z and z_hat shapes differ: {z.shape} vs {z_hat.shape}")
    diff = z - z_hat
    mse = float(np.dot(diff, diff))
    denom = float(np.linalg.norm(z) * np.linalg.norm(z_hat))
    cos = float(np.dot(z, z_hat)) / denom if denom > EPS else 0.0
    return mse + lam * (1.0 - cos)


def surprise_torch(z: torch.Tensor, z_hat: torch.Tensor, lam: float = 0.5) -> torch.Tensor:
    """Batched torch form over the last dimension; differentiable w.r.t. ``z_hat``."""
    import torch

    mse = ((z - z_hat) ** 2).sum(dim=-1)
    cos = torch.nn.functional.cosine_similarity(z, z_hat, dim=-1, eps=1e-8)
    return mse + lam * (1.0 - cos)


def direct_surprise(z: np.ndarray, z_prev: np.ndarray, lam: float = 0.5) -> float:
    """Direct Δz baseline: the same score against ``z_{t-1}`` (a predictor of no change)."""
    return surprise(z, z_prev, lam)
