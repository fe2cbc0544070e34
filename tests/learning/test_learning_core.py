"""The learning core pinned: losses against hand-computed values, NEM on a constructed case, the lr
schedule and IL2M's statistics from real training, Joint's data, exemplar selection, the metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.memory import ExemplarMemory, MemoryConfig
from hagil_service.learning.nn import HagilNet, NetConfig
from hagil_service.learning.strategies import TaskContext, load_strategy
from hagil_strategies._distill import bce_distillation, facil_distillation, kd_distillation
from hagil_tools.experiments.metrics import summarize_matrix, task_metrics

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 30, "epochs_incremental": 15, "schedule": "plateau"}


def sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


# ----- losses ------------------------------------------------------------------------------------
NEW = torch.tensor([[1.0, -1.0, 5.0]])  # the third column is a new class: no distillation on it
OLD = torch.tensor([[0.0, 2.0]])


def test_bce_distillation_matches_the_hand_computed_sum_over_old_classes():
    expected = 0.0
    for z, t in ((1.0, sigmoid(0.0)), (-1.0, sigmoid(2.0))):
        expected += -(t * math.log(sigmoid(z)) + (1 - t) * math.log(1 - sigmoid(z)))
    assert float(bce_distillation(NEW, OLD)) == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(2.0074, abs=1e-4)


def test_kd_distillation_is_kl_of_softened_outputs_times_t_squared():
    # T = 2: softmax([0.5, -0.5]) vs softmax([0, 1]); the log-ratios are exactly +-1.
    p = [sigmoid(1.0), sigmoid(-1.0)]
    q = [sigmoid(-1.0), sigmoid(1.0)]
    kl = sum(qi * math.log(qi / pi) for pi, qi in zip(p, q, strict=True))
    assert float(kd_distillation(NEW, OLD, 2.0)) == pytest.approx(4 * kl, rel=1e-5)
    assert 4 * kl == pytest.approx(1.8485, abs=1e-4)


def test_facil_distillation_is_cross_entropy_without_t_squared():
    p = [sigmoid(1.0), sigmoid(-1.0)]
    p = [(pi + 1e-5 / 2) / (1 + 1e-5) for pi in p]  # FACIL's eps smoothing
    q = [sigmoid(-1.0), sigmoid(1.0)]
    expected = -sum(qi * math.log(pi) for pi, qi in zip(p, q, strict=True))
    assert float(facil_distillation(NEW, OLD, 2.0)) == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(1.0444, abs=1e-4)


def _lwf_ctx(num_old: int, num_classes: int) -> TaskContext:
    net = HagilNet(4, num_classes, NetConfig(hidden=(3,), dropout=0.0, batch_norm=False))
    return TaskContext(
        net=net,
        memory=ExemplarMemory(),
        x=torch.zeros(1, 4),
        y=torch.tensor([num_classes - 1]),
        landmarks=np.zeros((1, 21, 2), np.float32),
        new_classes=list(range(num_old, num_classes)),
        task_index=1,
        generator=torch.Generator(),
        rng=np.random.default_rng(0),
    )


def test_lwf_loss_per_mode_against_hand_computed_terms():
    logits = torch.tensor([[1.0, -1.0, 0.5, 2.0]])
    y = torch.tensor([3])
    old = torch.tensor([[0.0, 2.0]])
    ctx = _lwf_ctx(2, 4)
    log_sum = math.log(sum(math.exp(v) for v in (1.0, -1.0, 0.5, 2.0)))
    ce_all = log_sum - 2.0
    ce_task = math.log(math.exp(0.5) + math.exp(2.0)) - 2.0
    kd = float(kd_distillation(logits, old, 2.0))
    kd_facil = float(facil_distillation(logits, old, 2.0))
    cases = {
        ("default", "all"): ce_all + kd,
        ("default", "task"): ce_task + kd,
        ("facil", "all"): ce_task + kd_facil,  # facil ignores ce_scope: always the task's head
    }
    for (mode, scope), expected in cases.items():
        s = load_strategy("lwf", {"mode": mode, "ce_scope": scope})
        s._old_logits = old
        got = float(s.loss(ctx, torch.tensor([0]), torch.zeros(1, 4), y, logits))
        assert got == pytest.approx(expected, rel=1e-5), (mode, scope)


def test_lwf_task_cross_entropy_of_a_one_class_task_is_zero_through_lwf_loss():
    """FACIL's LwF on one class per task: the CE over a one-logit head has nothing to learn."""
    s = load_strategy("lwf", {"mode": "facil"})
    ctx = _lwf_ctx(2, 3)
    logits = torch.tensor([[3.0, -2.0, 0.7]] * 4, requires_grad=True)
    loss = s.loss(ctx, torch.arange(4), torch.zeros(4, 4), torch.full((4,), 2), logits)
    assert float(loss.detach()) == 0.0  # no old logits cached: CE only
    loss.backward()
    assert logits.grad is not None and float(logits.grad.abs().sum()) == 0.0


