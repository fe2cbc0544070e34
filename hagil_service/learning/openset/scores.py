"""Known-ness scores: how much a hand looks like the classes a model was taught (higher = more known).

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
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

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
