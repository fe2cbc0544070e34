"""The methods ``hagil bench fewshot`` sets side by side, each taught the same photos in the same runs.

- ``ServiceMethod`` ("hagil" and its variants): what a new model's AddClass job does with the whole
  vocabulary as its first task, through the service's own code (``service/add_class.py``): the
  learner config from the model settings (``learner_config``), the held-out split
  (``heldout.samples.split_holdout``, with the seed AddClass uses for a model's first version),
  training (``service.training.train_task``) and the calibration (``heldout.calibration``). When the
  service's defaults change, this follows.
- ``NearestMeanBaseline``: cosine to the class means of the 670 raw features (no invariance).
- ``KeypointMLPBaseline``: Kazuhito00's keypoint classifier (wrist-relative x, y flattened, divided
  by their max absolute value; Dropout 0.2, Dense 20 relu, Dropout 0.4, Dense 10 relu, softmax).

The baselines are taught the rows AddClass trains on and fit their threshold on the rows it holds
out, by the service's rule (``fit_threshold``), so the three differ only in the method.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from hagil_service.config import HagilSettings, OpenSetSettings
from hagil_service.learning.features import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset import calibrate, fit_score
from hagil_service.learning.openset.calibration import MIN_HELD_OUT, calibrate_version, split_holdout
from hagil_service.learning.openset.scores import l2_normalize
from hagil_service.training.add_class import learner_config
from hagil_service.training.workers import TrainRequest, train_task

MODEL_ID = "bench"
FIRST_VERSION_SEED = 0
"""AddClass's split seed for a model's first version: ``version * 7919 + len(base classes)`` = 0."""
Samples = dict[str, np.ndarray]


@dataclass
class Taught:
    """A taught model: best class (position in the vocabulary) and known-ness per hand, its threshold."""

    predict: Any
    """``predict(landmarks, rows=None)`` -> (class positions, known-ness) of ``landmarks[rows]``; the
    whole array with ``rows`` lets a method reuse what it computed for that array (features)."""
    threshold: float
    calibration: dict[str, Any] = field(default_factory=dict)


class Method(Protocol):
    name: str

    def teach(self, samples: Samples, subjects: Mapping[str, np.ndarray]) -> Taught: ...


def holdout_rows(samples: Mapping[str, np.ndarray], fraction: float) -> tuple[Samples, Samples]:
    """Row indices per class AddClass trains on and holds out (its own function, its own seed)."""
    index = {n: np.arange(len(a)) for n, a in samples.items()}
    return split_holdout(index, fraction, np.random.default_rng(FIRST_VERSION_SEED))


def fit_threshold(
    kind: str, held: np.ndarray, train: np.ndarray, settings: OpenSetSettings
) -> tuple[float, dict[str, Any]]:
    """The service's rule for the baselines: the held-out hands' scores, or the training hands' when
    fewer than ``MIN_HELD_OUT`` were held out, widened by ``spread`` (openset.calibration)."""
    source, scores = ("held-out", held) if len(held) >= MIN_HELD_OUT else ("training", train)
    cal = calibrate(kind, scores, settings.target_tpr, settings.spread, source)
    return (cal.threshold if settings.enabled else float("-inf")), cal.to_dict()


class ServiceMethod:
    """The service's learner, as AddClass teaches a new model with ``settings``."""

    def __init__(self, name: str, settings: HagilSettings) -> None:
        self.name = name
        self.settings = settings
        self.config = learner_config(settings, MODEL_ID)  # INVALID_ARGUMENT for a bad variant, at once
        self.open_set = settings.model_settings(MODEL_ID).open_set

    def teach(self, samples: Samples, subjects: Mapping[str, np.ndarray]) -> Taught:
        train_rows, held_rows = holdout_rows(samples, self.settings.training.holdout_fraction)
        train = {n: samples[n][r] for n, r in train_rows.items()}
        held = {n: samples[n][r] for n, r in held_rows.items()}
        tags = {n: [str(t) for t in subjects[n][r]] for n, r in train_rows.items()}
        result = train_task(TrainRequest(None, self.config, train, subjects=tags))
        learner = IncrementalLearner.from_bytes(result.learner)
        record = calibrate_version(learner, held, self.open_set)
        record["epochs"] = int(result.report["epochs"])

        def predict(lm: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
            p = learner.predict(lm if rows is None else lm[rows], open_set=True)
            assert p.knownness is not None
            return p.labels, p.knownness

        enabled = bool(record.get("enabled", True)) and learner.open_set is not None
        threshold = learner.open_set.threshold if enabled and learner.open_set else float("-inf")
        return Taught(predict, float(threshold), record)


class _Baseline:
    """Shared by the baselines: AddClass's split and the threshold rule (module doc)."""

    name = "baseline"

    def __init__(self, settings: HagilSettings) -> None:
        self.fraction = settings.training.holdout_fraction
        self.open_set = settings.model_settings(MODEL_ID).open_set

    def split(self, samples: Samples) -> tuple[list[np.ndarray], list[np.ndarray]]:
        train_rows, held_rows = holdout_rows(samples, self.fraction)
        train = [samples[n][train_rows[n]] for n in samples]
        held = [samples[n][held_rows[n]] if n in held_rows else samples[n][:0] for n in samples]
        return train, held


class NearestMeanBaseline(_Baseline):
    """Cosine to the class means of the raw default features (AllEuclidean+WristDiff+AllDiff, 2-D)."""

    name = "ncm-raw"

    CACHED = 4
    """Whole-data-set feature arrays kept: one run's plain and transformed hands."""

    def __init__(self, settings: HagilSettings) -> None:
        super().__init__(settings)
        self.extractor = FeatureExtractor(FeatureSpec.parse(DEFAULT_FEATURES, 2, "none", "none"))
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def features(self, lm: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """The raw features of ``lm[rows]``; those of a whole array given with ``rows`` are cached."""
        if rows is None:
            return self.extractor(np.ascontiguousarray(lm[:, :, :2]))
        if id(lm) not in self._cache:  # the entry keeps ``lm`` alive, so its id is not reused
            if len(self._cache) >= self.CACHED:
                self._cache.pop(next(iter(self._cache)))
            self._cache[id(lm)] = (lm, self.features(lm))
        return self._cache[id(lm)][1][rows]

    def teach(self, samples: Samples, subjects: Mapping[str, np.ndarray]) -> Taught:
        train, held = self.split(samples)
        x = np.concatenate([self.features(a) for a in train])
        y = np.concatenate([np.full(len(a), i) for i, a in enumerate(train)])
        state = fit_score("cosine", x, y)

        def predict(lm: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
            f = self.features(lm, rows)
            sims = l2_normalize(f.astype(np.float64)) @ state["means"].T
            return sims.argmax(axis=1), sims.max(axis=1)  # = openset knownness("cosine", state, f)

        held_lm = np.concatenate(held)
        held_s = predict(held_lm)[1] if len(held_lm) else np.zeros(0)
        threshold, record = fit_threshold("cosine", held_s, predict(np.concatenate(train))[1], self.open_set)
        return Taught(predict, threshold, record)


def keypoint_input(lm: np.ndarray) -> np.ndarray:
    """Kazuhito00's pre-processing: x, y relative to the wrist, flattened, divided by the max |value|."""
    rel = lm[:, :, :2] - lm[:, :1, :2]
    flat = rel.reshape(len(lm), -1).astype(np.float32)
    return flat / np.maximum(np.abs(flat).max(axis=1, keepdims=True), 1e-12)


def keypoint_net(classes: int) -> nn.Sequential:
    """Kazuhito00's keypoint classifier (keypoint_classification.ipynb), in torch."""
    return nn.Sequential(
        nn.Dropout(0.2), nn.Linear(42, 20), nn.ReLU(), nn.Dropout(0.4), nn.Linear(20, 10), nn.ReLU(),
        nn.Linear(10, classes),
    )  # fmt: skip


class KeypointMLPBaseline(_Baseline):
    """Kazuhito00's classifier: Adam (lr 1e-3, Keras' default), batches of 128, his 1000 epochs, no early
    stopping (it needs a validation split the few photos cannot spare)."""

    name = "kazuhito-mlp"

    def __init__(self, settings: HagilSettings, epochs: int = 1000, seed: int = 0) -> None:
        super().__init__(settings)
        self.epochs, self.seed = epochs, seed

    def teach(self, samples: Samples, subjects: Mapping[str, np.ndarray]) -> Taught:
        train, held = self.split(samples)
        x = torch.from_numpy(np.concatenate([keypoint_input(a) for a in train]))
        y = torch.from_numpy(np.concatenate([np.full(len(a), i, np.int64) for i, a in enumerate(train)]))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            net = keypoint_net(len(train))
            opt = torch.optim.Adam(net.parameters(), lr=1e-3)
            net.train()
            for _ in range(self.epochs):
                for batch in torch.randperm(len(x)).split(128):
                    opt.zero_grad()
                    nn.functional.cross_entropy(net(x[batch]), y[batch]).backward()
                    opt.step()
        net.eval()

        def predict(lm: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
            x = torch.from_numpy(keypoint_input(lm if rows is None else lm[rows]))
            with torch.inference_mode():
                p = torch.softmax(net(x), dim=1).numpy()
            return p.argmax(axis=1), p.max(axis=1)

        held_lm = np.concatenate(held)
        held_s = predict(held_lm)[1] if len(held_lm) else np.zeros(0)
        threshold, record = fit_threshold("msp", held_s, predict(np.concatenate(train))[1], self.open_set)
        return Taught(predict, threshold, record)
