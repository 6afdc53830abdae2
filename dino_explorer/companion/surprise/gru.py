"""Model definition of the paper's GRU predictor ``P_theta`` (weights and sessions live elsewhere).

``forward`` maps a history window ``C_{t-L:t-1}`` of shape (B, L, D + d_cue) to the predicted
semantic change ``Δẑ_t`` (B, D); the caller forms ``ẑ_t = z_{t-1} + Δẑ_t``. The naive variant
has ``d_cue = 0``; the compensated one ``d_cue = 2`` (``m_t``), wider with telemetry.
"""

from __future__ import annotations

import torch
from torch import nn


class GRUPredictor(nn.Module):
    def __init__(self, d_latent: int, d_cue: int = 0, hidden: int = 256, layers: int = 2) -> None:
        super().__init__()
        if d_latent < 1 or d_cue < 0 or hidden < 1 or layers < 1:
            raise ValueError(f"invalid GRU sizes: d_latent={d_latent} d_cue={d_cue} hidden={hidden} layers={layers}")
        self.d_latent = d_latent
        self.d_cue = d_cue
        self.hidden = hidden
        self.layers = layers
        self.gru = nn.GRU(d_latent + d_cue, hidden, num_layers=layers, batch_first=True)
        self.head = nn.Linear(hidden, d_latent)

    @property
    def d_in(self) -> int:
        return self.d_latent + self.d_cue

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        out, _ = self.gru(window)
        return self.head(out[:, -1])

    def forward_state(self, step: torch.Tensor, h: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Streaming form: one input (B, 1, d_in) and carried hidden state -> (Δẑ, h')."""
        out, h2 = self.gru(step, h)
        return self.head(out[:, -1]), h2
