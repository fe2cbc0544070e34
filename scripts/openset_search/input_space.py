"""Open-set search 1: known-ness in the 670-d input feature space vs penultimate features.

Massey, people 3 and 4 held out, half the classes known, 5 runs.

Run from the repository root: .venv/bin/python scripts/openset_search/input_space.py
Figures: docs/RESULTS.md, section 10 ("What else was tried").
"""

import sys

import numpy as np
import torch
from search_common import figures, spread_below_median, zs

from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset import fit_score, knownness
from hagil_service.learning.strategies.base import mlp_np
from hagil_tools.cli import bench_openset as B
from hagil_tools.experiments.protocol import SplitConfig, make_split, make_tasks

torch.set_num_threads(1)
data = load_dataset(B.DEFAULT_DATASET)
split = make_split(data, SplitConfig(kind="subjects", test_subjects=[3, 4]), 0)


res = {}
RUNS = int(sys.argv[1]) if len(sys.argv) > 1 else 5
for run in range(5):
    rng = np.random.default_rng(run)
    n_cls = len(data.class_names)
    known = sorted(rng.permutation(n_cls)[:18].tolist())
    tasks = [[known[i] for i in t] for t in make_tasks(len(known), 2, 1, rng)]
    train, held = B._held_out(split.train, known, rng)
    L = IncrementalLearner(LearnerConfig(strategy="icarl", seed=run))
    for t in tasks:
        L.learn({data.class_names[c]: train[c] for c in t})
    test = split.test
    isk = np.isin(test.labels, known)
    ext = L.extractor
    body, head = L.net.numpy_layers()
    xt = ext(test.landmarks)
    f = mlp_np(xt, body)
    z = f @ head[0] + head[1]
    mx, my = L.memory.arrays()
    fe = mlp_np(mx, body)
    # held-out
    hx = np.concatenate([held[c] for c in known])
    hy = np.concatenate([[i] * len(held[c]) for i, c in enumerate(known)])
    hxf = ext(hx)
    hf = mlp_np(hxf, body)
    hz = hf @ head[0] + head[1]
    # all training input features with label indices (order of class_names in learner)
    name2i = {n: i for i, n in enumerate(L.class_names)}
    ax = np.concatenate([ext(train[c]) for c in known])
    ay = np.concatenate([[name2i[data.class_names[c]]] * len(train[c]) for c in known])
    S = {}

    def add(name, kind, feats, labels, tf, hfx, S=S, z=z, hz=hz, **kw):  # noqa: N803
        st = fit_score(kind, feats, labels, **kw)
        S[name] = (knownness(kind, st, tf, z), knownness(kind, st, hfx, hz))

    add("maha_pen_ex", "mahalanobis", fe, my, f, hf)
    add("msp", "msp", fe, my, f, hf)
    for sh in (0.1, 0.5):
        add(f"maha_in_all_s{sh}", "mahalanobis", ax, ay, xt, hxf, shrinkage=sh)
    add("maha_in_ex", "mahalanobis", mx, my, xt, hxf)
    add("cos_in_all", "cosine", ax, ay, xt, hxf)
    add("knn_in_all1", "knn", ax, ay, xt, hxf, k=1)
    add("knn_in_all5", "knn", ax, ay, xt, hxf, k=5)
    fa = mlp_np(ax, body)
    add("maha_pen_all", "mahalanobis", fa, ay, f, hf)
    add("knn_pen_all", "knn", fa, ay, f, hf, k=3)
    for a, b in [
        ("maha_pen_ex", "maha_in_all_s0.1"),
        ("maha_pen_ex", "maha_in_all_s0.5"),
        ("maha_pen_ex", "cos_in_all"),
        ("maha_pen_all", "maha_in_all_s0.1"),
    ]:
        S[a + "+" + b] = (
            zs(S[a][0], S[a][1]) + zs(S[b][0], S[b][1]),
            zs(S[a][1], S[a][1]) + zs(S[b][1], S[b][1]),
        )
    for k, (s, h) in S.items():
        thr = spread_below_median(h, 2)
        thr1 = np.quantile(h, 0.05)
        res.setdefault(k, []).append(figures(s, isk, (thr, thr1)))
    print("run", run, flush=True)
print(f"{'score':40s} auroc  fpr95  acc2  rej2  acc1  rej1")
for k, v in res.items():
    a = np.array(v).mean(0)
    print(f"{k:40s} " + "  ".join(f"{x:.3f}" for x in a))