def test_lwf_facil_leaves_the_old_head_rows_untouched_and_default_trains_them():
    data = synthetic_gestures(3, 20, seed=3)
    heads = {}
    for mode in ("facil", "default"):
        learner = IncrementalLearner(LearnerConfig(strategy="lwf", strategy_params={**FAST, "mode": mode}))
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        before = learner.net.head.weight.detach()[:2].clone(), learner.net.head.bias.detach()[:2].clone()
        body_before = learner.net.body[0].weight.detach().clone()
        learner.learn({"g2": data["g2"]})
        after = learner.net.head.weight.detach()[:2], learner.net.head.bias.detach()[:2]
        heads[mode] = [torch.equal(b, a) for b, a in zip(before, after, strict=True)]
        assert not torch.equal(body_before, learner.net.body[0].weight.detach())  # the body learns
    assert heads["facil"] == [True, True]
    assert heads["default"] == [False, False]


def test_icarl_without_distillation_trains_differently():
    data = synthetic_gestures(3, 20, seed=4)
    weights = {}
    for distil in (True, False):
        params = {**FAST, "distillation": distil}
        learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=params, seed=1))
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        first = {k: v.clone() for k, v in learner.net.state_dict().items()}
        learner.learn({"g2": data["g2"]})
        weights[distil] = (first, learner.net.state_dict())
    # same start (same seed, same first task), different second task
    for k, v in weights[True][0].items():
        assert torch.equal(v, weights[False][0][k]), k
    diff = max(float((weights[True][1][k] - weights[False][1][k]).abs().max()) for k in weights[True][1])
    assert diff > 1e-3


# ----- NEM ---------------------------------------------------------------------------------------
def _identity_net() -> HagilNet:
    """Features = relu(x) on 2 inputs; a head whose logits always favour class 0."""
    net = HagilNet(2, 2, NetConfig(hidden=(2,), dropout=0.0, batch_norm=False))
    with torch.no_grad():
        net.body[0].weight.copy_(torch.eye(2))
        net.body[0].bias.zero_()
        net.head.weight.copy_(torch.tensor([[1.0, 1.0], [0.0, 0.0]]))
        net.head.bias.copy_(torch.tensor([5.0, 0.0]))
    return net.eval()


def test_nem_picks_the_nearest_class_mean_where_the_head_disagrees():
    s = load_strategy("icarl")
    s.class_means = torch.tensor([[0.0, 1.0], [1.0, 0.0]])  # class 1's mean points along x
    net = _identity_net()
    x = torch.tensor([[0.9, 0.1], [0.2, 0.8]])
    assert torch.softmax(net(x), 1).argmax(1).tolist() == [0, 0]  # the head says class 0 for both
    assert s.scores(net, x).argmax(1).tolist() == [1, 0]  # NEM: nearest mean
    numpy_scores = s.numpy_scorer(net)(x.numpy())
    np.testing.assert_allclose(numpy_scores, s.scores(net, x).numpy(), atol=1e-6)
    s.params = s.params.model_copy(update={"nem": False})
    assert s.scores(net, x).argmax(1).tolist() == [0, 0]


def test_icarl_class_means_are_the_normalised_means_of_the_exemplar_features():
    data = synthetic_gestures(3, 20, seed=4)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    learner.learn({"g2": data["g2"]})
    with torch.no_grad():
        for c in range(3):
            f = learner.net.features(torch.from_numpy(learner.memory.features[c]))
            f = f / f.norm(dim=1, keepdim=True)
            mean = f.mean(0) / f.mean(0).norm()
            torch.testing.assert_close(learner.strategy.class_means[c], mean, atol=1e-5, rtol=1e-5)


