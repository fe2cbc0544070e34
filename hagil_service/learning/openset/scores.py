"""What known-ness is: the scores, the shipped prior space they are measured in, temperature
scaling, and the figures that judge them.

Known-ness scores: how much a hand looks like the classes a model was taught (higher = more known).

Every score is plain matrix algebra on the penultimate features ``f`` (N x F, the ReLU output of
HagilNet's body) and, for the logit-based ones, the logits ``z = f W + b``, so one pass over the
body gives both the class scores and the known-ness, and the same formula can be written as an
ONNX graph (MatMul, ReduceMax, ReduceLogSumExp, TopK). The candidates, measured side by side by
``hagil bench openset`` (docs/RESULTS.md):

- ``msp``: max_c softmax(z)_c (Hendrycks & Gimpel 2017, the baseline to beat).
- ``energy``: T log sum_c exp(z_c / T), the negative free energy (Liu et al. 2020, eq. 2 and 5).
- ``cosine``: max_c <f/|f|, m_c>, m_c the re-normalised mean of the L2-normalised exemplar features
  of class c: iCaRL's NEM space (Rebuffi et al. 2017, alg. 1), as a similarity.
- ``mahalanobis``: -min_c (f - mu_c)^T P (f - mu_c), class means mu_c and one tied precision P of
  the exemplar features (Lee et al. 2018, eq. 1 and 2); the covariance is shrunk towards
  (tr S / F) I (Ledoit & Wolf 2004) because a class keeps only a few exemplars.
- ``knn``: the cosine similarity of f/|f| to its k-th nearest normalised exemplar (Sun et al. 2022,
  eq. 1 uses minus the k-th Euclidean distance between normalised vectors, a monotone twin).

The open-set prior shipped with the package: a model-independent known-ness space and how far a
new person's hands fall in it.

A model taught from a handful of photos of one person cannot tell from those photos how different
everyone else's hands are: its own held-out hands score like its training hands. So known-ness is
measured in one fixed space for every model, cosine to the class means after centring (SimpleShot's
CL2N, Wang et al. 2019): the pretrained hand-v1 embedding of the canonical hand (the service
default: a space where untaught shapes lie apart) or the canonical hand's paper features centred on
an average hand ("features"). The threshold for a target true-positive rate comes from how new
people's hands scored there on the shipped data (``scripts/openset_prior/fit.py``; for hand-v1, in
its recipe pretrained without those people). The score lies in [-1, 1] whatever the class or sample
count, so one threshold means the same in every version of a model, and in every model.

Temperature scaling of class probabilities (Guo et al. 2017, "On Calibration of Modern Neural
Networks", sec. 4.2): p_c ** (1 / T), renormalised, with T fitted for least negative log-likelihood.

A strategy's scores are sharp by design (iCaRL's NEM softmax at temperature 0.05 puts 1.00 on
nearly every hand); one scalar fitted on new people's hands makes "y, 0.62" mean 62 %. The ranking,
and so the label, never changes.

Open-set figures: AUROC and the false-positive rate at 95 % true-positive rate.

"Positive" is a hand of a known class; a good known-ness score ranks them above unknown hands.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np

from hagil_service.learning.embedding.base import Embedding
from hagil_service.learning.embedding.registry import load_embedding
from hagil_service.learning.features.canonical import Invariance, canonicalize
from hagil_service.learning.features.spec import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec

ScoreKind = Literal["msp", "energy", "cosine", "mahalanobis", "knn"]
SCORE_KINDS: tuple[str, ...] = ("msp", "energy", "cosine", "mahalanobis", "knn")
OpenState = dict[str, np.ndarray]
"""The fitted arrays of one score (class means, precision, exemplars), float32."""


def l2_normalize(f: np.ndarray) -> np.ndarray:
    return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)


def logsumexp(z: np.ndarray) -> np.ndarray:
    m = z.max(axis=1)
    return m + np.log(np.exp(z - m[:, None]).sum(axis=1))


def fit_score(
    kind: str, feats: np.ndarray, labels: np.ndarray, shrinkage: float = 0.5, k: int = 1
) -> OpenState:
    """Fit ``kind`` on penultimate features of known samples (exemplars): class means, precision..."""
    feats = np.asarray(feats, dtype=np.float64)
    classes = np.unique(labels)
    state: OpenState = {}
    if kind == "cosine":
        fn = l2_normalize(feats)
        state["means"] = l2_normalize(np.stack([fn[labels == c].mean(axis=0) for c in classes]))
    elif kind == "mahalanobis":
        means = np.stack([feats[labels == c].mean(axis=0) for c in classes])
        centred = feats - means[np.searchsorted(classes, labels)]
        cov = centred.T @ centred / max(len(feats), 1)
        dim = cov.shape[0]
        target = max(np.trace(cov) / dim, 1e-6)
        cov = (1.0 - shrinkage) * cov + shrinkage * target * np.eye(dim)
        precision = np.linalg.inv(cov)
        # -(f - mu)^T P (f - mu) = -f^T P f + 2 f^T (P mu) - mu^T P mu: two matmuls per batch.
        state["p"] = precision
        state["pm"] = precision @ means.T  # F x C
        state["mpm"] = np.einsum("cf,fc->c", means, state["pm"])  # C
    elif kind == "knn":
        state["exemplars_t"] = l2_normalize(feats).T.copy()  # F x M
        state["k"] = np.array(min(k, len(feats)), dtype=np.int64)
    elif kind not in ("msp", "energy"):
        raise ValueError(f"unknown known-ness score {kind!r}; choose one of {', '.join(SCORE_KINDS)}")
    return {n: (a.astype(np.float32) if a.dtype.kind == "f" else a) for n, a in state.items()}


def knownness(kind: str, state: OpenState, f: np.ndarray, z: np.ndarray | None) -> np.ndarray:
    """The known-ness of each row (N), from penultimate features ``f`` and logits ``z``."""
    if kind == "msp":
        assert z is not None
        return 1.0 / np.exp(z - z.max(axis=1, keepdims=True)).sum(axis=1)
    if kind == "energy":
        assert z is not None
        return logsumexp(z)
    if kind == "cosine":
        return (l2_normalize(f) @ state["means"].T).max(axis=1)
    if kind == "mahalanobis":
        quad = np.einsum("nf,nf->n", f @ state["p"], f)
        return (2.0 * (f @ state["pm"]) - state["mpm"][None, :]).max(axis=1) - quad
    if kind == "knn":
        sims = l2_normalize(f) @ state["exemplars_t"]
        kk = int(state["k"])
        return np.partition(sims, sims.shape[1] - kk, axis=1)[:, sims.shape[1] - kk]
    raise ValueError(f"unknown known-ness score {kind!r}")


def knownness_fn(kind: str, state: OpenState) -> Callable[[np.ndarray, np.ndarray | None], np.ndarray]:
    return lambda f, z: knownness(kind, state, f, z)


PRIOR_PATH = Path(__file__).with_name("prior.json")
PRIOR_KIND = "prior-cosine"
PRIOR_SPEC = FeatureSpec.parse(DEFAULT_FEATURES, 2, "none", "all")


FEATURE_SPACE = "features"
"""The prior space of the paper features themselves (no embedding)."""

Layers = list[tuple[np.ndarray, np.ndarray]]


@dataclass
class PriorSpace:
    """Hands -> unit vectors of a fixed known-ness space: the features of ``spec``, through an
    embedding's ``layers`` (W^T, b, ReLU after each; none for the paper features), centred on
    ``centre`` (SimpleShot's CL2N), L2-normalised."""

    spec: FeatureSpec
    centre: np.ndarray
    layers: Layers = field(default_factory=list)
    name: str = FEATURE_SPACE
    weights_hash: str = ""
    """The embedding's weights (empty for the paper features): a learner whose frozen extractor is
    this very embedding hands its outputs over instead of its features."""

    def __post_init__(self) -> None:
        self.extractor = FeatureExtractor(self.spec)
        self.centre = np.asarray(self.centre, np.float32)

    @classmethod
    def of_average_hand(cls, average_hand: np.ndarray) -> PriorSpace:
        """The paper features' space, centred on the features of an average canonical hand."""
        avg = np.asarray(average_hand, np.float32)[None, :, :2]
        centre = FeatureExtractor(PRIOR_SPEC)(canonicalize(avg, Invariance(True, True, True)))[0]
        return cls(PRIOR_SPEC, centre)

    @classmethod
    def of_embedding(cls, emb: Embedding) -> PriorSpace:
        """A pretrained embedding's space, centred on its pretraining mean."""
        return cls(emb.spec, emb.centre, emb.numpy_layers(), emb.name, emb.weights_hash)

    def unit_of_features(self, x: np.ndarray) -> np.ndarray:
        """Unit vectors of hands whose features (``spec``) are already extracted."""
        for w, b in self.layers:
            x = np.maximum(x @ w + b, 0.0)
        return self.unit_of_embedding(x)

    def unit_of_embedding(self, x: np.ndarray) -> np.ndarray:
        """Unit vectors of hands already through the layers: centred, L2-normalised."""
        f = x - self.centre
        return f / np.maximum(np.sqrt(np.einsum("nf,nf->n", f, f)), 1e-12)[:, None]

    def embed(self, landmarks: np.ndarray) -> np.ndarray:
        return self.unit_of_features(self.extractor(landmarks))

    def class_means(self, landmarks_per_class: list[np.ndarray]) -> np.ndarray:
        """C x F unit means (a class with no hands gets a zero row: it never wins)."""
        rows = []
        for lm in landmarks_per_class:
            m = self.embed(lm).mean(axis=0) if len(lm) else np.zeros(self.centre.shape, np.float32)
            rows.append(m / max(float(np.linalg.norm(m)), 1e-12))
        return np.stack(rows).astype(np.float32)


@lru_cache(maxsize=1)
def _shipped() -> dict[str, object]:
    return json.loads(PRIOR_PATH.read_text())


def prior_spaces() -> list[str]:
    """The spaces the shipped prior has a threshold table for."""
    spaces = _shipped().get("spaces", {})
    assert isinstance(spaces, dict)
    return [FEATURE_SPACE, *sorted(spaces)]


def _space_table(space: str) -> dict[str, object]:
    if space == FEATURE_SPACE:
        return _shipped()
    spaces = _shipped().get("spaces", {})
    assert isinstance(spaces, dict)
    if space not in spaces:
        raise ValueError(f"the open-set prior has no table for the space {space!r}; it has {prior_spaces()}")
    table = spaces[space]
    assert isinstance(table, dict)
    return table


_spaces: dict[tuple[str, str], PriorSpace] = {}


def prior_space(space: str = FEATURE_SPACE) -> PriorSpace:
    """The known-ness space called ``space``: the paper features' or an embedding's (loaded by name,
    so an embedding registered in-process, as the few-shot benchmark does, takes its place)."""
    if space == FEATURE_SPACE:
        key = (space, "")
        if key not in _spaces:
            _spaces[key] = PriorSpace.of_average_hand(np.asarray(_shipped()["average_hand"], np.float32))
        return _spaces[key]
    _space_table(space)
    emb = load_embedding(space)
    key = (space, emb.weights_hash)
    if key not in _spaces:
        _spaces[key] = PriorSpace.of_embedding(emb)
    return _spaces[key]


def _interp(table: dict[str, float], target_tpr: float) -> float:
    rates = np.array(sorted(float(k) for k in table))
    values = np.array([table[f"{r:.2f}"] for r in rates], np.float64)
    return float(np.interp(target_tpr, rates, values))


def prior_threshold(target_tpr: float, shots: int | None = None, space: str = FEATURE_SPACE) -> float:
    """The known-ness a new person's hand of a taught class reaches with probability ``target_tpr``
    in ``space`` (linear between the shipped rates; clipped to their range). ``shots``: the fewest
    photos any class was taught from; the table of the largest shipped count not above it (None:
    all pooled)."""
    shipped = _space_table(space)
    if shots is not None:
        tables = shipped.get("quantiles_by_shots", {})
        assert isinstance(tables, dict)
        fitted = sorted(int(k) for k in tables if int(k) <= shots)
        if fitted:
            return _interp(tables[str(fitted[-1])], target_tpr)
    table = shipped["quantiles"]
    assert isinstance(table, dict)
    return _interp(table, target_tpr)


def prior_temperature(strategy: str) -> float | None:
    """The temperature that calibrates ``strategy``'s probabilities on new people (None: no prior)."""
    table = _shipped().get("temperature", {})
    assert isinstance(table, dict)
    value = table.get(strategy)
    return None if value is None else float(value)


GRID = np.exp(np.linspace(0.0, np.log(100.0), 200))
"""Temperatures tried: 1 (as is) to 100; below 1 would sharpen what is already too sharp."""


def temper(p: np.ndarray, temperature: float) -> np.ndarray:
    """Rows of ``p`` raised to ``1 / temperature`` and renormalised (``p`` itself at 1)."""
    if temperature == 1.0 or p.shape[1] < 2:
        return p
    # p ** (1/T) / sum: the row's max is 1 after dividing by it, so no overflow and no log
    q = np.maximum(p, 1e-30)  # as the exported graph's Log(Max(p, 1e-30))
    e = (q / q.max(axis=1, keepdims=True)) ** (1.0 / temperature)
    return (e / e.sum(axis=1, keepdims=True)).astype(p.dtype, copy=False)


def nll(logp: np.ndarray, y: np.ndarray, temperature: float) -> float:
    """Summed negative log-likelihood of labels ``y`` under ``logp / temperature``."""
    z = logp / temperature
    z = z - z.max(axis=1, keepdims=True)
    lp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-lp[np.arange(len(y)), y].sum())


