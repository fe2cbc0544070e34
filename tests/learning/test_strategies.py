import sys
import textwrap

import numpy as np
import pytest
import torch

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.strategies import available_strategies, load_strategy

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 30, "epochs_incremental": 15}


def test_builtin_strategies_are_entry_points():
    assert {"icarl", "il2m", "lwf", "joint", "finetune"} <= set(available_strategies())


def test_params_are_typed_and_validated():
    s = load_strategy("icarl", {"epochs_incremental": "7", "distillation": "false", "kd_weight": "0.5"})
    assert s.params.epochs_incremental == 7 and s.params.distillation is False and s.params.kd_weight == 0.5
    with pytest.raises(InvalidInputError, match="kd_wieght"):
        load_strategy("icarl", {"kd_wieght": "1"})
    with pytest.raises(InvalidInputError, match="epochs_first"):
        load_strategy("joint", {"epochs_first": "-3"})
    with pytest.raises(NotFoundError, match="unknown strategy 'nope'.*icarl"):
        load_strategy("nope")


def test_third_party_strategy_registers_without_touching_this_repo(tmp_path, monkeypatch):
    pkg = tmp_path / "thirdparty_strategy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        textwrap.dedent(
            '''
            from pydantic import Field
            from hagil_service.learning.strategies import Strategy, StrategyParams

            class NearestParams(StrategyParams):
                label_smoothing: float = Field(0.1, description="test-only parameter")

            class Smoothed(Strategy):
                """Cross-entropy with label smoothing: a plugin from another distribution."""
                name = "smoothed"
                Params = NearestParams

                def loss(self, ctx, idx, xb, yb, logits):
                    import torch.nn.functional as F
                    return F.cross_entropy(logits, yb, label_smoothing=self.params.label_smoothing)
            '''
        )
    )
    dist = tmp_path / "thirdparty_strategy-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-strategy\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[hagil.strategies]\nsmoothed = thirdparty_strategy:Smoothed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "smoothed" in available_strategies()
    data = synthetic_gestures(3, 20, seed=5)
    learner = IncrementalLearner(
        LearnerConfig(strategy="smoothed", strategy_params={"label_smoothing": "0.2"})
    )
    assert learner.strategy.params.label_smoothing == 0.2
    learner.learn({k: data[k] for k in ("g0", "g1")})
    learner.learn({"g2": data["g2"]})
    pred = learner.predict(np.concatenate(list(data.values())))
    truth = np.repeat(["g0", "g1", "g2"], 20)
    assert (np.array(pred.names) == truth).mean() > 0.9
    assert "thirdparty_strategy" in sys.modules


@pytest.mark.parametrize("strategy", ["icarl", "il2m", "joint"])
def test_rehearsal_strategies_remember_old_classes(strategy):
    data = synthetic_gestures(6, 30, seed=1)
    learner = IncrementalLearner(LearnerConfig(strategy=strategy, strategy_params=FAST, seed=0))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    for c in range(2, 6):
        learner.learn({f"g{c}": data[f"g{c}"]})
    old = np.concatenate([data["g0"], data["g1"]])
    acc_old = (np.array(learner.predict(old).names) == np.repeat(["g0", "g1"], 30)).mean()
    assert acc_old > 0.9, acc_old


def test_finetune_forgets_which_is_why_rehearsal_exists():
    data = synthetic_gestures(5, 30, seed=2)
    learner = IncrementalLearner(LearnerConfig(strategy="finetune", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    for c in range(2, 5):
        learner.learn({f"g{c}": data[f"g{c}"]})
    pred = learner.predict(np.concatenate([data["g0"], data["g1"]])).names
    acc_old = (np.array(pred) == np.repeat(["g0", "g1"], 30)).mean()
    assert acc_old < 0.2, acc_old  # old classes are overwritten by the newest ones


def test_icarl_ablation_switches_change_the_classifier():
    data = synthetic_gestures(3, 20, seed=4)
    nem = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    head = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params={**FAST, "nem": "false"}))
    for learner in (nem, head):
        learner.learn({"g0": data["g0"], "g1": data["g1"]})
        learner.learn({"g2": data["g2"]})
    x = torch.from_numpy(head.extractor(data["g2"]))
    with torch.no_grad():
        torch.testing.assert_close(
            torch.from_numpy(head.scores(data["g2"])), torch.softmax(head.net(x), 1), atol=1e-6, rtol=1e-5
        )
    # the NEM learner ranks by class means, not by its head (learning/test_learning_core.py pins the means)
    x_nem = torch.from_numpy(nem.extractor(data["g2"]))
    with torch.no_grad():
        head_scores = torch.softmax(nem.net(x_nem), 1).numpy()
    assert not np.allclose(nem.scores(data["g2"]), head_scores, atol=1e-3)


def test_entry_points_are_read_once_per_sys_path(tmp_path, monkeypatch):
    from hagil_service.common.plugins import group_entry_points

    first = group_entry_points("hagil.strategies")
    assert group_entry_points("hagil.strategies") is first  # no second scan of the distributions
    assert {"icarl", "il2m", "lwf", "joint", "finetune"} <= {ep.name for ep in first}
    monkeypatch.syspath_prepend(str(tmp_path))  # a new path may hold new distributions
    assert group_entry_points("hagil.strategies") is not first
