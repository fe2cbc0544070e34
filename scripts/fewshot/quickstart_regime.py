"""The README quick start's regime, measured: a, b, l and y taught from N photos of Massey persons 1
and 2 (the service's learner, as AddClass teaches a new model), tested on persons 3, 4 and 5.

Prints, per N in 5, 15, 50 (5 draws of the photos each): top-1, known hands accepted, accepted and
right, the same for the hands flipped left-right (the other hand), and the share of the other 32
letters' hands answered unknown. Writes docs/results/fewshot/quickstart_regime.json. hand-v1 (the
known-ness space) is its recipe pretrained without Massey, as ``hagil bench fewshot`` measures it: the
shipped weights saw these people.

    .venv/bin/python scripts/fewshot/quickstart_regime.py
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))  # hagil_tools, from a checkout without `pip install -e tools/`

from hagil_service.config import HagilSettings  # noqa: E402
from hagil_service.learning.features.canonical import mirror_image  # noqa: E402
from hagil_tools.bench.fewshot import embedding_for  # noqa: E402
from hagil_tools.bench.fewshot_methods import ServiceMethod  # noqa: E402
from hagil_tools.cli.bench_fewshot import CACHE, DATASETS_DIR  # noqa: E402

DATA = ROOT.parent / "shared" / "datasets" / "massey_asl_mediapipe" / "landmarks.npz"
OUT = ROOT / "docs" / "results" / "fewshot" / "quickstart_regime.json"
TEACHERS, TESTED, LETTERS, RUNS = (1, 2), (3, 4, 5), "ably", 5


def main() -> None:
    argparse.ArgumentParser(allow_abbrev=False, description=(__doc__ or "").splitlines()[0]).parse_args()
    with embedding_for("massey_asl_mediapipe", "held-out", DATASETS_DIR, CACHE) as embedding:
        print(f"hand-v1: {embedding['hand-v1']}", flush=True)
        measure()


def measure() -> None:
    with np.load(DATA, allow_pickle=False) as d:
        lm, y, subj = d["landmarks"].astype(np.float32), d["labels"], d["subjects"]
        names = [str(n) for n in d["class_names"]]
    vocab = [names.index(c) for c in LETTERS]  # in the order AddClass learns them
    method = ServiceMethod("hagil", HagilSettings())
    tested = np.isin(subj, TESTED)
    known, unknown = tested & np.isin(y, vocab), tested & ~np.isin(y, vocab)
    truth = np.array([vocab.index(c) for c in y[known]])
    out: dict[int, dict[str, float]] = {}
    for shots in (5, 15, 50):
        figures = []
        for run in range(RUNS):
            rng = np.random.default_rng(run)
            samples, tags = {}, {}
            for c in vocab:
                pick = rng.choice(np.flatnonzero((y == c) & np.isin(subj, TEACHERS)), shots, replace=False)
                samples[names[c]], tags[names[c]] = lm[pick], subj[pick].astype(str)
            taught = method.teach(samples, tags)
            label, k = taught.predict(lm[known])
            label_m, k_m = taught.predict(mirror_image(lm[known]))
            _, k_u = taught.predict(lm[unknown])
            t = taught.threshold
            figures.append({
                "top1": (label == truth).mean(), "accepted": (k >= t).mean(),
                "accepted_and_right": ((label == truth) & (k >= t)).mean(),
                "mirrored_top1": (label_m == truth).mean(), "mirrored_accepted": (k_m >= t).mean(),
                "unknown_rejected": (k_u < t).mean(),
            })  # fmt: skip
        out[shots] = {key: round(100 * float(np.mean([f[key] for f in figures])), 1) for key in figures[0]}
        words = ", ".join(f"{k} {v}%" for k, v in out[shots].items())
        print(f"{shots:>3} photos per letter: {words}", flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"letters": LETTERS, "teachers": TEACHERS, "tested": TESTED, "runs": RUNS,
                               "figures": out}, indent=1) + "\n")  # fmt: skip


if __name__ == "__main__":
    main()
