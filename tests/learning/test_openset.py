"""Open set: known-ness scores, figures and calibration against hand-computed values; one-class
models and the first trained task on real Massey data."""

from __future__ import annotations

import numpy as np
import pytest
from service_helpers import LANDMARKS, requires_landmarks

from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset import (
    auroc,
    calibrate,
    fit_score,
    fpr_at_tpr,
    knownness,
    threshold_at_tpr,
)
from hagil_service.learning.openset.scores import roc_curve
from hagil_tools.experiments.protocol import SplitConfig, make_split


def test_auroc_counts_pairs_and_half_ties():
    # pairs (k, u): 3>1, 3>2, 2>1, 2=2 (half): (1 + 1 + 1 + 0.5) / 4
    assert auroc(np.array([3.0, 2.0]), np.array([1.0, 2.0])) == pytest.approx(3.5 / 4)
    assert auroc(np.array([5.0, 6.0]), np.array([1.0, 2.0])) == 1.0
    assert auroc(np.array([1.0]), np.array([2.0])) == 0.0


def test_threshold_and_fpr_at_tpr():
    known = np.arange(1.0, 21.0)  # 1..20
    thr = threshold_at_tpr(known, 0.95)
    assert thr == 2.0 and (known >= thr).mean() == 0.95
    assert fpr_at_tpr(known, np.array([0.0, 1.5, 2.0, 30.0]), 0.95) == 0.5
    fpr, tpr = roc_curve(known, np.array([0.0, 30.0]))
    assert fpr[-1] == 1.0 and tpr[-1] == 1.0 and np.all(np.diff(tpr) >= 0)


def test_calibration_spread_widens_around_the_median():
    known = np.arange(1.0, 21.0)
    plain = calibrate("cosine", known, 0.95, spread=1.0)
    assert plain.threshold == 2.0 and plain.accepted == 0.95 and plain.samples == 20
    wide = calibrate("cosine", known, 0.95, spread=2.0)
    assert wide.threshold == pytest.approx(10.5 - 2 * (10.5 - 2.0)) and wide.accepted == 1.0


def test_scores_match_their_formulas():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(30, 4))
    labels = np.repeat([0, 1, 2], 10)
    f = rng.normal(size=(5, 4))
    z = rng.normal(size=(5, 3))
    st = fit_score("mahalanobis", feats, labels, shrinkage=0.3)
    means = np.stack([feats[labels == c].mean(0) for c in range(3)])
    cov = sum(((feats[labels == c] - means[c]).T @ (feats[labels == c] - means[c])) for c in range(3)) / 30
    cov = 0.7 * cov + 0.3 * np.trace(cov) / 4 * np.eye(4)
    prec = np.linalg.inv(cov)
    direct = -np.min([[(x - m) @ prec @ (x - m) for m in means] for x in f], axis=1)
    np.testing.assert_allclose(knownness("mahalanobis", st, f, None), direct, rtol=1e-4, atol=1e-4)
    # energy = logsumexp, MSP = max softmax
    np.testing.assert_allclose(knownness("energy", {}, f, z), np.log(np.exp(z).sum(1)), rtol=1e-6)
    np.testing.assert_allclose(
        knownness("msp", {}, f, z), (np.exp(z) / np.exp(z).sum(1, keepdims=True)).max(1)
    )
    # cosine to the nearest normalised class mean of normalised features; kNN: k-th best cosine
    fn = feats / np.linalg.norm(feats, axis=1, keepdims=True)
    m = np.stack([fn[labels == c].mean(0) for c in range(3)])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    q = f / np.linalg.norm(f, axis=1, keepdims=True)
    np.testing.assert_allclose(
        knownness("cosine", fit_score("cosine", feats, labels), f, None), (q @ m.T).max(1), rtol=1e-5
    )
    sims = np.sort(q @ fn.T, axis=1)[:, ::-1]
    np.testing.assert_allclose(
        knownness("knn", fit_score("knn", feats, labels, k=3), f, None), sims[:, 2], rtol=1e-5
    )


def test_one_pass_scoring_keeps_the_class_scores(tmp_path):
    rng = np.random.default_rng(1)
    samples = {n: rng.normal(size=(12, 21, 2)).astype(np.float32) + i for i, n in enumerate("abc")}
    learner = IncrementalLearner(strategy_params={"epochs_first": 3})
    learner.learn(samples)
    x = rng.normal(size=(7, 21, 2)).astype(np.float32)
    both = learner.scores_open(x)
    np.testing.assert_allclose(both[:, :-1], learner.scores(x), rtol=1e-6)
    np.testing.assert_allclose(both[:, -1], learner.knownness(x), rtol=1e-6)
    mixed = {
        "a": samples["a"][:6],
        "b": np.concatenate([samples["b"][:6], np.zeros((6, 21, 1), np.float32)], 2),
    }
    assert learner.calibrate_open_set(mixed).samples == 12  # 2 and 3 coordinates together
    learner.calibrate_open_set({})  # too few held-out: the exemplars instead
    assert learner.open_set is not None and learner.open_set.source == "training"
    twin = IncrementalLearner.from_bytes(learner.to_bytes())
    assert twin.open_set == learner.open_set
    np.testing.assert_allclose(twin.scores_open(x), both, rtol=1e-5)


@pytest.fixture(scope="module")
def massey():
    data = load_dataset(LANDMARKS)
    return data, make_split(data, SplitConfig(kind="subjects", test_subjects=[3, 4]))


@requires_landmarks
@pytest.mark.parametrize("cls", ["a", "5", "y"])
def test_one_class_model_accepts_new_people_and_rejects_other_classes(massey, cls):
    data, split = massey
    c = data.class_names.index(cls)
    own = split.train.landmarks[split.train.labels == c]
    learner = IncrementalLearner()
    report = learner.learn({cls: own[12:]})
    assert learner.is_one_class and report.epochs == 0
    cal = learner.calibrate_open_set({cls: own[:12]})
    assert cal.source == "held-out" and cal.kind == "cosine-input"
    pred = learner.predict(split.test.landmarks, open_set=True)
    pos = split.test.labels == c
    assert (~pred.unknown[pos]).mean() >= 0.75  # hands of people it never saw
    assert pred.unknown[~pos].mean() >= 0.85  # every other class
    assert auroc(pred.knownness[pos], pred.knownness[~pos]) >= 0.95  # type: ignore[index]


@requires_landmarks
def test_first_task_after_a_one_class_model_trains_as_the_first(massey):
    data, split = massey
    a, b = data.class_names.index("a"), data.class_names.index("b")
    learner = IncrementalLearner(strategy_params={"epochs_first": 7, "epochs_incremental": 3})
    learner.learn(split.train.by_class([a]))
    report = learner.learn(split.train.by_class([b]))
    assert report.task_index == 0 and report.epochs == 7  # epochs_first, nothing distilled
    assert report.new_classes == ["a", "b"] and learner.tasks == [["a", "b"]]
    assert not learner.is_one_class and learner.net.num_classes == 2
    test = split.test.subset(np.isin(split.test.labels, [a, b]))
    names = np.array(learner.predict(test.landmarks).names)
    assert (names == np.array([data.class_names[i] for i in test.labels])).mean() >= 0.9
    assert learner.learn(split.train.by_class([data.class_names.index("c")])).epochs == 3
