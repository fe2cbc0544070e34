"""Rotation handled by the canonical pose, by augmentation, or not at all: the service's learner taught
5 photos of each of Massey's 36 letters by one person (3 runs, persons 1-3), tested on the other four,
plain and rotated by a random angle within +-45 degrees about the wrist (docs/RESULTS.md section 15).

    .venv/bin/python scripts/fewshot/augmentation_vs_canonical.py [COPIES]   # default 8 rotated copies
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))  # hagil_tools, from a checkout without `pip install -e tools/`

from hagil_service.config import HagilSettings  # noqa: E402
from hagil_service.learning.features.canonical import rotate_about_wrist  # noqa: E402
from hagil_tools.bench.fewshot_methods import ServiceMethod  # noqa: E402

DATA = ROOT.parent / "shared" / "datasets" / "massey_asl_mediapipe" / "landmarks.npz"
SHOTS, RUNS = 5, 3


def main() -> None:
    p = argparse.ArgumentParser(allow_abbrev=False, description=(__doc__ or "").splitlines()[0])
    p.add_argument("copies", nargs="?", type=int, default=8, help="rotated copies of each photo (default 8)")
    copies = p.parse_args().copies
    with np.load(DATA, allow_pickle=False) as d:
        lm, y, subj = d["landmarks"].astype(np.float32), d["labels"], d["subjects"]
        names = [str(n) for n in d["class_names"]]
    designs = (("canonical pose", "all", 0), ("no rotation handling", "mirror+scale", 0),
               (f"{copies} rotated copies", "mirror+scale", copies))  # fmt: skip
    for label, invariance, k in designs:
        method = ServiceMethod("hagil", HagilSettings(models={"bench": {"feature_invariance": invariance}}))
        plain, rotated = [], []
        for run in range(RUNS):
            rng = np.random.default_rng(run)
            teacher = sorted(set(subj.tolist()))[run]
            samples, tags = {}, {}
            for c in range(len(names)):
                pick = rng.choice(np.flatnonzero((y == c) & (subj == teacher)), SHOTS, replace=False)
                base = lm[pick]
                turned = [rotate_about_wrist(base, rng.uniform(-45, 45, len(base))) for _ in range(k)]
                samples[names[c]] = np.concatenate([base, *turned])
                tags[names[c]] = np.concatenate([subj[pick]] * (k + 1)).astype(str)
            taught = method.teach(samples, tags)
            test = subj != teacher
            hands, truth = lm[test], y[test]
            plain.append((taught.predict(hands)[0] == truth).mean())
            turned_test = rotate_about_wrist(hands, rng.uniform(-45, 45, len(hands)))
            rotated.append((taught.predict(turned_test)[0] == truth).mean())
        print(f"{label:24s} top-1 plain {100 * np.mean(plain):.1f} %, rotated {100 * np.mean(rotated):.1f} %")


if __name__ == "__main__":
    main()
