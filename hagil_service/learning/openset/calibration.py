"""Where the "unknown" threshold comes from: its calibration, the held-out hands it is fitted on,
and the record each version keeps.

The threshold that turns a known-ness score into "unknown", fitted per version at commit time.

The threshold accepts a target share (``open_set.target_tpr``, default 0.95) of hands of known
classes. It is fitted on the held-out samples the service keeps per class: those come from the
same people as the training samples, so their scores are a little too good, and a plain quantile
is too strict for new people. ``spread`` widens the accepted range around the median:

    threshold = q50 - spread * (q50 - q_{1 - target_tpr})

``spread`` 1 is the plain quantile. It only ever widens (lowers) the threshold: below a target of
0.5 the quantile lies above the median, and widening "around the median" would raise it instead.
The default 2 was chosen on a validation split that is not
the one the figures are reported on (Massey with subject 5 held out: spread 1 accepts 64 % of the
new person's known hands, 1.5 75 %, 2 84 %), for one-class detectors and multi-class models
alike; docs/RESULTS.md reports it on subjects 3,4 and on borisgraudt.

Held-out samples: split off when a class is taught, stored with each version, reused later.

Each version stores the held-out landmarks of every class it knows, so the accuracy a version
reports covers its old classes too (how much it forgot), not only the classes it just learned.

The open-set calibration stored with every version: fitted on its held-out samples at commit.

AddClass and every lifecycle operation (update, remove, rename, merge, erase; older versions
rewritten by an erasure too) change what the model keeps or scores, so each fits the "unknown"
threshold again on the new version's held-out samples, the same way, and records it in the
version's ``extra["open_set"]`` (what ``VersionInfo.open_set`` shows).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.features import validate_landmarks
from hagil_service.learning.openset.scores import (
    FEATURE_SPACE,
    PRIOR_KIND,
    fit_temperature,
    prior_temperature,
    prior_threshold,
    threshold_at_tpr,
)

if TYPE_CHECKING:
    from hagil_service.learning.learner import IncrementalLearner


DEFAULT_SPREAD = 2.0
MIN_HELD_OUT = 10
"""Fewer held-out known hands than this, and the calibration falls back to the training samples."""
SHIFTED_SHARE = 0.5
"""With fewer than ``MIN_HELD_OUT`` held-out hands, the prior's threshold still comes down when it
would reject at least this share of them: the teachers' own hands score above strangers', so losing
half of them says these hands differ from the shipped data (another camera pipeline), which one odd
photo cannot."""


@dataclass
class OpenSetCalibration:
    kind: str  # the known-ness score (see hagil_service.learning.openset.scores)
    threshold: float  # known-ness below this is "unknown"
    target_tpr: float
    accepted: float  # share of the calibration hands the threshold accepts
    samples: int  # how many hands it was fitted on
    source: str  # "prior", "prior+held-out", "held-out" or "training" (too few held-out hands)
    spread: float = 1.0
    own_rejected: float | None = None  # share of the teaching people's own held-out hands rejected
    prior: float | None = None  # the shipped prior's threshold for target_tpr (openset.prior)
    temperature: float = 1.0  # of the class probabilities (openset.temperature)
    space: str | None = None  # with the prior: the space known-ness is measured in (openset.scores)

    def describe(self) -> str:
        """One line for a person: how the threshold was fit, on how many hands, what it rejects."""
        how = {
            "prior": "the shipped prior for new people (this version has no held-out hands)",
            "prior+held-out": f"the shipped prior for new people, checked on {self.samples} held-out hand(s)",
            "held-out": f"fitted on {self.samples} held-out hand(s)",
            "training": f"fitted on {self.samples} kept training hand(s) (too few held-out hands)",
        }.get(self.source, self.source)
        if self.own_rejected is not None:
            how += f"; rejects {self.own_rejected:.0%} of the teaching people's own held-out hands"
        kind = self.kind if self.space is None else f"{self.kind} in {self.space}"
        return f"unknown below {self.threshold:.3g} ({kind}, target {self.target_tpr:.0%}): {how}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OpenSetCalibration:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def calibrate(
    kind: str, known: np.ndarray, target_tpr: float = 0.95, spread: float = 1.0, source: str = "held-out"
) -> OpenSetCalibration:
    """Threshold on known-ness scores of known hands (see the module doc for ``spread``)."""
    if not 0.0 < target_tpr < 1.0:
        raise ValueError(f"target_tpr must be in (0, 1), got {target_tpr}")
    s = np.asarray(known, dtype=np.float64)
    if len(s) == 0:
        return OpenSetCalibration(kind, float("-inf"), target_tpr, 1.0, 0, source, spread)
    q = threshold_at_tpr(s, target_tpr)
    median = float(np.median(s))
    thr = q - (spread - 1.0) * max(0.0, median - q)
    return OpenSetCalibration(kind, float(thr), target_tpr, float((s >= thr).mean()), len(s), source, spread)


def calibrate_prior(
    own: np.ndarray,
    target_tpr: float = 0.95,
    spread: float = 1.0,
    shots: int | None = None,
    space: str = FEATURE_SPACE,
) -> OpenSetCalibration:
    """The threshold of the prior space (``openset.prior``) for ``target_tpr``.

    ``own`` are the version's held-out hands (its teaching people's). They cannot say how far a new
    person falls, so they never raise the threshold; with ``MIN_HELD_OUT`` or more of them, a
    threshold that would reject more than ``1 - target_tpr`` of the teachers' own hands (a class
    shown in many ways) comes down to their widened quantile, and with fewer (from 2) when it would
    reject ``SHIFTED_SHARE`` of them. ``shots``: the fewest photos a class was taught from
    (``openset.scores.prior_threshold``); ``space``: the prior space's name."""
    if not 0.0 < target_tpr < 1.0:
        raise ValueError(f"target_tpr must be in (0, 1), got {target_tpr}")
    prior = prior_threshold(target_tpr, shots, space)
    s = np.asarray(own, dtype=np.float64)
    thr, source = prior, "prior"
    if len(s):
        source = "prior+held-out"
        if len(s) >= MIN_HELD_OUT or (len(s) >= 2 and float((s < prior).mean()) >= SHIFTED_SHARE):
            thr = min(prior, calibrate(PRIOR_KIND, s, target_tpr, spread).threshold)
    accepted = float((s >= thr).mean()) if len(s) else 1.0
    own_rejected = None if not len(s) else 1.0 - accepted
    return OpenSetCalibration(
        PRIOR_KIND, float(thr), target_tpr, accepted, len(s), source, spread, own_rejected, prior, space=space
    )


