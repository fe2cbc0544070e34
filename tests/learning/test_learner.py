import numpy as np
import pytest

from hagil_service.common.errors import AlreadyExistsError, FailedPreconditionError, InvalidInputError
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.strategies.base import mlp_np, softmax_np

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 20, "epochs_incremental": 10}


@pytest.fixture()
def trained():
    data = synthetic_gestures(4, 25, seed=7)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST, seed=3))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    learner.learn({"g2": data["g2"]})
    return learner, data


def test_learns_and_predicts_names_in_learning_order(trained):
    learner, data = trained
    assert learner.class_names == ["g0", "g1", "g2"]
    pred = learner.predict(data["g2"])
    assert pred.scores.shape == (25, 3)
    np.testing.assert_allclose(pred.scores.sum(1), 1.0, atol=1e-5)
    assert (np.array(pred.names) == "g2").mean() > 0.9
    one = learner.predict(data["g1"][0])  # a single hand, 21 x 2
    assert one.names[0] == "g1" and one.scores.shape == (1, 3)


def test_save_and_load_give_bit_identical_predictions(trained, tmp_path):
    learner, data = trained
    x = np.concatenate(list(data.values()))
    learner.save(tmp_path / "m.pt")
    loaded = IncrementalLearner.load(tmp_path / "m.pt")
    assert np.array_equal(learner.scores(x), loaded.scores(x))
    assert loaded.class_names == learner.class_names and len(loaded.memory) == len(learner.memory) == 15
    # and it keeps learning from where it stopped
    loaded.learn({"g3": data["g3"]})
    assert loaded.class_names[-1] == "g3"


@pytest.mark.parametrize(
    "task, error, message",
    [
        ({}, InvalidInputError, "at least one"),
        ({"g0": np.zeros((3, 21, 2))}, AlreadyExistsError, "already exists"),
        ({"new": np.full((3, 21, 2), np.nan)}, InvalidInputError, "NaN"),
        ({"new": np.zeros((3, 20, 2))}, InvalidInputError, "shape"),
        ({"": np.zeros((3, 21, 2))}, InvalidInputError, "non-empty"),
        ({"new": np.zeros((0, 21, 2))}, InvalidInputError, "empty"),
    ],
)
def test_bad_tasks_fail_clearly_and_change_nothing(trained, task, error, message):
    learner, data = trained
    x = np.concatenate(list(data.values()))
    before = learner.to_bytes()
    scores = learner.scores(x)
    with pytest.raises(error, match=message):
        learner.learn(task)
    assert learner.to_bytes() == before
    assert np.array_equal(learner.scores(x), scores)


def test_failure_during_training_rolls_back(trained, monkeypatch):
    learner, data = trained
    x = np.concatenate(list(data.values()))
    scores, names = learner.scores(x), list(learner.class_names)

    def boom(epoch, epochs, loss):
        if epoch == 3:
            raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        learner.learn({"g3": data["g3"]}, progress=boom)
    assert learner.class_names == names and learner.net.num_classes == 3
    assert np.array_equal(learner.scores(x), scores)


def test_a_new_class_from_one_sample(trained):
    learner, data = trained
    learner.learn({"g3": data["g3"][:1]})
    assert learner.class_names[-1] == "g3"
    assert len(learner.memory.features[3]) == 1


def test_untrained_model_and_unknown_strategy():
    with pytest.raises(FailedPreconditionError):
        IncrementalLearner().predict(np.zeros((21, 2)))
    with pytest.raises(Exception, match="unknown strategy"):
        IncrementalLearner(LearnerConfig(strategy="nope"))


def test_learning_is_deterministic_under_a_seed():
    data = synthetic_gestures(3, 15, seed=9)
    outs = []
    for _ in range(2):
        learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST, seed=11))
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        learner.learn({"g2": data["g2"]})
        outs.append(learner.scores(data["g2"]))
    assert np.array_equal(outs[0], outs[1])


def test_progress_reports_every_epoch(trained):
    learner, data = trained
    seen = []
    learner.learn({"g3": data["g3"]}, progress=lambda e, n, loss: seen.append((e, n)))
    assert seen == [(e, 10) for e in range(1, 11)]


@pytest.mark.parametrize(
    "strategy, params",
    [
        ("icarl", {}),
        ("icarl", {"nem": "false"}),
        ("joint", {}),
        ("il2m", {"scores": "softmax"}),
        ("il2m", {"scores": "logits"}),
    ],
)
def test_numpy_fast_path_matches_the_torch_scores(strategy, params):
    data = synthetic_gestures(3, 20, seed=12)
    learner = IncrementalLearner(LearnerConfig(strategy=strategy, strategy_params={**FAST, **params}))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    learner.learn({"g2": data["g2"]})
    x = np.concatenate(list(data.values()))
    assert learner.strategy.numpy_scorer(learner.net) is not None
    np.testing.assert_allclose(learner.scores(x), learner.torch_scores(learner.extractor(x)), atol=1e-5)
    assert np.array_equal(learner.scores(x).argmax(1), learner.torch_scores(learner.extractor(x)).argmax(1))


def test_il2m_numpy_path_rectifies_old_classes_when_a_new_class_wins():
    """The NumPy twin applies the stored factors only to rows whose top class is new, as ``scores``."""
    data = synthetic_gestures(3, 20, seed=13)
    learner = IncrementalLearner(LearnerConfig(strategy="il2m", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    learner.learn({"g2": data["g2"]})
    s = learner.strategy
    assert s.num_old == 2 and s.confidence
    body, (w_t, b) = learner.net.numpy_layers()
    f = mlp_np(learner.extractor(np.concatenate(list(data.values()))), body)
    plain = softmax_np(f @ w_t + b)
    out = s.numpy_feature_scorer(learner.net)(f)
    new_wins = plain.argmax(1) == 2
    assert new_wins.any() and (~new_wins).any()
    np.testing.assert_allclose(out[~new_wins], plain[~new_wins], atol=1e-6)  # untouched
    expect = plain[new_wins].copy()
    expect[:, :2] *= s._factor().numpy()
    np.testing.assert_allclose(out[new_wins], expect / expect.sum(1, keepdims=True), atol=1e-6)
