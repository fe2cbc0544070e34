"""Few-shot evaluation of the embedding without leakage:
``python -m hagil_service.learning.embedding.evaluate --protocol lco --json out.json``.

- ``lco`` (leave classes out): Massey's 36 classes in 3 folds of 12; each fold's embedding is
  pretrained on all three data sets without the fold's shapes (``corpus.shapes_of``), then the
  fold's classes are taught from one person and tested on the other four.
- ``cross-<set>``: pretrain on the other two data sets, teach this one (Massey: one person, test the
  others; borisgraudt and kazuhito00, one recorder each: teach from the first half of each class's
  frames, test on the last fifth, a block split).

Runs: 5, each its own teaching person (among those with enough photos for the shots) and sample.
Each test set is also mirrored, rotated within +-45 degrees about the wrist and scaled 0.5-2x.
AUROC of known-ness: at 5 shots, two thirds of the classes taught, the rest unknown (a hand of an
untaught class with the shape of a taught one, 0/o 2/v 6/w, counts as known).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hagil_service.learning.data import load_dataset
from hagil_service.learning.embedding.base import Embedding
from hagil_service.learning.embedding.corpus import DATASETS, DEFAULT_ROOT, SAME_SHAPE
from hagil_service.learning.embedding.methods import METHODS, NEEDS_EMBEDDING
from hagil_service.learning.embedding.registry import register_embedding
from hagil_service.learning.embedding.train import TrainConfig, code_sha256, train
from hagil_service.learning.features.canonical import mirror_image, rotate_about_wrist, scale_about_wrist
from hagil_service.learning.openset.scores import auroc

SHOTS = (1, 3, 5, 10, 20)
FOLDS = 3
AUROC_SHOTS = 5


def variants(lm: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = len(lm)
    return {
        "plain": lm,
        "mirrored": mirror_image(lm),
        "rotated": rotate_about_wrist(lm, rng.uniform(-45, 45, n)),
        "scaled": scale_about_wrist(lm, rng.uniform(0.5, 2.0, n)),
    }


def pretrained(cfg: TrainConfig, root: Path, cache: Path, name: str) -> Embedding:
    """The embedding of ``cfg``, from ``cache`` when this code already trained it."""
    key = hashlib.sha256((json.dumps(repr(cfg)) + code_sha256()).encode()).hexdigest()[:16]
    path = cache / f"{name}-{key}.npz"
    if path.exists():
        emb = Embedding.load(path, name)
    else:
        cache.mkdir(parents=True, exist_ok=True)
        emb = train(cfg, root, name)
        emb.save(path)
    register_embedding(emb)
    return emb


def pretrained_without(dataset: str, root: Path, cache: Path, name: str) -> tuple[Embedding, tuple[str, ...]]:
    """hand-v1's recipe pretrained on every shipped data set but ``dataset`` (registered as ``name``),
    and the sets it was pretrained on: the embedding of people it never saw."""
    others = tuple(d for d in DATASETS if d != dataset)
    return pretrained(TrainConfig(datasets=others), root, cache, name), others


def splits(protocol: str, root: Path, seed: int) -> list[dict]:
    """Per fold: classes, the pretraining data sets and exclusions, and the teach/test pools."""
    if protocol == "lco" or protocol == "cross-massey":
        d = load_dataset(root / "massey_asl_mediapipe")
        perm = np.random.default_rng(seed).permutation(len(d.class_names))
        folds = np.array_split(perm, FOLDS) if protocol == "lco" else [perm]
        out = []
        for f, classes in enumerate(folds):
            names = [d.class_names[c] for c in classes]
            pre: tuple[str, ...] = DATASETS if protocol == "lco" else DATASETS[1:]
            out.append(
                {
                    "fold": f,
                    "data": d,
                    "classes": list(classes),
                    "names": names,
                    "datasets": pre,
                    "exclude": tuple(names) if protocol == "lco" else (),
                    "by": "person",
                }
            )
        return out
    ds = {"cross-boris": "borisgraudt_asl_letters", "cross-kazuhito": "kazuhito00_keypoints"}[protocol]
    d = load_dataset(root / ds)
    perm = np.random.default_rng(seed).permutation(len(d.class_names))
    pre = tuple(x for x in DATASETS if x != ds)
    names = [d.class_names[c] for c in perm]
    return [
        {
            "fold": 0,
            "data": d,
            "classes": list(perm),
            "names": names,
            "datasets": pre,
            "exclude": (),
            "by": "block",
        }
    ]


def pools(split: dict, run: int, shots: int) -> tuple[dict[int, np.ndarray], np.ndarray, np.ndarray, str]:
    """({class: teaching pool}, test landmarks, test classes, who taught) for one run."""
    d, classes = split["data"], split["classes"]
    lm = d.landmarks[:, :, :2]
    if split["by"] == "person":
        people = sorted(set(d.subjects.tolist()))
        ok = [p for p in people if all(((d.labels == c) & (d.subjects == p)).sum() >= shots for c in classes)]
        teacher = ok[run % len(ok)]
        teach = {c: lm[(d.labels == c) & (d.subjects == teacher)] for c in classes}
        test = np.isin(d.labels, classes) & (d.subjects != teacher)
        return teach, lm[test], d.labels[test], f"person {teacher}"
    teach, test_rows = {}, []
    order = d.extra.get("frame_index", np.arange(len(d)))
    for c in classes:
        rows = np.flatnonzero(d.labels == c)
        rows = rows[np.argsort(order[rows], kind="stable")]
        teach[c] = lm[rows[: len(rows) // 2]]
        test_rows.append(rows[len(rows) * 4 // 5 :])
    t = np.concatenate(test_rows)
    return teach, lm[t], d.labels[t], "first half of frames"


def same_shape(a: str, b: str) -> bool:
    a, b = a.lower(), b.lower()
    return SAME_SHAPE.get(a, a) == SAME_SHAPE.get(b, b)


def run_protocol(
    protocol: str, methods: list[str], root: Path, cache: Path, runs: int, seed: int, cfg: TrainConfig
) -> list[dict]:
    rows = []
    for split in splits(protocol, root, seed):
        emb = None
        if set(methods) & NEEDS_EMBEDDING:
            pc = replace(cfg, datasets=tuple(split["datasets"]), exclude_classes=split["exclude"], seed=seed)
            emb = pretrained(pc, root, cache, f"{protocol}-fold{split['fold']}-{cfg.loss}")
        d, classes = split["data"], split["classes"]
        for shots in SHOTS:
            for run in range(runs):
                rng = np.random.default_rng([seed, split["fold"], shots, run])
                teach, test_lm, test_y, who = pools(split, run, shots)
                if min(len(v) for v in teach.values()) < shots:
                    continue
                sup = {c: v[rng.choice(len(v), shots, replace=False)] for c, v in teach.items()}
                tests = variants(test_lm, rng)
                for m in methods:
                    rows.append(_cell(m, protocol, split, emb, sup, tests, test_y, shots, run, who, seed))
                if shots == AUROC_SHOTS:
                    k = len(classes) * 2 // 3
                    known, unknown = classes[:k], classes[k:]
                    sub = {c: sup[c] for c in known}
                    names = d.class_names
                    is_known = np.array([any(same_shape(names[y], names[c]) for c in known) for y in test_y])
                    for m in methods:
                        fitted = _fit(m, sub, emb, seed * 1000 + run)
                        kn = fitted.knownness(test_lm)
                        rows.append(
                            {
                                "protocol": protocol,
                                "fold": split["fold"],
                                "method": m,
                                "shots": shots,
                                "run": run,
                                "auroc": auroc(kn[is_known], kn[~is_known]),
                                "known_classes": len(known),
                                "unknown_classes": len(unknown),
                            }
                        )
    return rows


def _fit(method: str, sup: dict[int, np.ndarray], emb: Embedding | None, seed: int):
    lm = np.concatenate(list(sup.values()))
    y = np.concatenate([np.full(len(v), i) for i, v in enumerate(sup.values())])
    return METHODS[method](lm, y, emb, seed)


def _cell(m, protocol, split, emb, sup, tests, test_y, shots, run, who, seed) -> dict:
    t = time.perf_counter()
    fitted = _fit(m, sup, emb, seed * 1000 + run)
    fit_s = time.perf_counter() - t
    index = {c: i for i, c in enumerate(sup)}
    y = np.array([index[c] for c in test_y])
    row = {
        "protocol": protocol,
        "fold": split["fold"],
        "method": m,
        "shots": shots,
        "run": run,
        "taught_by": who,
        "classes": len(sup),
        "test_hands": len(y),
        "fit_seconds": round(fit_s, 3),
    }
    for name, lm in tests.items():
        row[f"top1_{name}"] = float((fitted.predict(lm) == y).mean())
    return row


def summarise(rows: list[dict]) -> list[dict]:
    """Mean (and std) over runs and folds, per protocol, method and shots."""
    out = []
    keys = sorted({(r["protocol"], r["method"], r["shots"], "auroc" in r) for r in rows})
    for proto, method, shots, is_auroc in keys:
        sel = [
            r
            for r in rows
            if (r["protocol"], r["method"], r["shots"], "auroc" in r) == (proto, method, shots, is_auroc)
        ]
        fields = ["auroc"] if is_auroc else ["top1_plain", "top1_mirrored", "top1_rotated", "top1_scaled"]
        s = {"protocol": proto, "method": method, "shots": shots, "cells": len(sel)}
        for f in fields:
            v = np.array([r[f] for r in sel], float)
            s[f] = round(float(np.nanmean(v)) * (1 if f == "auroc" else 100), 3 if f == "auroc" else 1)
            s[f + "_std"] = round(
                float(np.nanstd(v)) * (1 if f == "auroc" else 100), 3 if f == "auroc" else 1
            )
        out.append(s)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--protocol", choices=("lco", "cross-massey", "cross-boris", "cross-kazuhito"), default="lco"
    )
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--loss", choices=("supcon", "cosine"), default=TrainConfig.loss)
    p.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    p.add_argument("--cache", type=Path, default=Path("/tmp/hagil-embedding-cache"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    cfg = TrainConfig(loss=args.loss, epochs=args.epochs)
    rows = run_protocol(
        args.protocol, args.methods.split(","), args.root, args.cache, args.runs, args.seed, cfg
    )
    summary = summarise(rows)
    for s in summary:
        print(json.dumps(s))
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "config": vars(args)
                    | {"root": str(args.root), "cache": str(args.cache), "json": str(args.json)},
                    "summary": summary,
                    "rows": rows,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