HOLDOUT = "holdout"
"""Name of the artifact that holds a version's held-out samples."""
HoldoutSet = dict[str, np.ndarray]
"""Class name -> held-out landmarks (N x 21 x 2|3)."""


def split_holdout(
    samples: Mapping[str, np.ndarray], fraction: float, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], HoldoutSet]:
    """Per class, keep ``round(n * fraction)`` random samples out of training (at least one when the
    fraction is positive and the class has two or more samples; always at least one for training)."""
    train: dict[str, np.ndarray] = {}
    held: HoldoutSet = {}
    for name, arr in samples.items():
        n = len(arr)
        k = 0
        if fraction > 0 and n >= 2:
            k = min(max(1, round(n * fraction)), n - 1)
        order = rng.permutation(n)
        train[name] = arr[order[k:]]
        if k:
            held[name] = arr[order[:k]]
    return train, held


def holdout_to_bytes(
    holdout: Mapping[str, np.ndarray], subjects: Mapping[str, Sequence[str]] | None = None
) -> bytes:
    """``subjects``: per class, the subject tag of each held-out row (so erasure can find them)."""
    names = list(holdout)
    buf = io.BytesIO()
    arrays = {f"c{i}": np.asarray(holdout[n], dtype=np.float32) for i, n in enumerate(names)}
    tags = {n: [str(t) for t in (subjects or {}).get(n, ())] for n in names}
    if any(tags.values()):  # each distinct tag once (UTF-8), and per row its index in that table
        table = sorted({t for v in tags.values() for t in v})
        where = {t: i for i, t in enumerate(table)}
        arrays["subject_table"] = np.frombuffer(json.dumps(table).encode("utf-8"), dtype=np.uint8)
        for i, n in enumerate(names):
            if tags[n]:
                arrays[f"s{i}"] = np.asarray([where[t] for t in tags[n]], dtype=np.int32)
    np.savez(buf, names=np.array(json.dumps(names)), **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def holdout_subjects_from_bytes(data: bytes) -> dict[str, list[str]]:
    """The subject tags stored with a held-out set ({} for sets saved without them)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if "subject_table" in z.files:
                table = json.loads(z["subject_table"].tobytes().decode("utf-8"))
                names = json.loads(str(z["names"]))
                return {n: [table[k] for k in z[f"s{i}"]] for i, n in enumerate(names) if f"s{i}" in z.files}
            return json.loads(str(z["subjects"])) if "subjects" in z.files else {}  # one tag per row, before
    except Exception as exc:
        raise InvalidInputError(f"not a held-out sample set: {exc}") from None


def holdout_from_bytes(data: bytes) -> HoldoutSet:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = json.loads(str(z["names"]))
            return {n: z[f"c{i}"] for i, n in enumerate(names)}
    except Exception as exc:  # a foreign or damaged file
        raise InvalidInputError(f"not a held-out sample set: {exc}") from None


class OpenSetPolicy(Protocol):
    """What calibration reads of the ``open_set`` settings (``config.OpenSetSettings``)."""

    @property
    def enabled(self) -> bool: ...
    @property
    def target_tpr(self) -> float: ...
    @property
    def spread(self) -> float: ...


def calibrate_version(
    learner: IncrementalLearner, holdout: Mapping[str, np.ndarray], settings: OpenSetPolicy
) -> dict[str, Any]:
    """Fit ``learner``'s threshold on ``holdout`` (kept in the learner) and return the record's entry."""
    calibration = learner.calibrate_open_set(holdout, settings.target_tpr, settings.spread)
    return {**calibration.to_dict(), "enabled": settings.enabled}


# ----- a learner's threshold and temperature -------------------------------------------------------
def calibrate_learner(
    learner: IncrementalLearner,
    held_out: Mapping[str, np.ndarray],
    target_tpr: float = 0.95,
    spread: float | None = None,
) -> OpenSetCalibration:
    """Fit the unknown threshold on held-out hands of known classes (see openset.calibration).

    Fewer than ``MIN_HELD_OUT`` held-out hands, and it uses what the model keeps (exemplars, or
    a one-class model's samples) instead. Either way those hands come from the training people,
    so their known-ness is optimistic for new people: ``spread`` (default ``DEFAULT_SPREAD``)
    widens the threshold around their median (see ``hagil_service.learning.openset.calibration``).
    """
    dims = learner.feature_spec.dims
    rows = [  # held-out sets of different classes may have 2 or 3 coordinates: use the model's
        validate_landmarks(a, dims)[:, :, :dims] for n, a in held_out.items() if n in learner.class_names
    ]
    rows = [r for r in rows if len(r)]
    lms = np.concatenate(rows) if rows else np.zeros((0, 21, dims), np.float32)
    if spread is None:
        spread = DEFAULT_SPREAD
    kind = learner.open_set_kind
    learner.temperature = fit_learner_temperature(learner, held_out)
    if kind == PRIOR_KIND:  # the shipped prior; the teachers' own hands only lower it
        own = learner.knownness(lms) if len(lms) else np.zeros(0)
        learner.open_set = calibrate_prior(
            own, target_tpr, spread, learner.fewest_shots, learner.config.open_set_space
        )
        learner.open_set.temperature = learner.temperature
        return learner.open_set
    source = "held-out"
    if len(lms) < MIN_HELD_OUT:
        source = "training"
        lms = learner.solo if learner.solo is not None else learner.memory_landmarks()
    scores = learner.knownness(lms[:, :, :dims]) if len(lms) else np.zeros(0)
    learner.open_set = calibrate(kind, scores, target_tpr, spread, source)
    learner.open_set.temperature = learner.temperature
    return learner.open_set


def fit_learner_temperature(learner: IncrementalLearner, held_out: Mapping[str, np.ndarray]) -> float:
    """The shipped prior's temperature for this strategy (fitted on new people's hands), else
    the least-NLL one on ``held_out`` (its teachers' hands: at least ``MIN_HELD_OUT``), else 1."""
    learner.temperature = 1.0
    if learner.solo is not None:
        return 1.0
    if learner.config.open_set_score == "prior":
        prior = prior_temperature(learner.config.strategy)
        if prior is not None:
            return prior
    dims = learner.feature_spec.dims
    index = {n: i for i, n in enumerate(learner.class_names)}
    parts = [(index[n], validate_landmarks(a, dims)[:, :, :dims]) for n, a in held_out.items() if n in index]
    parts = [(i, a) for i, a in parts if len(a)]
    if sum(len(a) for _, a in parts) < MIN_HELD_OUT:
        return 1.0
    lms = np.concatenate([a for _, a in parts])
    y = np.concatenate([np.full(len(a), i) for i, a in parts])
    return fit_temperature(np.log(np.maximum(learner.raw_scores(lms), 1e-30)), y)
