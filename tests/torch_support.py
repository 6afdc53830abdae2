"""Tensor comparison for the quick tests."""

from __future__ import annotations

import numpy as np
import torch


def assert_tensors_close(a: torch.Tensor, b: torch.Tensor, rtol: float = 1.3e-6, atol: float = 1e-5) -> None:
    """``torch.testing.assert_close``'s check (same shape and dtype, ``|a - b| <= atol + rtol |b|``;
    its float32 defaults) in numpy: torch's imports ``torch.distributed.tensor``, 1.2 s of the quick loop."""
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, a.dtype, b.shape, b.dtype)
    np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=rtol, atol=atol)
