"""The ncm strategy (nearest class mean on a frozen input space) and the 'auto' defaults that pick it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hagil_service.config import ModelSettings
from hagil_service.learning.embedding.shipped import hand_v1
from hagil_service.learning.features.canonical import rotate_about_wrist
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.lifecycle.operations import erase_subject, remove_class
from hagil_strategies.ncm import NCM, palm_axis

from helpers_core import synthetic_gestures


def _learner(**params: float) -> IncrementalLearner:
    return IncrementalLearner(
        strategy="ncm", embedding="hand-v1", embedding_mode="frozen", strategy_params=params
    )


def _manual_means(learner: IncrementalLearner) -> np.ndarray:
    """CL2N by hand: hand-v1 of each exemplar, minus its pretraining centre, unit length, averaged."""
    emb = hand_v1()
    rows = []
    for c in range(learner.num_classes):
        e = emb.embed(learner.memory.landmarks[c]) - emb.centre
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        m = e.mean(axis=0)
        rows.append(m / np.linalg.norm(m))
    return np.stack(rows)


def test_ncm_trains_nothing_and_answers_the_nearest_centred_mean():
    learner = _learner(roll_weight=0.0)  # the cosines alone (the roll prior: below)
    before = {k: v.clone() for k, v in learner.net.state_dict().items()}
    report = learner.learn(synthetic_gestures(4, 12, seed=1))
    assert report.epochs == 0
    assert all(torch.equal(before[k], v) for k, v in learner.net.state_dict().items() if k in before)
    strategy = learner.strategy
    assert isinstance(strategy, NCM) and strategy.class_means is not None
    np.testing.assert_allclose(strategy.class_means, _manual_means(learner), atol=1e-5)

    hands = np.concatenate(list(synthetic_gestures(4, 6, seed=2).values()))
    emb = hand_v1()
    unit = emb.embed(hands) - emb.centre
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    expected = (unit @ _manual_means(learner).T).argmax(axis=1)
    assert np.array_equal(learner.predict(hands).labels, expected)


def test_a_new_class_leaves_every_old_mean_as_it_was():
    learner = _learner()
    gestures = synthetic_gestures(5, 12, seed=3)
    learner.learn({n: gestures[n] for n in ("g0", "g1", "g2")})
    old = learner.strategy.class_means.copy()  # type: ignore[attr-defined]
    learner.learn({n: gestures[n] for n in ("g3", "g4")})
    means = learner.strategy.class_means  # type: ignore[attr-defined]
    assert means.shape[0] == 5
    np.testing.assert_array_equal(means[:3], old)  # nothing to forget: no weights moved


def test_erasing_a_person_takes_their_hands_out_of_the_means():
    learner = _learner()
    gestures = synthetic_gestures(3, 8, seed=4)
    tags = {n: ["alice"] * 4 + ["bob"] * 4 for n in gestures}
    learner.learn(gestures, subjects=tags)
    with_bob = learner.strategy.class_means.copy()  # type: ignore[attr-defined]
    report = erase_subject(learner, "bob")
    assert report.exemplars_removed > 0
    assert all(set(learner.memory.subjects_of(c)) == {"alice"} for c in learner.memory.classes)
    np.testing.assert_allclose(learner.strategy.class_means, _manual_means(learner), atol=1e-5)  # type: ignore[attr-defined]
    assert not np.allclose(with_bob, learner.strategy.class_means)  # type: ignore[attr-defined]


def test_removing_a_class_keeps_the_others_means_and_a_saved_version_scores_the_same():
    learner = _learner()
    learner.learn(synthetic_gestures(4, 10, seed=5))
    old = learner.strategy.class_means.copy()  # type: ignore[attr-defined]
    remove_class(learner, "g1")
    np.testing.assert_array_equal(learner.strategy.class_means, old[[0, 2, 3]])  # type: ignore[attr-defined]
    hands = np.concatenate(list(synthetic_gestures(4, 3, seed=6).values()))
    twin = IncrementalLearner.from_bytes(learner.to_bytes())
    np.testing.assert_allclose(twin.scores(hands), learner.scores(hands), atol=1e-6)
    assert twin.class_names == ["g0", "g2", "g3"]


@pytest.mark.parametrize(
    ("fields", "strategy", "embedding"),
    [
        ({}, "ncm", "hand-v1"),  # the user's regime: any hand, any camera roll
        ({"feature_invariance": "none"}, "icarl", None),  # a vocabulary that needs the hand
        ({"feature_invariance": "mirror+scale"}, "icarl", None),  # ... or the camera's roll
        ({"strategy": "il2m"}, "il2m", None),  # an explicit strategy keeps the features it was built on
        ({"strategy": "ncm", "feature_invariance": "none"}, "ncm", None),
        ({"embedding": None}, "icarl", None),
        ({"embedding_mode": "init"}, "icarl", "hand-v1"),
    ],
)
def test_auto_picks_ncm_on_hand_v1_only_where_the_features_are_its_own(fields, strategy, embedding):
    learner = ModelSettings(**fields).learner_fields()
    assert (learner["strategy"], learner["embedding"]) == (strategy, embedding)
    IncrementalLearner(LearnerConfig.model_validate(learner))  # the learner takes what it resolved to


def test_ncm_answers_known_ness_in_the_prior_space_even_when_asked_for_its_own_score():
    """Its HagilNet body never trains: a score on it would be noise, so the prior's cosine it is."""
    learner = IncrementalLearner(
        strategy="ncm", embedding="hand-v1", open_set_score="strategy", open_set_space="hand-v1"
    )
    gestures = synthetic_gestures(3, 10, seed=7)
    learner.learn(gestures)
    assert learner.open_set_kind == "prior-cosine"
    hands = np.concatenate(list(gestures.values()))
    probs, known = learner.scores_open(hands)[:, :-1], learner.knownness(hands)
    # in its own space the best class's cosine is the known-ness: one score, not two
    assert np.array_equal(probs.argmax(axis=1), learner.predict(hands).labels)
    np.testing.assert_allclose(
        known,
        (learner.strategy.unit(learner.extractor(hands)) @ learner.strategy.class_means.T).max(axis=1),
        atol=1e-5,
    )  # type: ignore[attr-defined]


