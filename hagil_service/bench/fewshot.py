"""``hagil bench fewshot``: the user's regime. A handful of photos of one or two people, then everyone.

For every data set, cell (people x vocabulary x shots) and run, one split (``fewshot_splits``) is
taught to every method (``fewshot_methods``) and each is tested on the same hands, plain and
mirrored, rotated and scaled. Figures are shares of hands in percent (AUROC: 0-1), the mean and
standard deviation over the runs that could be drawn.
"""

from __future__ import annotations

import json
import re
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hagil_service.bench.fewshot_methods import (
    KeypointMLPBaseline,
    Method,
    NearestMeanBaseline,
    ServiceMethod,
    Taught,
)
from hagil_service.bench.fewshot_report import cannot_lines
from hagil_service.bench.fewshot_splits import TRANSFORMS, Cell, FewshotData, Split, transformed
from hagil_service.config import HagilSettings
from hagil_service.errors import InvalidInputError
from hagil_service.openset import auroc

FIGURES = (
    "top1",
    "accepted",
    "accepted_correct",
    "unknown_rejected",
    "auroc",
    *(f"top1_{t}" for t in TRANSFORMS),
    *(f"drop_{t}" for t in TRANSFORMS),
    *(f"accepted_{t}" for t in TRANSFORMS),
)
"""Per method and cell. ``drop_X`` = top-1 on the plain hands minus top-1 on the X ones (points)."""
HOLDOUT_KEYS = {"holdout_fraction"}
"""Variant keys that go to the ``training`` settings; every other key is a ModelSettings field."""


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: dict[str, Any]


def parse_variant(text: str) -> Variant:
    """``NAME:key=value,key=value``; dotted keys nest (``open_set.spread=3``), values are JSON if they
    parse (``net.hidden=[128,64]``), else strings (``feature_invariance=mirror+rotation``)."""
    name, sep, body = text.partition(":")
    if not sep or not name.strip() or not re.fullmatch(r"[\w.+-]+", name.strip()):
        raise ValueError(f"expected NAME:key=value[,key=value], got {text!r}")
    overrides: dict[str, Any] = {}
    for item in filter(None, re.split(r",(?=\s*[\w.]+\s*=)", body)):
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"variant {name!r}: expected key=value, got {item!r}")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw.strip()
        *path, leaf = key.strip().split(".")
        node = overrides
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = value
    return Variant(name.strip(), overrides)


def service_settings(overrides: dict[str, Any] | None = None) -> HagilSettings:
    """The service's defaults (no config file, no environment) with a variant's fields over them."""
    model = dict(overrides or {})
    training = {k: model.pop(k) for k in list(model) if k in HOLDOUT_KEYS}
    training.update(model.pop("training", {}))
    try:
        return HagilSettings.model_validate(
            {"models": {"bench": model} if model else {}, "training": training}
        )
    except Exception as exc:  # a pydantic ValidationError naming the bad field
        raise InvalidInputError(f"invalid variant settings {overrides}: {exc}") from None


def build_methods(variants: Sequence[Variant], mlp_epochs: int) -> list[Method]:
    defaults = service_settings()
    methods: list[Method] = [ServiceMethod("hagil", defaults)]
    methods += [ServiceMethod(v.name, service_settings(v.overrides)) for v in variants]
    methods += [NearestMeanBaseline(defaults), KeypointMLPBaseline(defaults, mlp_epochs)]
    return methods


def figures(taught: Taught, hands: dict[str, np.ndarray], truth: np.ndarray) -> dict[str, float]:
    """One method's figures on one run's test hands (``hands``: "plain" and each transform)."""
    known = truth >= 0
    pred, score = taught.predict(hands["plain"])
    ok = pred[known] == truth[known]
    accept = score >= taught.threshold
    out = {
        "top1": 100 * ok.mean() if known.any() else np.nan,
        "accepted": 100 * accept[known].mean() if known.any() else np.nan,
        "accepted_correct": 100 * (accept[known] & ok).mean() if known.any() else np.nan,
        "unknown_rejected": 100 * (~accept[~known]).mean() if (~known).any() else np.nan,
        "auroc": auroc(score[known], score[~known]),
    }
    for t in TRANSFORMS:
        p, s = taught.predict(hands[t][known])
        out[f"top1_{t}"] = 100 * (p == truth[known]).mean() if known.any() else np.nan
        out[f"drop_{t}"] = out["top1"] - out[f"top1_{t}"]
        out[f"accepted_{t}"] = 100 * (s >= taught.threshold).mean() if known.any() else np.nan
    return {k: float(v) for k, v in out.items()}