def fit_temperature(logp: np.ndarray, y: np.ndarray) -> float:
    """The least-NLL temperature on the grid for log-probabilities ``logp`` (N x C) of labels ``y``."""
    if len(y) == 0 or logp.shape[1] < 2:
        return 1.0
    costs = [nll(logp, y, t) for t in GRID]
    return round(float(GRID[int(np.argmin(costs))]), 4)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Average ranks (1-based) with ties sharing their mean rank."""
    order = np.argsort(x, kind="mergesort")
    sorted_x = x[order]
    ranks = np.empty(len(x), dtype=np.float64)
    _, first, counts = np.unique(sorted_x, return_index=True, return_counts=True)
    mean_rank = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(mean_rank, counts)
    return ranks


def auroc(known: np.ndarray, unknown: np.ndarray) -> float:
    """P(score of a known hand > score of an unknown hand), ties counted half (Mann-Whitney U)."""
    known, unknown = np.asarray(known, np.float64), np.asarray(unknown, np.float64)
    if len(known) == 0 or len(unknown) == 0:
        return float("nan")
    r = _ranks(np.concatenate([known, unknown]))
    u = r[: len(known)].sum() - len(known) * (len(known) + 1) / 2.0
    return float(u / (len(known) * len(unknown)))


def threshold_at_tpr(known: np.ndarray, tpr: float) -> float:
    """The largest threshold that accepts (score >= threshold) at least ``tpr`` of ``known``."""
    s = np.sort(np.asarray(known, np.float64))
    if len(s) == 0:
        return float("-inf")
    idx = int(np.floor((1.0 - tpr) * len(s) + 1e-9))
    return float(s[min(idx, len(s) - 1)])


def fpr_at_tpr(known: np.ndarray, unknown: np.ndarray, tpr: float = 0.95) -> float:
    """Share of unknown hands accepted at the threshold that accepts ``tpr`` of the known ones."""
    if len(unknown) == 0:
        return float("nan")
    return float((np.asarray(unknown) >= threshold_at_tpr(known, tpr)).mean())


def roc_curve(known: np.ndarray, unknown: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false-positive rates, true-positive rates) over every threshold, for plotting."""
    thr = np.unique(np.concatenate([known, unknown]))[::-1]
    k, u = np.sort(known), np.sort(unknown)
    tpr = 1.0 - np.searchsorted(k, thr, side="left") / max(len(k), 1)
    fpr = 1.0 - np.searchsorted(u, thr, side="left") / max(len(u), 1)
    return np.concatenate([[0.0], fpr]), np.concatenate([[0.0], tpr])
