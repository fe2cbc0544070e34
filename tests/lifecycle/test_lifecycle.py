"""Class lifecycle on the learner: update, remove, rename, merge, erase; transactional; persisted.

Synthetic landmarks pin the mechanics; the accuracy figures on real Massey data are in
``hagil bench lifecycle`` and the real-data tests at the end.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hagil_service.common.errors import (
    AlreadyExistsError,
    FailedPreconditionError,
    InvalidInputError,
    NotFoundError,
)
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.lifecycle.operations import (
    erase_subject,
    merge_classes,
    remove_class,
    rename_class,
    update_class,
)
from hagil_service.training.gate import (
    GATE_RULES,
    ForgettingReport,
    family_z,
    forgetting,
    wilson_lower,
)

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 20, "epochs_incremental": 10}
STRATEGIES = ["icarl", "il2m", "finetune", "lwf", "joint", "ncm"]


def _learner(strategy: str = "icarl", classes: int = 5, seed: int = 3):
    data = synthetic_gestures(classes + 1, 20, seed=7)
    learner = IncrementalLearner(LearnerConfig(strategy=strategy, strategy_params=FAST, seed=seed))
    tags = {f"g{c}": [f"p{i % 2}" for i in range(20)] for c in range(classes + 1)}
    learner.learn({"g0": data["g0"], "g1": data["g1"]}, subjects=tags)
    for c in range(2, classes):
        learner.learn({f"g{c}": data[f"g{c}"]}, subjects=tags)
    return learner, data


def _all(data, names):
    return np.concatenate([data[n] for n in names]), [n for n in names for _ in range(len(data[n]))]


def _state_equal(a: IncrementalLearner, b: IncrementalLearner) -> bool:
    sa, sb = a.state_dict(), b.state_dict()

    def eq(x, y):
        if isinstance(x, dict):
            return x.keys() == y.keys() and all(eq(x[k], y[k]) for k in x)
        if isinstance(x, list | tuple):
            return len(x) == len(y) and all(eq(u, v) for u, v in zip(x, y, strict=True))
        if isinstance(x, torch.Tensor):
            return torch.equal(x, y)
        return x == y

    return eq(sa, sb)


def test_exemplars_keep_their_subject_tags_through_save_and_load(tmp_path):
    learner, _ = _learner(classes=3)
    assert all(set(learner.memory.subjects_of(c)) <= {"p0", "p1"} for c in learner.memory.classes)
    assert all(len(learner.memory.subjects_of(c)) == 5 for c in learner.memory.classes)
    learner.save(tmp_path / "m.pt")
    loaded = IncrementalLearner.load(tmp_path / "m.pt")
    assert loaded.memory.subjects == learner.memory.subjects


def test_subject_tags_must_match_the_samples():
    data = synthetic_gestures(2, 5)
    learner = IncrementalLearner(LearnerConfig(strategy_params=FAST))
    with pytest.raises(InvalidInputError, match="5 samples but 2 subject tags"):
        learner.learn(data, subjects={"g0": ["a", "b"]})


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_remove_class_is_gone_and_the_rest_predicts_as_before(strategy):
    learner, data = _learner(strategy)
    x, labels = _all(data, ["g0", "g1", "g3", "g4"])
    before = learner.scores(x)
    report = remove_class(learner, "g2")
    assert learner.class_names == ["g0", "g1", "g3", "g4"]
    assert learner.net.num_classes == 4 and report.train is None and not report.rehearsed
    assert ["g2"] not in learner.tasks and all("g2" not in t for t in learner.tasks)
    after = learner.scores(x)
    assert after.shape == (len(x), 4)
    assert "g2" not in set(learner.predict(data["g2"]).names)
    # No training: the remaining classes' scores are the old ones renormalised without g2 (exact
    # for softmax heads and NEM; IL2M's rectification is applied on the same statistics).
    if strategy != "il2m":
        kept = np.delete(before, 2, axis=1)
        np.testing.assert_allclose(after, kept / kept.sum(1, keepdims=True), rtol=1e-4, atol=1e-6)
    if learner.strategy.uses_memory:
        assert learner.memory.classes == [0, 1, 2, 3] and len(learner.memory) == 20
    pred = np.array(learner.predict(x).names)
    assert (pred == np.array(labels)).mean() > 0.8


def test_remove_drops_the_il2m_statistics_of_that_class():
    learner, _ = _learner("il2m")
    init = learner.strategy.init_means.clone()
    remove_class(learner, "g1")
    assert torch.equal(learner.strategy.init_means, init[[0, 2, 3, 4]])
    assert len(learner.strategy.init_means) == 4 and learner.strategy.num_old == 3


def test_remove_the_only_class_and_unknown_classes_are_refused():
    learner, _ = _learner(classes=2)
    with pytest.raises(NotFoundError, match="no class 'nope'"):
        remove_class(learner, "nope")
    remove_class(learner, "g0")
    with pytest.raises(FailedPreconditionError, match="only class"):
        remove_class(learner, "g1")


def test_rename_keeps_predictions_and_refuses_a_taken_name():
    learner, data = _learner(classes=3)
    before = learner.scores(data["g1"])
    rename_class(learner, "g1", "stop")
    assert learner.class_names == ["g0", "stop", "g2"] and learner.tasks[0] == ["g0", "stop"]
    np.testing.assert_array_equal(learner.scores(data["g1"]), before)
    assert set(learner.predict(data["g1"]).names) == {"stop"}
    with pytest.raises(AlreadyExistsError):
        rename_class(learner, "stop", "g2")
    with pytest.raises(InvalidInputError):
        rename_class(learner, "stop", " padded ")


@pytest.mark.parametrize("strategy", ["icarl", "il2m", "joint"])
def test_update_teaches_a_class_samples_it_got_wrong(strategy):
    learner, data = _learner(strategy, classes=4)
    # A 'new person' whose gesture looks like nothing taught so far (the unseen pose g4), taught
    # to the class that the model calls it least.
    teach, test = data["g4"][:12], data["g4"][12:]
    called = list(learner.predict(test).names)
    target = min(learner.class_names, key=called.count)
    hit_before = called.count(target) / len(called)
    report = update_class(learner, target, teach, subjects=["alice"] * 12)
    others = [n for n in ["g0", "g1", "g2", "g3"] if n != target]
    assert learner.class_names == others + [target]  # the updated class is the newest
    assert learner.tasks[-1] == [target] and report.train is not None and report.train.samples > 12
    hit_after = (np.array(learner.predict(test).names) == target).mean()
    assert hit_before < 0.2 and hit_after >= 0.75
    if learner.strategy.uses_memory:
        # re-herded from old exemplars and new samples together, within the budget
        tags = learner.memory.subjects_of(3)
        assert len(tags) == 5 and "alice" in tags
    x, labels = _all(data, others)
    assert (np.array(learner.predict(x).names) == np.array(labels)).mean() > 0.8


@pytest.mark.parametrize("strategy", ["icarl", "il2m", "lwf"])
def test_merge_joins_two_classes_into_one(strategy):
    learner, data = _learner(strategy)
    report = merge_classes(learner, ["g1", "g3"], "g1/g3")
    assert learner.class_names == ["g0", "g1/g3", "g2", "g4"]
    assert learner.tasks[0] == ["g0", "g1/g3"] and learner.tasks[2] == []
    assert learner.net.num_classes == 4
    if learner.strategy.uses_memory:
        tags = learner.memory.subjects_of(1)
        assert len(tags) == 5 and report.exemplars_removed == 5
        assert report.rehearsed == (strategy == "il2m")
    if strategy != "lwf":  # LwF keeps no samples to teach the kept head row the other class
        both = np.concatenate([data["g1"], data["g3"]])
        assert (np.array(learner.predict(both).names) == "g1/g3").mean() > 0.9
    with pytest.raises(InvalidInputError):
        merge_classes(learner, ["g0"], "x")
    with pytest.raises(AlreadyExistsError):
        merge_classes(learner, ["g0", "g2"], "g4")


def test_icarl_merge_mean_is_that_of_the_reherded_exemplars():
    learner, _ = _learner("icarl")
    merge_classes(learner, ["g0", "g4"], "both")
    feats = learner.memory.features[0]
    with torch.no_grad():
        f = torch.nn.functional.normalize(learner.net.features(torch.from_numpy(feats)), dim=1)
    expected = torch.nn.functional.normalize(f.mean(0), dim=0)
    torch.testing.assert_close(learner.strategy.class_means[0], expected)


def test_erase_drops_every_exemplar_of_that_person_and_recomputes_means():
    learner, _ = _learner("icarl")
    means = learner.strategy.class_means.clone()
    report = erase_subject(learner, "p0")
    assert report.exemplars_removed > 0
    assert all("p0" not in learner.memory.subjects_of(c) for c in learner.memory.classes)
    assert not torch.equal(means, learner.strategy.class_means)
    p0_rows = 0
    for c in learner.memory.classes:
        p0_rows += sum(t == "p0" for t in learner.memory.subjects_of(c))
    assert p0_rows == 0 and len(learner.memory) == 25 - report.exemplars_removed


def test_erase_refuses_to_orphan_a_class_unless_asked():
    data = synthetic_gestures(3, 10, seed=1)
    learner = IncrementalLearner(LearnerConfig(strategy_params=FAST))
    learner.learn({"a": data["g0"], "b": data["g1"]}, subjects={"a": ["bob"] * 10, "b": ["ann", "bob"] * 5})
    snap = learner.clone()
    with pytest.raises(FailedPreconditionError, match=r"\['a'\].*bob"):
        erase_subject(learner, "bob")
    assert _state_equal(learner, snap)
    report = erase_subject(learner, "bob", remove_orphans=True)
    assert learner.class_names == ["b"] and report.removed_classes == ["a"]
    assert learner.memory.subjects_of(0) == ["ann"] * len(learner.memory.features[0])


def test_erase_is_refused_for_joint_which_keeps_untagged_samples():
    learner, _ = _learner("joint", classes=2)
    with pytest.raises(FailedPreconditionError, match="joint"):
        erase_subject(learner, "p0")


def test_a_failed_operation_changes_nothing(monkeypatch):
    learner, data = _learner("icarl", classes=3)
    snap = learner.clone()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(learner.strategy, "train_loop", boom)
    with pytest.raises(RuntimeError):
        update_class(learner, "g0", data["g0"][:5])
    assert _state_equal(learner, snap) and learner.class_names == ["g0", "g1", "g2"]
    # fails half-way: after the head and the memory were relabelled
    monkeypatch.setattr(learner.strategy, "relabel_classes", boom)
    for op in (lambda: remove_class(learner, "g1"), lambda: merge_classes(learner, ["g0", "g1"], "m")):
        with pytest.raises(RuntimeError):
            op()
        assert _state_equal(learner, snap)
    np.testing.assert_array_equal(learner.scores(data["g1"]), snap.scores(data["g1"]))


def test_operations_survive_save_and_load_and_learning_continues(tmp_path):
    learner, data = _learner("il2m")
    update_class(learner, "g2", data["g2"][:6])
    remove_class(learner, "g0")
    merge_classes(learner, ["g1", "g4"], "g14")
    rename_class(learner, "g3", "three")
    learner.save(tmp_path / "m.pt")
    loaded = IncrementalLearner.load(tmp_path / "m.pt")
    x = np.concatenate(list(data.values()))
    np.testing.assert_array_equal(loaded.scores(x), learner.scores(x))
    loaded.learn({"g5": data["g5"]})
    assert loaded.class_names == ["g14", "three", "g2", "g5"]


def test_forgetting_report_flags_a_harmful_increment():
    learner, data = _learner("icarl", classes=3)
    after = learner.clone()
    after.learn({"impostor": data["g1"]})  # g1's samples under a new name
    x, labels = _all(data, ["g0", "g1", "g2"])
    report = forgetting(learner, after, x, labels, max_points=5)
    assert report.before["g1"] > 0.9 and report.after["g1"] < 0.6
    assert not report.passed and "g1" in report.message() and report.drop_points > 5
    # what g1 lost went to the new name: counted per class, the others lost nothing to it
    assert report.increment == ("impostor",) and report.samples["g1"] == int(
        (np.asarray(labels) == "g1").sum()
    )
    lost = round((report.before["g1"] - report.after["g1"]) * report.samples["g1"])
    assert report.taken["g1"] >= lost > 0 and report.taken["g0"] == report.taken["g2"] == 0
    ok = forgetting(learner, learner.clone(), x, labels, max_points=5)
    assert ok.passed and ok.drop_points == 0 and not any(ok.taken.values())


def test_wilson_bound_and_family_z_against_hand_computed_values():
    # p = 3/11, z = 1.645: (p + z^2/22 - z sqrt(p(1-p)/11 + z^2/484)) / (1 + z^2/11) = 0.11469
    assert wilson_lower(3, 11, 1.6448536) == pytest.approx(0.114694, abs=1e-5)
    assert wilson_lower(0, 11) == 0.0 and wilson_lower(0, 0) == 0.0
    assert family_z(1) == pytest.approx(1.644854, abs=1e-5)  # one class: plain 95 % one-sided
    assert family_z(10) == pytest.approx(2.575829, abs=1e-5)  # 0.5 % each (Bonferroni)


def _counts(taken: dict[str, int], before: float = 1.0, n: int = 11, classes: int = 12) -> ForgettingReport:
    """12 old classes of 11 held-out samples, right before; each loses what the new class took."""
    names = [f"c{i}" for i in range(classes)]
    after = {c: before - taken.get(c, 0) / n for c in names}
    return ForgettingReport(
        {c: before for c in names}, after, 5.0, {c: n for c in names}, dict(taken), ("new",)
    )


def test_class_rule_refuses_one_taken_class_the_mean_passes():
    harmful = _counts({"c3": 4})  # 4 of 11 taken: mean drop 3.0 points
    assert harmful.drop_points == pytest.approx(100 * 4 / 11 / 12)
    assert harmful.passes("mean", 5) and not harmful.passes("class", 5) and not harmful.passed
    assert harmful.taken_classes() == ["c3"]
    assert "4 of 11 held-out samples of c3 are now called new" in harmful.message()
    # noise: two samples of one class, one each of others: within the bound at 12 classes
    ordinary = _counts({"c3": 2, "c5": 1, "c7": 1})
    assert ordinary.passes("class", 5) and ordinary.taken_classes() == []
    # 3 of 11 is the least refused at 12 classes; a larger gate needs more
    assert not _counts({"c1": 3}).passes("class", 5) and _counts({"c1": 3}).passes("class", 15)
    # a mean drop past the gate refuses under both rules
    broad = _counts({c: 1 for c in [f"c{i}" for i in range(12)]})
    assert broad.drop_points > 5 and not broad.passes("mean", 5) and not broad.passes("class", 5)
    assert _counts({}).passes("class", None)  # no gate


def test_gate_rules_are_the_ones_the_config_offers():
    from hagil_service.config import FORGETTING_RULES

    assert set(FORGETTING_RULES) == set(GATE_RULES)