def _stats(values: list[float]) -> dict[str, float | int | None]:
    v = np.array(values, dtype=float)
    v = v[~np.isnan(v)]
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(len(v))}


def _rng(seed: int, dataset: str, cell: Cell, run: int) -> np.random.Generator:
    return np.random.default_rng(
        [seed, zlib.crc32(dataset.encode()), cell.people, cell.vocab or 0, cell.shots, run]
    )


def run_cell(
    fd: FewshotData,
    cell: Cell,
    methods: Sequence[Method],
    hands: list[dict[str, np.ndarray]],
    seed: int,
    tick: Callable[[], None],
) -> dict[str, Any]:
    """Every run of one cell; ``hands[run]``: the whole data set, plain and transformed, for that run."""
    entry: dict[str, Any] = {"people": cell.people, "vocab": cell.vocab or "all", "shots": cell.shots}
    reason = fd.cannot(cell)
    if reason:
        for _ in hands:
            tick()
        return {**entry, "cannot": reason}
    per: dict[str, list[dict[str, float]]] = {m.name: [] for m in methods}
    calib: dict[str, list[dict[str, Any]]] = {m.name: [] for m in methods}
    skipped: list[str] = []
    teachers, test_hands = [], []
    for run, run_hands in enumerate(hands):
        split = fd.split(cell, _rng(seed, fd.name, cell, run))
        tick()
        if isinstance(split, str):
            skipped.append(split)
            continue
        samples, subjects = _teaching(fd, split)
        test = {k: v[split.test_rows] for k, v in run_hands.items()}
        teachers.append(split.teachers)
        test_hands.append(len(split.test_rows))
        for m in methods:
            taught = m.teach(samples, subjects)
            per[m.name].append(figures(taught, test, split.truth))
            calib[m.name].append(taught.calibration)
    entry.update(runs=len(teachers), teachers=teachers, test_hands=test_hands)
    if skipped:
        entry["runs_not_drawn"] = sorted(set(skipped))
    entry["methods"] = {
        name: {
            **{f: _stats([r[f] for r in rows]) for f in FIGURES},
            "calibration": _calibration_summary(calib[name]),
        }
        for name, rows in per.items()
        if rows
    }
    return entry


def _teaching(fd: FewshotData, split: Split) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    names = fd.data.class_names
    samples = {names[c]: fd.data.landmarks[split.shots[c]] for c in split.vocab}
    subjects = {names[c]: split.shot_people[c] for c in split.vocab}
    return samples, subjects


def _calibration_summary(records: list[dict[str, Any]]) -> dict[str, Any]:
    """How the thresholds were fitted: score kind, source (held-out / training) counts, hands used."""
    sources: dict[str, int] = {}
    for r in records:
        sources[str(r.get("source"))] = sources.get(str(r.get("source")), 0) + 1
    out: dict[str, Any] = {
        "kind": sorted({str(r.get("kind")) for r in records}),
        "source": sources,
        "samples": _stats([float(r.get("samples", np.nan)) for r in records]),
    }
    if any("epochs" in r for r in records):
        out["epochs"] = sorted({int(r["epochs"]) for r in records if "epochs" in r})
    return out


def run_dataset(
    fd: FewshotData,
    cells: Sequence[Cell],
    methods: Sequence[Method],
    runs: int,
    seed: int,
    tick: Callable[[], None],
) -> dict[str, Any]:
    """Every cell on one data set; the transformed hands are drawn once per run (shared by cells)."""
    hands = []
    for run in range(runs):
        rng = np.random.default_rng([seed, zlib.crc32(fd.name.encode()), 999, run])
        hands.append({"plain": fd.data.landmarks, **transformed(fd.data.landmarks, rng)})
    out: dict[str, Any] = {"dataset": fd.name, **fd.describe()}
    out["cells"] = [run_cell(fd, c, methods, hands, seed, tick) for c in cells]
    out["cannot"] = cannot_lines(out)
    return out


def grid(shots: Sequence[int], vocab: Sequence[int | None], people: Sequence[int]) -> list[Cell]:
    return [Cell(p, v, s) for p in people for v in vocab for s in shots]
