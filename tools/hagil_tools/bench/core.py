"""Core benchmark: feature and prediction latency, and the cost of learning one new class.

The learning figure follows the paper's timing experiment: a model knows 25 classes of
`borisgraudt_asl_letters`; time how long iCaRL takes to learn the 26th (15 epochs, 5 exemplars
per class) against Joint on the same step and a plain PyTorch loop over the same data, in one run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from hagil_service.learning.data import load_dataset
from hagil_service.learning.features import FeatureExtractor, FeatureSpec
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.nn import HagilNet
from hagil_tools.bench.timer import median_us

DEFAULT_DATASET = Path(__file__).resolve().parents[3].parent / "shared/datasets/borisgraudt_asl_letters"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", type=Path, default=DEFAULT_DATASET)
    p.add_argument("--repeats", type=int, default=3, help="repeats of the learn-one-class step")
    p.add_argument("--old-classes", type=int, default=25)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest for this MLP)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument(
        "--embedding", default="hand-v1", help="also time this pretrained embedding (frozen); '' to skip"
    )


def plain_torch_loop(x: torch.Tensor, y: torch.Tensor, net: HagilNet, epochs: int, batch: int) -> float:
    """The reference a user would write by hand: Adam, CE, shuffled mini-batches."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    start = time.perf_counter()
    net.train()
    for _ in range(epochs):
        perm = torch.randperm(len(x))
        for s in range(0, len(x), batch):
            idx = perm[s : s + batch]
            loss = F.cross_entropy(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return time.perf_counter() - start


def run(args: argparse.Namespace) -> int:
    from hagil_tools.cli.bench import emit

    torch.set_num_threads(args.threads)
    data = load_dataset(args.dataset)
    rng = np.random.default_rng(0)
    res: dict[str, object] = {"dataset": data.name, "torch_threads": args.threads}

    ext = FeatureExtractor(FeatureSpec())
    one = data.landmarks[0]
    batch = data.landmarks[rng.choice(len(data), 1024)]
    res["features_one_hand_us"] = median_us(lambda: ext(one), 3000)
    res["features_batch1024_ms"] = median_us(lambda: ext(batch), 200) / 1000

    classes = rng.permutation(len(data.class_names))[: args.old_classes + 1]
    old, new = classes[:-1], classes[-1:]
    common = {"epochs_first": 5, "epochs_incremental": 15}
    icarl_t, joint_t, plain_t = [], [], []
    for rep in range(args.repeats):
        learners = {}
        for strategy in ("icarl", "joint"):
            learner = IncrementalLearner(LearnerConfig(strategy=strategy, strategy_params=common, seed=rep))
            learner.learn(data.by_class(old))
            learners[strategy] = learner
        t = time.perf_counter()
        learners["icarl"].learn(data.by_class(new))
        icarl_t.append(time.perf_counter() - t)
        t = time.perf_counter()
        learners["joint"].learn(data.by_class(new))
        joint_t.append(time.perf_counter() - t)
        mask = np.isin(data.labels, classes)
        x = torch.from_numpy(ext(data.landmarks[mask]))
        y = torch.from_numpy(np.searchsorted(np.sort(classes), data.labels[mask]))
        net = HagilNet(x.shape[1], len(classes))
        plain_t.append(plain_torch_loop(x, y, net, 15, 64))
        if rep == 0:
            res["new_class_samples"] = int((data.labels == new[0]).sum())
            res["joint_samples"] = int(mask.sum())
    icarl_learner = learners["icarl"]
    res["learn_new_class_icarl_s"] = float(np.median(icarl_t))
    res["learn_new_class_joint_s"] = float(np.median(joint_t))
    res["plain_torch_loop_joint_s"] = float(np.median(plain_t))
    res["joint_over_icarl_ratio"] = float(np.median(np.array(joint_t) / np.array(icarl_t)))
    res["joint_over_plain_loop_ratio"] = float(np.median(np.array(joint_t) / np.array(plain_t)))

    hand = data.landmarks[data.labels == new[0]][0]
    res["predict_one_hand_icarl_us"] = median_us(lambda: icarl_learner.predict(hand), 2000)
    res["predict_batch1024_icarl_ms"] = median_us(lambda: icarl_learner.predict(batch), 100) / 1000
    if args.embedding:
        from hagil_tools.bench.embedding_cost import embedding_figures

        emb_res = embedding_figures(args.embedding, data, old, new, args.repeats, common)
        emb_times = emb_res.pop("learn_times")
        res.update(emb_res)
        res["learn_new_class_frozen_embedding_over_icarl"] = float(
            np.median(emb_times) / np.median(icarl_t)  # type: ignore[call-overload]
        )
    emit(res, args.json)
    return 0
