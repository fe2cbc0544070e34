"""HagilNet: an MLP with batch norm and dropout whose classifier head grows with new classes."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from torch import nn


class NetConfig(BaseModel):
    """Shape of HagilNet. Defaults chosen by the width/depth sweep in docs/RESULTS.md."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hidden: tuple[int, ...] = Field((256, 128), description="widths of the hidden layers")
    dropout: float = Field(0.35, ge=0.0, lt=1.0, description="dropout after each hidden layer (paper: 0.35)")
    batch_norm: bool = Field(True, description="batch norm after each hidden linear layer")


class BatchNorm1dAnyBatch(nn.BatchNorm1d):
    """BatchNorm that also trains on a batch of one, using running statistics for it.

    A plain BatchNorm1d raises on a one-sample training batch, which a service that learns
    from a handful of photos does meet.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and x.shape[0] == 1:
            return F.batch_norm(
                x, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps
            )
        return super().forward(x)


class HagilNet(nn.Module):
    """Feature body (Linear, BN, ReLU, Dropout per layer) and a linear head over all classes seen."""

    def __init__(self, in_features: int, num_classes: int = 0, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config or NetConfig()
        layers: list[nn.Module] = []
        width = in_features
        for hidden in self.config.hidden:
            layers.append(nn.Linear(width, hidden))
            if self.config.batch_norm:
                layers.append(BatchNorm1dAnyBatch(hidden))
            layers.append(nn.ReLU())
            if self.config.dropout > 0:
                layers.append(nn.Dropout(self.config.dropout))
            width = hidden
        self.in_features = in_features
        self.feature_dim = width
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, max(num_classes, 0)) if num_classes > 0 else None

    @property
    def num_classes(self) -> int:
        return 0 if self.head is None else self.head.out_features

    def add_classes(self, count: int) -> None:
        """Grow the head by ``count`` outputs, keeping the weights of the old ones."""
        if count <= 0:
            raise ValueError("count must be positive")
        new = nn.Linear(self.feature_dim, self.num_classes + count)
        if self.head is not None:
            with torch.no_grad():
                new.weight[: self.num_classes] = self.head.weight
                new.bias[: self.num_classes] = self.head.bias
        self.head = new

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Penultimate activations: what herding and the NEM classifier work on."""
        if not self.training and not torch.is_grad_enabled():
            for weight_t, bias in self._folded():
                x = torch.relu(torch.addmm(bias, x, weight_t))
            return x
        return self.body(x)

    def train(self, mode: bool = True) -> HagilNet:
        self._fold_cache: list[tuple[torch.Tensor, torch.Tensor]] | None = None
        return super().train(mode)

    def load_state_dict(self, *args: Any, **kwargs: Any) -> Any:
        self._fold_cache = None
        return super().load_state_dict(*args, **kwargs)

    def _folded(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Eval-mode body as (W^T, b) per layer with batch norm folded in: 2 ops a layer, not 4.

        Weights only change in training mode (or through load_state_dict), and every switch of
        mode drops the cache, so the folded copy is always that of the current weights.
        """
        if getattr(self, "_fold_cache", None) is None:
            folded = []
            with torch.no_grad():
                mods = list(self.body)
                for i, mod in enumerate(mods):
                    if not isinstance(mod, nn.Linear):
                        continue
                    w, b = mod.weight.detach().clone(), mod.bias.detach().clone()
                    nxt = mods[i + 1] if i + 1 < len(mods) else None
                    if isinstance(nxt, nn.BatchNorm1d):
                        assert nxt.running_var is not None and nxt.running_mean is not None
                        scale = nxt.weight / torch.sqrt(nxt.running_var + nxt.eps)
                        w = w * scale[:, None]
                        b = (b - nxt.running_mean) * scale + nxt.bias
                    folded.append((w.t().contiguous(), b))
            self._fold_cache = folded
        assert self._fold_cache is not None
        return self._fold_cache

    def numpy_layers(
        self,
    ) -> tuple[list[tuple[np.ndarray, np.ndarray]], tuple[np.ndarray, np.ndarray] | None]:
        """Frozen eval-mode weights as NumPy: folded body layers (W^T, b) and the head (W^T, b)."""
        body = [(w.numpy().copy(), b.numpy().copy()) for w, b in self._folded()]
        head = None
        if self.head is not None:
            head = (
                self.head.weight.detach().t().contiguous().numpy().copy(),
                self.head.bias.detach().numpy().copy(),
            )
        return body, head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.head is None:
            raise RuntimeError("HagilNet has no classes yet")
        return self.head(self.features(x))