def test_ncm_says_which_parameters_it_ignores():
    rows = {r["name"]: r["description"] for r in NCM.describe_params()}
    assert rows["epochs_first"].startswith("not used: ncm does not train")
    assert not rows["temperature"].startswith("not used")


def test_a_one_class_detector_becomes_ncm_at_the_second_class():
    """Teaching one gesture, then another (`hagil client teach` does): the detector's samples join
    the second task, and both classes get a mean."""
    learner = _learner()
    gestures = synthetic_gestures(2, 8, seed=8)
    learner.learn({"g0": gestures["g0"]})
    assert learner.is_one_class and learner.strategy.class_means is None  # type: ignore[attr-defined]
    learner.learn({"g1": gestures["g1"]})
    assert not learner.is_one_class and learner.class_names == ["g0", "g1"]
    np.testing.assert_allclose(learner.strategy.class_means, _manual_means(learner), atol=1e-5)  # type: ignore[attr-defined]
    hands = np.concatenate([gestures["g0"], gestures["g1"]])
    assert (learner.predict(hands).labels == np.repeat([0, 1], 8)).mean() >= 0.9


def _turned(hands: np.ndarray, degrees: float) -> np.ndarray:
    return rotate_about_wrist(hands, np.full(len(hands), degrees))


def test_the_roll_prior_tells_apart_one_shape_turned_and_spares_a_rolling_camera():
    """Two classes of one shape, one of them turned by 90 degrees (ASL h and u): the cosines in a
    rotation-invariant space cannot tell them apart, the roll prior can; a hand of either turned by
    less than the tolerance keeps its class."""
    hands = synthetic_gestures(1, 24, seed=9)["g0"]  # one shape: 12 hands to teach, 12 to test
    upright, sideways, test = hands[:12], _turned(hands[:12], 90.0), hands[12:]
    plain, posed = _learner(), _learner(roll_weight=0.8)  # the prior is off by default
    for learner in (plain, posed):
        learner.learn({"up": upright, "side": sideways})
    truth = np.repeat([0, 1], 12)
    for degrees in (0.0, 30.0, -30.0):  # the camera rolls within the 45-degree tolerance
        hands = np.concatenate([_turned(test, degrees), _turned(test, 90.0 + degrees)])
        assert (posed.predict(hands).labels == truth).mean() == 1.0
    hands = np.concatenate([test, _turned(test, 90.0)])
    assert (plain.predict(hands).labels == truth).mean() < 0.8  # the same shape to the cosines
    rolls = posed.strategy.class_rolls  # type: ignore[attr-defined]
    assert abs(float(rolls[0] @ rolls[1])) < 0.1  # the two classes' palm axes lie 90 degrees apart
    mean_up = palm_axis(posed.memory.landmarks[0]).mean(axis=0)  # over the exemplars, as the means
    np.testing.assert_allclose(rolls[0], mean_up / np.linalg.norm(mean_up), atol=1e-5)


def test_the_roll_prior_is_exported_as_it_scores():
    """ONNX Runtime gives the learner's own scores with the prior on, hands turned every way
    included (the palm axis, the chirality flip and the tolerance are ops in the graph)."""
    from hagil_service.learning.export.onnx_export import export_learner
    from hagil_service.learning.export.runtime import OnnxScorer

    learner = _learner(roll_weight=0.8)
    gestures = synthetic_gestures(3, 10, seed=11, dims=3)  # the graph takes x, y, z
    learner.learn({**gestures, "turned": _turned(gestures["g0"], 90.0)})
    rng = np.random.default_rng(12)
    hands = np.concatenate(list(synthetic_gestures(3, 20, seed=11, dims=3).values()))
    hands = rotate_about_wrist(hands, rng.uniform(-180, 180, len(hands)))
    hands[::2, :, 0] = 1.0 - hands[::2, :, 0]  # every other hand mirrored: the other hand
    out = OnnxScorer(export_learner(learner)).run(hands)
    np.testing.assert_allclose(out["scores"], learner.scores(hands), atol=1e-4)
    assert np.array_equal(out["labels"], learner.predict(hands).labels)
