"""Open-set search 4: how the calibrated threshold transfers to a new person, per person (Massey people
1, 2, 5: train on two, test the third; 3 and 4 stay unseen), for several calibration spreads.

Run from the repository root: .venv/bin/python scripts/openset_search/calibration_by_person.py
"""

import collections

import numpy as np
import torch

from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_tools.cli import bench_openset as B
from hagil_tools.experiments.protocol import SplitConfig, make_split, make_tasks

torch.set_num_threads(1)
data = load_dataset(B.DEFAULT_DATASET)
cn = data.class_names
keep = np.isin(data.subjects, [1, 2, 5])
SP = [1, 1.25, 1.5, 1.75, 2, 2.5]
for test_s in (1, 2, 5):
    split = make_split(data, SplitConfig(kind="subjects", test_subjects=[test_s]), 0)
    # drop 3,4 from train and test
    tr = split.train
    te = split.test
    m = np.isin(tr.subjects, [1, 2, 5])
    R = collections.defaultdict(list)
    for run in range(4):
        rng = np.random.default_rng(100 + run)
        known = sorted(rng.permutation(36)[:18].tolist())
        tasks = [[known[i] for i in t] for t in make_tasks(18, 2, 1, rng)]
        sub = type(tr)(**{**tr.__dict__}) if False else None
        lm = tr.landmarks[m]
        lb = tr.labels[m]

        class D:
            pass

        d = D()
        d.landmarks = lm
        d.labels = lb
        train, held = B._held_out(d, known, rng)
        L = IncrementalLearner(LearnerConfig(strategy="icarl", seed=run))
        for t in tasks:
            L.learn({cn[c]: train[c] for c in t})
        h = L.knownness(np.concatenate([held[c] for c in known]))
        s = L.knownness(te.landmarks)
        isk = np.isin(te.labels, known)
        med = np.median(h)
        q = np.quantile(h, 0.05)
        for sp in SP:
            thr = med - sp * (med - q)
            R[sp].append(((s[isk] >= thr).mean(), (s[~isk] < thr).mean()))
    print(
        "test subject",
        test_s,
        " ".join(
            f"s{sp}: {np.mean([a for a, _ in v]):.3f}/{np.mean([b for _, b in v]):.3f}" for sp, v in R.items()
        ),
        flush=True,
    )
