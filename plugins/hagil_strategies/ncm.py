"""Nearest class mean on a frozen input space: no training, nothing to forget.

SimpleShot (Wang et al. 2019, "SimpleShot: Revisiting Nearest-Neighbor Classification for
Few-Shot Learning", sec. 3): a hand is centred on the pretraining mean of the space, L2-normalised
(CL2N), and given the class whose mean of such vectors is nearest in cosine. On a pretrained
embedding (``LearnerConfig.embedding``, frozen) this is the few-shot regime's strongest simple
classifier, and a continual one by construction: a new class adds a mean and changes no other
(Rebuffi et al. 2017 keep the same classifier, NEM, on a trained body; here the body never moves,
so old means never go stale). The means are taken over the exemplars, herded in the same space
(iCaRL, alg. 4), so removing, merging and erasing a person's hands act on them like on iCaRL's.

The roll prior: a rotation-invariant space cannot tell shapes apart that differ only by a turn (ASL
h and u, g and q). Each class also keeps the mean direction of its exemplars' palm axis (after the
mirror by chirality), and a hand's cosine to a class loses ``roll_weight * max(0, cos(tol) - cos(d))``
where ``d`` is the angle between the two axes: nothing while the camera rolls by less than
``roll_tolerance``, so rotated hands of a class keep its score (scripts/fewshot/orientation_prior.py).
It is off by default: it helps where people show a gesture at a steady roll (Massey's letters) and
costs where the roll drifts while a gesture is shown (kazuhito00's recording).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from pydantic import Field

from hagil_service.learning.export.canonical import palm_axis_of
from hagil_service.learning.features.canonical import INDEX_MCP, PALM_BASE, PINKY_MCP, WRIST
from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.strategies import Strategy, StrategyParams, TaskContext
from hagil_service.learning.strategies.base import NumpyScorer, TrainStats, softmax_np
from hagil_service.learning.strategies.relabel import first_sources

if TYPE_CHECKING:
    from hagil_service.learning.export.graph import ScoreGraph


class NCMParams(StrategyParams):
    temperature: float = Field(
        0.05, gt=0, description="softmax temperature over the cosines (ranking unaffected; calibrated later)"
    )
    roll_weight: float = Field(
        0.0,
        ge=0,
        description="the roll prior's weight: how much a hand turned away from a class loses; 0: off "
        "(the default); 0.8 for a vocabulary shown at a steady roll, as ASL letters (RESULTS.md, sec. 15)",
    )
    roll_tolerance: float = Field(
        45.0, ge=0, le=180, description="degrees a hand may be turned from a class's mean pose at no cost"
    )


def palm_axis(landmarks: np.ndarray) -> np.ndarray:
    """N x 2 unit directions of the palm axis (wrist to the MCPs' mean), x flipped where the palm's
    chirality is negative, as features.canonical turns a hand before it takes the rotation off."""
    lm = np.asarray(landmarks, np.float64)
    c = lm[:, :, :2] - lm[:, WRIST : WRIST + 1, :2]
    a, b = c[:, INDEX_MCP], c[:, PINKY_MCP]
    sign = np.where(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0, -1.0, 1.0)
    v = c[:, list(PALM_BASE)].sum(axis=1)
    v[:, 0] *= sign
    return (v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-6)).astype(np.float32)


class NCM(Strategy):
    """Cosine to the class means of centred, L2-normalised inputs (SimpleShot's CL2N)."""

    name = "ncm"
    Params = NCMParams
    params: NCMParams
    trains_body = False  # known-ness is the prior space's cosine, whatever open_set_score says

    def __init__(self, params: NCMParams | None = None) -> None:
        super().__init__(params)
        self.centre: np.ndarray | None = None  # the input space's pretraining mean (None: no centring)
        self.class_means: np.ndarray | None = None  # C x D, unit rows (a class with no exemplar: zero)
        self.class_rolls: np.ndarray | None = None  # C x 2, unit mean palm axes (no exemplar: zero)

    def bind_input(self, centre: np.ndarray | None) -> None:
        """The learner tells what its inputs are centred on: a frozen embedding's pretraining mean."""
        self.centre = None if centre is None else np.asarray(centre, np.float32)

    def unit(self, x: np.ndarray) -> np.ndarray:
        """CL2N: x - centre, over its L2 norm (SimpleShot, sec. 3)."""
        f = np.asarray(x, np.float32) if self.centre is None else np.asarray(x, np.float32) - self.centre
        return f / np.maximum(np.sqrt(np.einsum("nf,nf->n", f, f)), 1e-12)[:, None]

    # ----- learning: nothing to train ----------------------------------------------------------
    def train_loop(self, ctx: TaskContext) -> TrainStats:
        start = time.perf_counter()
        if ctx.progress is not None:
            ctx.progress(1, 1, 0.0)
        return TrainStats(0, time.perf_counter() - start, 0.0, len(ctx.x))

    def herding_features(self, net: HagilNet, x: torch.Tensor) -> np.ndarray:
        return self.unit(x.numpy())

    def after_task(self, ctx: TaskContext) -> None:
        self.update_memory(ctx)
        self.refresh(ctx.net, ctx.memory, ctx.num_classes)

    def refresh(self, net: HagilNet, memory: ExemplarMemory, num_classes: int) -> None:
        """Class means from the exemplars, re-normalised (iCaRL's NEM means, alg. 1)."""
        width = net.in_features
        sums = np.zeros((num_classes, width), np.float64)
        x, y = memory.arrays()
        if len(x):
            np.add.at(sums, y, self.unit(x))
        norms = np.maximum(np.linalg.norm(sums, axis=1, keepdims=True), 1e-12)
        self.class_means = (sums / norms).astype(np.float32)
        rolls = np.zeros((num_classes, 2), np.float64)
        for c in memory.classes:
            if c < num_classes and len(memory.landmarks.get(c, ())):
                rolls[c] = palm_axis(memory.landmarks[c]).sum(axis=0)
        norms = np.maximum(np.linalg.norm(rolls, axis=1, keepdims=True), 1e-12)
        self.class_rolls = (rolls / norms).astype(np.float32)

    # ----- scores --------------------------------------------------------------------------------
    def _cosines(self, x: np.ndarray) -> np.ndarray:
        assert self.class_means is not None
        return self.unit(x) @ self.class_means.T

    def similarities(self, x: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        """N x C: the cosines less the roll prior's cost (module doc)."""
        sims = self._cosines(x)
        if self.params.roll_weight > 0 and self.class_rolls is not None:
            tolerance = np.float32(np.cos(np.deg2rad(self.params.roll_tolerance)))
            turned = palm_axis(landmarks) @ self.class_rolls.T
            sims = sims - np.float32(self.params.roll_weight) * np.maximum(tolerance - turned, 0.0)
        return sims

    def numpy_landmark_scorer(self, net: HagilNet) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """Class scores from the inputs and the hands' landmarks (the roll prior needs their pose)."""
        temperature = self.params.temperature
        return lambda x, lm: softmax_np(self.similarities(x, lm) / temperature).astype(np.float32)

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.numpy_scores(x.numpy()))

    def numpy_scores(self, x: np.ndarray) -> np.ndarray:
        """Without the roll prior (no landmarks here); the learner scores through
        ``numpy_landmark_scorer``."""
        return softmax_np(self._cosines(x) / self.params.temperature).astype(np.float32)

    def numpy_scorer(self, net: HagilNet) -> NumpyScorer | None:
        return self.numpy_scores

    def numpy_feature_scorer(self, net: HagilNet) -> None:
        return None  # scores come from the inputs, not HagilNet's body

    def export_scores(self, graph: ScoreGraph) -> str:
        """softmax(cos(x - centre, m_c) / T) over the graph's inputs (the frozen embedding's output)."""
        assert self.class_means is not None
        x = graph.features()
        if self.centre is not None:
            x = graph.op("Sub", x, graph.const(self.centre, "ncm_centre"))
        sims = graph.op(
            "MatMul", graph.l2_normalize(x), graph.const(self.class_means.T.copy(), "ncm_means_t")
        )
        if self.params.roll_weight > 0 and self.class_rolls is not None:
            rolls_t = graph.const(self.class_rolls.T.copy(), "ncm_rolls_t")
            turned = graph.op("MatMul", palm_axis_of(graph), rolls_t)
            tolerance = graph.const(np.float32(np.cos(np.deg2rad(self.params.roll_tolerance))))
            cost = graph.op("Relu", graph.op("Sub", tolerance, turned))
            sims = graph.op(
                "Sub", sims, graph.op("Mul", cost, graph.const(np.float32(self.params.roll_weight)))
            )
        return graph.softmax(graph.op("Div", sims, graph.const(np.float32(self.params.temperature))))

    # ----- state and class lifecycle -------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        arrays = {"class_means": self.class_means, "class_rolls": self.class_rolls}
        return {k: None if v is None else torch.from_numpy(v) for k, v in arrays.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        means, rolls = state.get("class_means"), state.get("class_rolls")
        self.class_means = None if means is None else means.numpy().astype(np.float32)
        self.class_rolls = None if rolls is None else rolls.numpy().astype(np.float32)

    def relabel_classes(self, mapping: np.ndarray, num_classes: int) -> None:
        sources = first_sources(mapping, num_classes)
        if self.class_means is not None:
            self.class_means = self.class_means[sources]
        if self.class_rolls is not None:
            self.class_rolls = self.class_rolls[sources]

    def rehearses(self, operation: str) -> bool:
        return False  # the classifier is the exemplar means, recomputed in ``refresh``

    @classmethod
    def describe_params(cls) -> list[dict[str, Any]]:
        """The training loop's parameters are accepted (model defaults shared with iCaRL still
        apply) but say that ncm ignores them."""
        rows = super().describe_params()
        for row in rows:
            if row["name"] in StrategyParams.model_fields:
                row["description"] = f"not used: ncm does not train ({row['description']})"
        return rows
