"""Can ncm read the camera's roll without losing rotated hands? ncm's roll prior, measured (issue 21).

ASL letters such as h/u, g/q, k/p are nearly one shape turned, so a rotation-invariant classifier
confuses them and ncm-raw, which reads the roll, keeps 1-2 points of top-1 (and some AUROC) over
ncm on hand-v1. This tries the roll as a soft prior: each class keeps the mean direction of its
photos' palm axis (after the mirror by chirality), and a hand's cosine to a class loses
``lam * max(0, cos(tau) - cos(d))``, ``d`` the angle between the two axes: the rule
plugins/hagil_strategies/ncm.py applies with ``roll_weight`` and ``roll_tolerance``. Within ``tau``
the score is rotation-invariant, so a camera that rolls by less costs nothing; beyond it, shapes
that differ only by a turn come apart.

Massey, one person teaching, tested on the other four, plain and rotated within +-45 degrees,
hand-v1 pretrained without Massey (as the bench measures); 10 draws a cell. Prints top-1 and AUROC
for ncm on hand-v1 with and without the prior, and for ncm-raw (cosine on the raw 670 features).

    .venv/bin/python scripts/fewshot/orientation_prior.py      # about 10 seconds
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from hagil_service.learning.data import load_dataset  # noqa: E402
from hagil_service.learning.features import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec  # noqa: E402
from hagil_service.learning.features.canonical import PALM_BASE, WRIST, rotate_about_wrist  # noqa: E402
from hagil_service.learning.openset.scores import auroc, prior_space  # noqa: E402
from hagil_tools.bench.fewshot import embedding_for  # noqa: E402
from hagil_tools.bench.fewshot_methods import holdout_rows  # noqa: E402
from hagil_tools.cli.bench_fewshot import CACHE, DATASETS_DIR  # noqa: E402

SETTINGS = ((0.0, 45), (0.5, 45), (0.8, 45), (1.2, 45), (0.8, 35))  # (lam, tau in degrees)
RUNS = 10


def roll(lm: np.ndarray) -> np.ndarray:
    """The palm axis's angle of each hand after the mirror by chirality (features.canonical)."""
    base = (lm - lm[:, WRIST : WRIST + 1])[:, list(PALM_BASE)]
    i, p = base[:, 0], base[:, 3]
    sign = np.where(i[:, 0] * p[:, 1] - i[:, 1] * p[:, 0] < 0, -1.0, 1.0)
    v = base.sum(axis=1)
    return np.arctan2(v[:, 1], v[:, 0] * sign)


def unit(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def wrap(d: np.ndarray) -> np.ndarray:
    return (d + np.pi) % (2 * np.pi) - np.pi


def main() -> None:
    m = load_dataset(DATASETS_DIR / "massey_asl_mediapipe")
    lm, y, s = m.landmarks.astype(np.float32)[:, :, :2], m.labels, m.subjects
    turned = rotate_about_wrist(lm, np.random.default_rng(9).uniform(-45, 45, len(lm)))
    raw = FeatureExtractor(FeatureSpec.parse(DEFAULT_FEATURES, 2, "none", "none"))
    with embedding_for("massey_asl_mediapipe", "held-out", DATASETS_DIR, CACHE):
        space = prior_space("hand-v1")
        copies = {
            "plain": (space.embed(lm), roll(lm), unit(raw(lm))),
            "rotated": (space.embed(turned), roll(turned), None),
        }
    z_plain, angle_plain, raw_plain = copies["plain"]
    for lam, tau_deg in SETTINGS:
        tau = np.deg2rad(tau_deg)
        for shots in (1, 5):
            for vocab in (2, 5, 10, 36):
                figs: dict[str, list[float]] = {}
                for run in range(RUNS):
                    rng = np.random.default_rng(1000 + 100 * vocab + 10 * shots + run)
                    teacher = int(rng.integers(1, 6))
                    classes = np.sort(rng.choice(36, vocab, replace=False))
                    idx = [
                        rng.choice(np.flatnonzero((y == c) & (s == teacher)), shots, replace=False)
                        for c in classes
                    ]
                    if shots > 1:  # AddClass's hold-out, as the bench teaches
                        rows, _ = holdout_rows({str(i): np.arange(shots) for i in range(vocab)}, 0.2)
                        idx = [idx[i][rows[str(i)]] for i in range(vocab)]
                    means = unit(np.stack([z_plain[i].mean(axis=0) for i in idx]))
                    rolls = np.array(
                        [
                            np.arctan2(np.sin(angle_plain[i]).mean(), np.cos(angle_plain[i]).mean())
                            for i in idx
                        ]
                    )
                    test = np.flatnonzero(s != teacher)
                    known = np.isin(y[test], classes)
                    truth = np.searchsorted(classes, y[test][known])
                    for name, (z, angle, r) in copies.items():
                        off = np.abs(wrap(angle[test][:, None] - rolls[None, :]))
                        score = z[test] @ means.T - lam * np.maximum(0.0, np.cos(tau) - np.cos(off))
                        figs.setdefault(f"{name} top-1", []).append(
                            100 * float((score[known].argmax(1) == truth).mean())
                        )
                        if vocab < 36:
                            k = score.max(axis=1)
                            figs.setdefault(f"{name} AUROC", []).append(auroc(k[known], k[~known]))
                        if lam == 0.0 and r is not None:
                            rm = unit(np.stack([raw_plain[i].mean(axis=0) for i in idx]))
                            c = r[test] @ rm.T
                            figs.setdefault("ncm-raw top-1", []).append(
                                100 * float((c[known].argmax(1) == truth).mean())
                            )
                            if vocab < 36:
                                figs.setdefault("ncm-raw AUROC", []).append(
                                    auroc(c.max(1)[known], c.max(1)[~known])
                                )
                shown = ", ".join(f"{k} {np.mean(v):.3g}" for k, v in figs.items())
                print(f"lam {lam} tau {tau_deg:2d}, {shots} photo(s), {vocab:2d} classes: {shown}")


if __name__ == "__main__":
    main()