# ----- the lr schedule ---------------------------------------------------------------------------
def _task(per_class: int = 40, seed: int = 0, net_seed: int = 0) -> TaskContext:
    data = synthetic_gestures(3, per_class, seed=seed, noise=0.05)
    learner = IncrementalLearner(LearnerConfig(seed=net_seed))
    lms = np.concatenate(list(data.values()))
    torch.manual_seed(net_seed)
    net = HagilNet(learner.feature_spec.size, 3)
    return TaskContext(
        net=net,
        memory=ExemplarMemory(),
        x=torch.from_numpy(learner.extractor(lms)),
        y=torch.from_numpy(np.repeat(np.arange(3), per_class)),
        landmarks=lms,
        new_classes=[0, 1, 2],
        task_index=0,
        generator=torch.Generator().manual_seed(0),
        rng=np.random.default_rng(0),
    )


def expected_lrs(monitored: list[float], lr: float, factor: float, patience: int) -> list[float]:
    """The paper's rule replayed: the lr an epoch runs with, given the losses watched before it."""
    out, best, bad = [lr], math.inf, 0
    for loss in monitored[:-1]:
        if loss < best:
            best, bad = loss, 0
        else:
            bad += 1
            if bad == patience:
                lr, bad = lr / factor, 0
        out.append(lr)
    return out


@pytest.mark.parametrize("schedule", ["plateau", "facil"])
def test_lr_drops_after_exactly_the_configured_patience(schedule):
    # a high lr makes the watched loss bounce, so the schedule has work to do
    params = {"schedule": schedule, "lr": 0.05, "lr_patience": 2, "lr_min": 1e-6, "epochs_first": 25}
    s = load_strategy("finetune", params)
    stats = s.train_loop(_task())
    assert len(stats.lrs) == stats.epochs == len(stats.monitored)
    assert stats.lrs == pytest.approx(expected_lrs(stats.monitored, 0.05, 3.0, 2))
    assert len(set(stats.lrs)) >= 3  # it did drop, more than once
    if schedule == "plateau":
        assert stats.epochs == 25  # no early stop
    elif stats.epochs < 25:  # facil stops only when the next lr would fall below lr_min
        assert stats.lrs[-1] / 3 < 1e-6 <= stats.lrs[-1]


def test_plateau_watches_the_training_loss_and_facil_a_held_out_split():
    s = load_strategy("finetune", {"schedule": "plateau", "epochs_first": 5})
    stats = s.train_loop(_task())
    assert stats.val_samples == 0 and stats.samples == 120
    assert stats.monitored[-1] == stats.final_loss
    ctx = _task()
    s = load_strategy("finetune", {"schedule": "facil", "epochs_first": 5, "val_fraction": 0.1})
    stats = s.train_loop(ctx)
    assert stats.val_samples == 12 and stats.samples == 108 and len(ctx.x) == 108 == len(ctx.landmarks)
    assert ctx.val_y is not None and np.bincount(ctx.val_y.numpy()).tolist() == [4, 4, 4]
    assert stats.monitored[-1] != stats.final_loss


def test_facil_restores_the_best_model_and_stops_below_lr_min():
    s = load_strategy(
        "finetune",
        {"schedule": "facil", "lr": 0.05, "lr_patience": 2, "lr_min": 0.05 / 3**2, "epochs_first": 200},
    )
    ctx = _task()
    stats = s.train_loop(ctx)
    # 0.05 -> 0.0167 -> 0.0056 and the next drop falls below lr_min: stop long before 200
    assert stats.epochs < 200 and sorted(set(stats.lrs), reverse=True) == pytest.approx(
        [0.05, 0.05 / 3, 0.05 / 9]
    )
    assert stats.best_epoch < stats.epochs  # the last epochs were worse: it ends on the best ones
    best = min(stats.monitored)
    assert stats.monitored[stats.best_epoch - 1] == best
    assert s._validation_loss(ctx, len(ctx.x), ctx.val_x, ctx.val_y) == pytest.approx(best, rel=1e-6)


def test_validation_split_keeps_a_training_sample_of_every_class():
    ctx = _task(per_class=2)
    s = load_strategy("finetune", {"schedule": "facil", "val_fraction": 0.9})
    s.split_validation(ctx)
    assert np.bincount(ctx.y.numpy()).tolist() == [1, 1, 1] and len(ctx.val_y) == 3
    ctx = _task(per_class=3)
    load_strategy("finetune", {"schedule": "facil", "val_fraction": 0.1}).split_validation(ctx)
    assert ctx.val_x is None and len(ctx.x) == 9  # nothing to hold out: the training loss is watched


