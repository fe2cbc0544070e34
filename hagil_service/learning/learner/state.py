"""The learner's state: the deep-copy snapshot a failed operation restores, and the storable state
a version's bytes hold (``STATE_FORMAT``)."""

from __future__ import annotations

import copy
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.learner.embedding import check_embedding
from hagil_service.learning.learner.records import LearnerConfig, TaskReport, _to_numpy, _to_storable
from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.openset.calibration import OpenSetCalibration

if TYPE_CHECKING:
    from hagil_service.learning.learner.incremental import IncrementalLearner

STATE_FORMAT = 1


def snapshot(learner: IncrementalLearner) -> dict[str, Any]:
    """What a failed operation restores (deep copies)."""
    return {
        "net": copy.deepcopy(learner.net),
        "memory": copy.deepcopy(learner.memory),
        "strategy": copy.deepcopy(learner.strategy),
        "class_names": list(learner.class_names),
        "tasks": copy.deepcopy(learner.tasks),
        "reports": list(learner.reports),
        "solo": learner.solo,
        "solo_subjects": learner.solo_subjects,
        "open_set": learner.open_set,
        "temperature": learner.temperature,
        "class_shots": dict(learner.class_shots),
    }


def restore(learner: IncrementalLearner, snap: dict[str, Any]) -> None:
    learner.net, learner.memory, learner.strategy = snap["net"], snap["memory"], snap["strategy"]
    learner.class_names, learner.tasks, learner.reports = snap["class_names"], snap["tasks"], snap["reports"]
    learner.solo, learner.solo_subjects, learner.open_set = (
        snap["solo"],
        snap["solo_subjects"],
        snap["open_set"],
    )
    learner.temperature, learner.class_shots = snap["temperature"], snap["class_shots"]


def learner_state(learner: IncrementalLearner) -> dict[str, Any]:
    """The learner as tensors, lists and numbers only."""
    return {
        "format": STATE_FORMAT,
        "config": learner.config.model_dump(mode="json"),
        "class_names": list(learner.class_names),
        "tasks": [list(t) for t in learner.tasks],
        "net": learner.net.state_dict(),
        "memory": _to_storable(learner.memory.state_dict()),
        "strategy": _to_storable(learner.strategy.state_dict()),
        "reports": [asdict(r) for r in learner.reports],  # what each task cost, for the history
        "solo": None if learner.solo is None else torch.from_numpy(np.ascontiguousarray(learner.solo)),
        "solo_subjects": None if learner.solo_subjects is None else list(learner.solo_subjects),
        "open_set": None if learner.open_set is None else learner.open_set.to_dict(),
        "temperature": float(learner.temperature),
        "class_shots": {str(k): int(v) for k, v in learner.class_shots.items()},
        "embedding": None if learner.embedding is None else learner.embedding.identity,
    }


def learner_from_state(cls: type[IncrementalLearner], state: dict[str, Any]) -> IncrementalLearner:
    if state.get("format") != STATE_FORMAT:
        raise InvalidInputError(f"unsupported learner state format {state.get('format')!r}")
    learner = cls(LearnerConfig.model_validate(state["config"]))
    check_embedding(learner.embedding, state.get("embedding"))
    learner.class_names = list(state["class_names"])
    learner.tasks = [list(t) for t in state["tasks"]]
    solo = state.get("solo")
    learner.solo = None if solo is None else solo.numpy()
    tags = state.get("solo_subjects")  # absent in versions saved before one-class models kept tags
    learner.solo_subjects = None if tags is None else [str(t) for t in tags]
    if learner.class_names and learner.solo is None:
        learner.net.add_classes(len(learner.class_names))
    learner.net.load_state_dict(state["net"])
    learner.net.eval()
    learner.memory = ExemplarMemory.from_state_dict(_to_numpy(state["memory"]))
    learner.strategy.load_state_dict(state["strategy"])
    learner.reports = [TaskReport(**r) for r in state.get("reports", [])]  # absent in older states
    if state.get("open_set"):
        learner.open_set = OpenSetCalibration.from_dict(state["open_set"])
    learner.temperature = float(state.get("temperature", 1.0))  # absent: saved before it existed
    learner.class_shots = {str(k): int(v) for k, v in (state.get("class_shots") or {}).items()}
    return learner
