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
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.common.errors import InvalidInputError
from hagil_service.config import HagilSettings, load_settings
from hagil_service.learning.embedding import register_embedding
from hagil_service.learning.embedding.evaluate import pretrained_without
from hagil_service.learning.embedding.shipped import hand_v1
from hagil_service.learning.embedding.train import DATASETS as PRETRAINING
from hagil_service.learning.openset import auroc
from hagil_tools.bench.fewshot_methods import (
    MODEL_ID,
    KeypointMLPBaseline,
    Method,
    NearestMeanBaseline,
    ServiceMethod,
    Taught,
)
from hagil_tools.bench.fewshot_report import cannot_lines
from hagil_tools.bench.fewshot_splits import TRANSFORMS, Cell, FewshotData, Split, transformed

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


def service_settings(overrides: dict[str, Any] | None = None, config: Path | None = None) -> HagilSettings:
    """The settings ``hagil serve`` would run with (``config``, else ``$HAGIL_CONFIG``, the HAGIL_
    environment, the defaults) with a variant's fields over those of the bench's model."""
    model = dict(overrides or {})
    training = {k: model.pop(k) for k in list(model) if k in HOLDOUT_KEYS}
    training.update(model.pop("training", {}))
    try:
        return load_settings(config, models={MODEL_ID: model} if model else None, training=training or None)
    except InvalidInputError as exc:
        raise InvalidInputError(f"invalid variant settings {overrides}: {exc}") from None


def build_methods(variants: Sequence[Variant], mlp_epochs: int, config: Path | None = None) -> list[Method]:
    defaults = service_settings(None, config)
    methods: list[Method] = [ServiceMethod("hagil", defaults)]
    methods += [ServiceMethod(v.name, service_settings(v.overrides, config)) for v in variants]
    methods += [NearestMeanBaseline(defaults), KeypointMLPBaseline(defaults, mlp_epochs)]
    return methods


def figures(
    taught: Taught, hands: dict[str, np.ndarray], rows: np.ndarray, truth: np.ndarray
) -> dict[str, float]:
    """One method's figures on the test hands ``rows`` of one run's ``hands`` ("plain", each transform)."""
    known = truth >= 0
    pred, score = taught.predict(hands["plain"], rows)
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
        p, s = taught.predict(hands[t], rows[known])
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


@dataclass
class _CellRuns:
    """What the runs of one cell gathered so far."""

    cell: Cell
    figures: dict[str, list[dict[str, float]]] = field(default_factory=dict)
    calibration: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    teachers: list[list[int]] = field(default_factory=list)
    test_hands: list[int] = field(default_factory=list)
    not_drawn: set[str] = field(default_factory=set)

    def summary(self, cannot: str | None) -> dict[str, Any]:
        c = self.cell
        entry: dict[str, Any] = {"people": c.people, "vocab": c.vocab or "all", "shots": c.shots}
        if cannot:
            return {**entry, "cannot": cannot}
        entry.update(runs=len(self.teachers), teachers=self.teachers, test_hands=self.test_hands)
        if self.not_drawn:
            entry["runs_not_drawn"] = sorted(self.not_drawn)
        entry["methods"] = {
            name: {
                **{f: _stats([r[f] for r in rows]) for f in FIGURES},
                "calibration": _calibration_summary(self.calibration[name]),
            }
            for name, rows in self.figures.items()
            if rows
        }
        return entry


def run_once(
    fd: FewshotData,
    acc: _CellRuns,
    methods: Sequence[Method],
    hands: dict[str, np.ndarray],
    seed: int,
    run: int,
) -> None:
    """One run of one cell: draw the split, teach every method, test each on the same hands."""
    split = fd.split(acc.cell, _rng(seed, fd.name, acc.cell, run))
    if isinstance(split, str):
        acc.not_drawn.add(split)
        return
    samples, subjects = _teaching(fd, split)
    acc.teachers.append(split.teachers)
    acc.test_hands.append(len(split.test_rows))
    for m in methods:
        taught = m.teach(samples, subjects)
        acc.figures.setdefault(m.name, []).append(figures(taught, hands, split.test_rows, split.truth))
        acc.calibration.setdefault(m.name, []).append(taught.calibration)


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
    """Every cell on one data set, run by run: a run's transformed hands are drawn once for all cells."""
    cannot = {c: fd.cannot(c) for c in cells}
    acc = {c: _CellRuns(c) for c in cells}
    for run in range(runs):
        rng = np.random.default_rng([seed, zlib.crc32(fd.name.encode()), 999, run])
        hands = {"plain": fd.data.landmarks, **transformed(fd.data.landmarks, rng)}
        for c in cells:
            if not cannot[c]:
                run_once(fd, acc[c], methods, hands, seed, run)
            tick()
    out: dict[str, Any] = {"dataset": fd.name, **fd.describe()}
    out["cells"] = [acc[c].summary(cannot[c]) for c in cells]
    out["cannot"] = cannot_lines(out)
    return out


EMBEDDINGS = ("held-out", "shipped")
"""``held-out``: a data set that hand-v1 was pretrained on is measured with hand-v1's recipe pretrained
without it (no person or hand of the test set seen in pretraining); ``shipped``: the shipped weights."""


@contextmanager
def embedding_for(dataset: str, mode: str, root: Path, cache: Path) -> Iterator[dict[str, Any]]:
    """Within: ``hand-v1`` (the model embedding and the known-ness space alike) is the embedding
    ``mode`` asks for on ``dataset``; yields what it is, for the report."""
    shipped = hand_v1()
    if mode == "shipped" or dataset not in PRETRAINING:
        yield {"hand-v1": "shipped", "weights_sha256": shipped.weights_hash[:16]}
        return
    emb, others = pretrained_without(dataset, root, cache, "hand-v1")
    try:
        yield {
            "hand-v1": f"pretrained without {dataset}: {', '.join(others)}",
            "weights_sha256": emb.weights_hash[:16],
        }
    finally:
        register_embedding(shipped)


def grid(shots: Sequence[int], vocab: Sequence[int | None], people: Sequence[int]) -> list[Cell]:
    return [Cell(p, v, s) for p in people for v in vocab for s in shots]
