"""Distillation losses shared by the strategies that keep a frozen copy of the old model."""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F

from hagil_service.learning.nn import HagilNet


def frozen_copy(net: HagilNet) -> HagilNet:
    old = copy.deepcopy(net)
    old.eval()
    for p in old.parameters():
        p.requires_grad_(False)
    return old


def bce_distillation(new_logits: torch.Tensor, old_logits: torch.Tensor) -> torch.Tensor:
    """iCaRL's term as in FACIL: one sigmoid BCE per old class, summed over classes."""
    num_old = old_logits.shape[1]
    target = torch.sigmoid(old_logits)
    per_class = F.binary_cross_entropy_with_logits(new_logits[:, :num_old], target, reduction="none")
    return per_class.mean(dim=0).sum()


def kd_distillation(new_logits: torch.Tensor, old_logits: torch.Tensor, temperature: float) -> torch.Tensor:
    """Hinton's knowledge distillation on the old classes' softened outputs (LwF)."""
    num_old = old_logits.shape[1]
    log_p = F.log_softmax(new_logits[:, :num_old] / temperature, dim=1)
    q = F.softmax(old_logits / temperature, dim=1)
    return F.kl_div(log_p, q, reduction="batchmean") * temperature**2


def facil_distillation(
    new_logits: torch.Tensor, old_logits: torch.Tensor, temperature: float, eps: float = 1e-5
) -> torch.Tensor:
    """FACIL's LwF term (``Appr.cross_entropy`` with ``exp=1/T``): no T² factor.

    Cross-entropy between the old model's softened outputs and the new model's, whose
    probabilities are smoothed by ``eps / C`` and renormalised before the log, as FACIL does.
    softmax(z)^(1/T), renormalised, is softmax(z / T).
    """
    num_old = old_logits.shape[1]
    out = F.softmax(new_logits[:, :num_old] / temperature, dim=1)
    tar = F.softmax(old_logits / temperature, dim=1)
    out = out + eps / num_old
    out = out / out.sum(dim=1, keepdim=True)
    return -(tar * out.log()).sum(dim=1).mean()
