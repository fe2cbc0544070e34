"""The two pretraining losses compared in docs/RESULTS.md."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def supcon_loss(z: torch.Tensor, labels: torch.Tensor, temperature: float) -> torch.Tensor:
    """Supervised contrastive loss (Khosla et al. 2020, L_out) over L2-normalised rows ``z``.

    Every other row of the same label is a positive of a row; rows with no positive are left out.
    """
    z = F.normalize(z, dim=1)
    sim = z @ z.t() / temperature
    n = len(z)
    self_mask = torch.eye(n, dtype=torch.bool)
    sim = sim.masked_fill(self_mask, -1e9)
    log_prob = sim - torch.logsumexp(sim, dim=1, keepdim=True)
    pos = (labels[:, None] == labels[None, :]) & ~self_mask
    count = pos.sum(dim=1)
    keep = count > 0
    mean_log_pos = (log_prob * pos).sum(dim=1)[keep] / count[keep]
    return -mean_log_pos.mean()


class CosineHead(nn.Module):
    """Cross-entropy over scaled cosines to one learned weight per class (normalised softmax)."""

    def __init__(self, width: int, classes: int, scale: float) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.randn(classes, width) * 0.01)
        self.scale = scale

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.scale * F.normalize(z, dim=1) @ F.normalize(self.weight, dim=1).t()


class Projection(nn.Module):
    """SupCon's projection head (thrown away after pretraining)."""

    def __init__(self, width: int, out: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, width), nn.ReLU(), nn.Linear(width, out))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)
