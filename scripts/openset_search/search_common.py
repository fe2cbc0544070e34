"""What the open-set search scripts share: the standardised score, the thresholds below the
held-out median, and the figures each script prints for a known-ness score.

Imported by the scripts beside it (run from the repository root: the script's folder is on the path).
"""

import numpy as np

from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset import auroc, fpr_at_tpr
from hagil_tools.cli import bench_openset as B
from hagil_tools.experiments.protocol import SplitConfig, make_split, make_tasks


def load_split(ds=None):
    """The data set ``ds`` (None: Massey) and its split: Massey with people 3 and 4 held out,
    another data set by frame blocks."""
    data = load_dataset(ds or B.DEFAULT_DATASET)
    split = make_split(
        data,
        SplitConfig(kind="subjects", test_subjects=[3, 4]) if not ds else SplitConfig(kind="frame-blocks"),
        0,
    )
    return data, split


def half_known(n, run):
    """Run ``run``'s generator, its random half of the ``n`` classes (at least two) and their
    tasks: two classes, then one per task."""
    rng = np.random.default_rng(run)
    known = sorted(rng.permutation(n)[: max(2, round(n * 0.5))].tolist())
    tasks = [[known[i] for i in t] for t in make_tasks(len(known), 2, 1, rng)]
    return rng, known, tasks


def teach_half(split, class_names, run, prepare=None):
    """Run ``run``: a random half of the classes known (``half_known``), taught task by task to
    iCaRL from the training people's samples less a held-out share (``prepare(learner)`` may swap
    its strategy first). The learner, the known classes, the held-out samples of each, and which
    test rows are of a known class."""
    rng, known, tasks = half_known(len(class_names), run)
    train, held = B._held_out(split.train, known, rng)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", seed=run))
    if prepare is not None:
        prepare(learner)
    for t in tasks:
        learner.learn({class_names[c]: train[c] for c in t})
    return learner, known, held, np.isin(split.test.labels, known)


def zs(s, ref):
    """``s`` standardised by the known held-out scores ``ref``: 0 at their median, -1 at their 5 %."""
    return (s - np.median(ref)) / (np.median(ref) - np.quantile(ref, 0.05) + 1e-9)


def spread_below_median(h, k):
    """The threshold ``k`` spreads (median - 5 % quantile) below the median of held-out scores ``h``."""
    return np.median(h) - k * (np.median(h) - np.quantile(h, 0.05))


def figures(s, isk, thresholds):
    """AUROC and FPR at 95 % TPR of scores ``s`` (``isk``: the known rows), then for each threshold
    the share of known hands accepted and of unknown ones rejected."""
    out = [auroc(s[isk], s[~isk]), fpr_at_tpr(s[isk], s[~isk])]
    for t in thresholds:
        out += [(s[isk] >= t).mean(), (s[~isk] < t).mean()]
    return tuple(out)
