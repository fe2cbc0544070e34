"""ListExemplars: the stored exemplar landmarks of a version's classes, to draw what a class looks like.

The landmarks are read from the loaded version's exemplar memory (a one-class detector keeps its
samples in place of exemplars). Answers are bounded: at most ``MAX_PER_CLASS`` hands per class.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Sequence

import numpy as np

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.serving.models import LoadedVersion

DEFAULT_PER_CLASS = 8
MAX_PER_CLASS = 100


def class_exemplars(
    loaded: LoadedVersion, class_names: Sequence[str], limit: int
) -> list[tuple[str, np.ndarray, int]]:
    """(name, the first ``limit`` exemplar landmarks, how many are stored) for each asked class."""
    if limit > MAX_PER_CLASS:
        raise InvalidInputError(f"limit {limit} is above {MAX_PER_CLASS} hands per class")
    limit = limit or DEFAULT_PER_CLASS
    names = list(loaded.class_names)
    wanted = [unicodedata.normalize("NFC", n) for n in class_names] or names
    missing = [n for n in wanted if n not in names]
    if missing:
        where = f"version {loaded.version} of model {loaded.model_id!r}"
        raise NotFoundError(f"no class {', '.join(map(repr, missing))} in {where}")
    learner = loaded.learner
    out = []
    for name in wanted:
        if learner.solo is not None:
            stored = np.asarray(learner.solo, dtype=np.float32)
        else:
            stored = learner.memory.landmarks.get(names.index(name), np.zeros((0, 21, 3), np.float32))
        out.append((name, stored[:limit], len(stored)))
    return out