# ----- IL2M --------------------------------------------------------------------------------------
@pytest.mark.parametrize("scores", ["softmax", "logits"])
def test_il2m_statistics_are_those_of_the_trained_model(scores):
    data = synthetic_gestures(3, 20, seed=6)
    learner = IncrementalLearner(LearnerConfig(strategy="il2m", strategy_params={**FAST, "scores": scores}))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    first = learner.clone()
    old_exemplars = {c: learner.memory.features[c].copy() for c in (0, 1)}
    learner.learn({"g2": data["g2"]})
    s = learner.strategy

    def raw(net: HagilNet, lms: np.ndarray | None = None, feats: np.ndarray | None = None) -> torch.Tensor:
        x = torch.from_numpy(feats if feats is not None else learner.extractor(lms))
        with torch.no_grad():
            z = net.eval()(x)
        return z if scores == "logits" else torch.softmax(z, 1)

    r0 = raw(first.net, np.concatenate([data["g0"], data["g1"]]))
    for c in (0, 1):  # as learned in task 0, by the first model
        assert float(s.init_means[c]) == pytest.approx(float(r0[c * 20 : (c + 1) * 20, c].mean()), rel=1e-4)
    assert s.confidence[0] == pytest.approx(float(r0.max(1).values.mean()), rel=1e-4)
    r2 = raw(learner.net, data["g2"])
    assert float(s.init_means[2]) == pytest.approx(float(r2[:, 2].mean()), rel=1e-4)
    assert s.confidence[1] == pytest.approx(float(r2.max(1).values.mean()), rel=1e-4)
    for c in (0, 1):  # old classes now: over their exemplars, by the current model
        rc = raw(learner.net, feats=old_exemplars[c])
        assert float(s.current_means[c]) == pytest.approx(float(rc[:, c].mean()), rel=1e-4)
    assert s.class_task.tolist() == [0, 0, 1] and s.num_old == 2


