"""Splits (by subject, by blocks of video frames, or stratified random) and task sequences."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.data import LandmarkDataset

SplitKind = Literal["auto", "subjects", "frame-blocks", "random"]


class SplitConfig(BaseModel):
    """How test samples are held out. Subjects first: a gesture model must work for new people."""

    model_config = ConfigDict(extra="forbid")

    kind: SplitKind = Field("auto", description="auto: subjects if known, else frame-blocks, else random")
    test_subjects: list[int] = Field(default_factory=list, description="subjects held out for testing")
    blocks: int = Field(5, ge=2, description="frame-blocks: contiguous blocks per class")
    test_blocks: list[int] = Field(default_factory=lambda: [-1], description="frame-blocks: held-out blocks")
    test_fraction: float = Field(0.2, gt=0, lt=1, description="random: share held out per class")
    val_fraction: float = Field(
        0.0, ge=0, lt=1, description="share of each class's training samples kept apart for validation"
    )


@dataclass
class Split:
    train: LandmarkDataset
    test: LandmarkDataset
    description: str
    val: LandmarkDataset | None = None


def _auto_subjects(subjects: np.ndarray) -> list[int]:
    """Hold out the highest-numbered subjects until at least 20% of the samples are held out."""
    ids = sorted(set(subjects.tolist()) - {-1}, reverse=True)
    chosen: list[int] = []
    for s in ids[:-1]:
        chosen.append(s)
        if np.isin(subjects, chosen).mean() >= 0.2:
            break
    return chosen


def _blocks_in_words(blocks: list[int], total: int) -> str:
    """[-1], 5 -> "the last of 5 frame blocks (...)"; [0, 2], 5 -> "the first and block 3 of 5 ..."."""
    names = []
    for b in blocks:
        i = b % total
        names.append("the last" if i == total - 1 else "the first" if i == 0 else f"block {i + 1}")
    what = " and ".join(names)
    return f"{what} of {total} frame blocks (runs of consecutive frames)"


def make_split(data: LandmarkDataset, cfg: SplitConfig, seed: int = 0) -> Split:
    kind = cfg.kind
    if kind == "auto":
        if data.has_subjects and len(set(data.subjects.tolist()) - {-1}) > 1:
            kind = "subjects"
        elif "frame_index" in data.extra:
            kind = "frame-blocks"
        else:
            kind = "random"
    if kind == "subjects":
        if not data.has_subjects:
            raise InvalidInputError(f"dataset {data.name!r} has no subjects; use another split")
        test_subjects = cfg.test_subjects or _auto_subjects(data.subjects)
        unknown = set(test_subjects) - set(data.subjects.tolist())
        if unknown:
            raise InvalidInputError(f"test subjects {sorted(unknown)} are not in dataset {data.name!r}")
        test = np.isin(data.subjects, test_subjects)
        desc = f"subjects {','.join(map(str, test_subjects))} held out"
    elif kind == "frame-blocks":
        if "frame_index" not in data.extra:
            raise InvalidInputError(f"dataset {data.name!r} has no frame_index; use another split")
        frames = data.extra["frame_index"]
        test = np.zeros(len(data), dtype=bool)
        for c in np.unique(data.labels):
            idx = np.flatnonzero(data.labels == c)
            idx = idx[np.argsort(frames[idx], kind="stable")]
            for b in cfg.test_blocks:
                test[np.array_split(idx, cfg.blocks)[b]] = True
        desc = f"{_blocks_in_words(cfg.test_blocks, cfg.blocks)} of each class held out"
    else:
        rng = np.random.default_rng(seed)
        test = np.zeros(len(data), dtype=bool)
        for c in np.unique(data.labels):
            idx = rng.permutation(np.flatnonzero(data.labels == c))
            test[idx[: max(1, round(len(idx) * cfg.test_fraction))]] = True
        desc = f"random {cfg.test_fraction:.0%} per class held out (seed {seed})"
    train = data.subset(~test)
    missing = set(np.unique(data.labels).tolist()) - set(np.unique(train.labels).tolist())
    if missing:
        raise InvalidInputError(f"split leaves classes {sorted(missing)} without training samples")
    val = None
    if cfg.val_fraction > 0:
        rng = np.random.default_rng(seed + 1)
        is_val = np.zeros(len(train), dtype=bool)
        for c in np.unique(train.labels):
            idx = rng.permutation(np.flatnonzero(train.labels == c))
            is_val[idx[: int(len(idx) * cfg.val_fraction)]] = True
        train, val = train.subset(~is_val), train.subset(is_val)
        desc += f", {cfg.val_fraction:.0%} of training kept for validation"
    return Split(train, data.subset(test), desc, val)


def make_tasks(num_classes: int, first: int, per_task: int, rng: np.random.Generator) -> list[list[int]]:
    """Shuffled class order cut into a first task of ``first`` classes, then ``per_task`` each."""
    if first < 1 or per_task < 1:
        raise InvalidInputError("first-classes and classes-per-task must be at least 1")
    if first > num_classes:
        raise InvalidInputError(f"first task asks for {first} classes, the dataset has {num_classes}")
    order = rng.permutation(num_classes).tolist()
    tasks = [order[:first]]
    tasks += [order[i : i + per_task] for i in range(first, num_classes, per_task)]
    return tasks