def _fixed_net(logits: torch.Tensor) -> torch.nn.Module:
    class FixedNet(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return logits

    return FixedNet()


def _il2m(scores: str, init: list[float], current: list[float], confidence: list[float]):
    s = load_strategy("il2m", {"scores": scores})
    s.num_old = 2
    s.init_means = torch.tensor(init)
    s.current_means = torch.tensor(current)
    s.confidence = confidence
    s.class_task = torch.tensor([0, 0, 1])
    return s


def test_il2m_softmax_rectification_boosts_old_classes_only_when_a_new_one_wins():
    s = _il2m("softmax", [0.9, 0.9, 0.8], [0.3, 0.45], [0.9, 0.6])
    out = s.scores(_fixed_net(torch.log(torch.tensor([[0.3, 0.1, 0.6], [0.7, 0.1, 0.2]]))), torch.zeros(2, 1))
    # row 0: the new class wins -> old scores x (0.9/0.3)(0.6/0.9) = 2 and (0.9/0.45)(0.6/0.9) = 4/3
    expected0 = torch.tensor([0.6, 0.1333, 0.6])
    torch.testing.assert_close(out[0], expected0 / expected0.sum(), atol=1e-3, rtol=1e-3)
    torch.testing.assert_close(out[1], torch.tensor([0.7, 0.1, 0.2]), atol=1e-5, rtol=1e-5)


def test_il2m_logits_rectification_scales_raw_logits_as_facil_does():
    s = _il2m("logits", [4.0, 2.0, 3.0], [2.0, 4.0], [5.0, 2.5])
    logits = torch.tensor([[1.5, 1.0, 2.0], [3.0, 1.0, 2.0]])
    out = s.scores(_fixed_net(logits), torch.zeros(2, 1))
    # row 0: new class wins -> logit 0 x (4/2)(2.5/5) = 1, logit 1 x (2/4)(2.5/5) = 0.25: 1.5, 0.25, 2
    torch.testing.assert_close(out[0], torch.softmax(torch.tensor([1.5, 0.25, 2.0]), 0))
    torch.testing.assert_close(out[1], torch.softmax(logits[1], 0))  # an old class wins: untouched
    s = _il2m("logits", [4.0, 2.0, 3.0], [1.0, 4.0], [5.0, 2.5])  # factor 2 on class 0 now
    assert s.scores(_fixed_net(logits[:1]), torch.zeros(1, 1)).argmax(1).tolist() == [0]


# ----- Joint, exemplars, state -------------------------------------------------------------------
def test_joint_accumulates_every_sample_seen():
    data = synthetic_gestures(4, 10, seed=7)
    learner = IncrementalLearner(LearnerConfig(strategy="joint", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    reports = [learner.learn({f"g{c}": data[f"g{c}"]}) for c in (2, 3)]
    assert [r.samples for r in reports] == [30, 40]
    expected = learner.extractor(np.concatenate([data[f"g{c}"] for c in range(4)]))
    np.testing.assert_array_equal(learner.strategy.seen_x.numpy(), expected)
    assert learner.strategy.seen_y.tolist() == np.repeat(np.arange(4), 10).tolist()


def test_joint_from_scratch_reinitialises_and_trains_epochs_first():
    data = synthetic_gestures(3, 10, seed=7)
    for scratch in (False, True):
        learner = IncrementalLearner(
            LearnerConfig(strategy="joint", strategy_params={**FAST, "from_scratch": scratch})
        )
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        net_before = {k: v.clone() for k, v in learner.net.state_dict().items()}
        ctx = _task()
        ctx.net, ctx.task_index = learner.net, 1
        learner.strategy.before_task(ctx)
        same = all(torch.equal(v, learner.net.state_dict()[k]) for k, v in net_before.items())
        assert same is (not scratch)
        report = learner.learn({"g2": data["g2"]})
        assert report.epochs == (30 if scratch else 15)


def test_random_exemplar_selection_through_the_learner():
    data = synthetic_gestures(3, 20, seed=8)
    picks = {}
    for selection, seed in (("random", 0), ("random", 0), ("random", 1), ("herding", 0)):
        learner = IncrementalLearner(
            LearnerConfig(
                strategy="icarl",
                strategy_params=FAST,
                memory=MemoryConfig(per_class=4, selection=selection),
                seed=seed,
            )
        )
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        learner.learn({"g2": data["g2"]})
        lms = learner.memory.landmarks[2]
        rows = [int(np.flatnonzero((data["g2"] == lm).all(axis=(1, 2)))[0]) for lm in lms]
        assert len(rows) == 4 == len(set(rows))  # four distinct samples of class g2
        picks.setdefault((selection, seed), []).append(sorted(rows))
    assert picks[("random", 0)][0] == picks[("random", 0)][1]  # reproducible with the seed
    assert picks[("random", 0)][0] != picks[("random", 1)][0]
    assert picks[("random", 0)][0] != picks[("herding", 0)][0]


def test_save_and_load_keep_everything_that_defines_the_model(tmp_path):
    data = synthetic_gestures(3, 15, seed=9)
    learner = IncrementalLearner(LearnerConfig(strategy="il2m", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    learner.learn({"g2": data["g2"]})
    learner.save(tmp_path / "m.pt")
    back = IncrementalLearner.load(tmp_path / "m.pt")
    assert back.class_names == learner.class_names and back.tasks == learner.tasks
    assert back.reports == learner.reports and len(back.reports) == 2
    assert back.config == learner.config
    for c in learner.memory.classes:
        np.testing.assert_array_equal(back.memory.features[c], learner.memory.features[c])
    torch.testing.assert_close(back.strategy.init_means, learner.strategy.init_means)
    assert back.strategy.confidence == learner.strategy.confidence
    x = np.concatenate(list(data.values()))
    np.testing.assert_allclose(back.scores(x), learner.scores(x), atol=1e-6)


# ----- metrics -----------------------------------------------------------------------------------
def test_task_metrics_against_a_hand_counted_case():
    tasks = [[0, 1], [2], [3]]
    true = np.array([0, 0, 1, 1, 2, 2, 3, 3, 3, 3])
    pred = np.array([0, 1, 1, 3, 2, 0, 3, 3, 3, 2])
    m = task_metrics(true, pred, tasks)
    assert m.per_task == pytest.approx([50.0, 50.0, 75.0])  # 2/4, 1/2, 3/4
    assert m.average == pytest.approx(175 / 3)
    assert m.old == pytest.approx(50.0)  # 3 of the 6 samples of tasks 0 and 1
    assert m.new == pytest.approx(75.0)


def test_summarize_matrix_accuracy_and_forgetting_against_hand_computed_values():
    nan = float("nan")
    acc = np.array([[90.0, nan, nan], [70.0, 80.0, nan], [60.0, 85.0, 100.0]])
    s = summarize_matrix(acc)
    assert s["accuracy_per_task"] == pytest.approx([90.0, 75.0, 245 / 3])
    assert s["final_accuracy"] == pytest.approx(245 / 3)
    # forgetting of task 0: best 90 before the end, 60 now -> 30; task 1: best 80 -> 85 now -> -5
    assert s["final_forgetting"] == pytest.approx((30 - 5) / 2)
    assert summarize_matrix(np.array([[88.0]]))["final_forgetting"] == 0.0
