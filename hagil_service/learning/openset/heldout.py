"""Held-out samples: split off when a class is taught, stored with each version, reused later.

Each version stores the held-out landmarks of every class it knows, so the accuracy a version
reports covers its old classes too (how much it forgot), not only the classes it just learned.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence

import numpy as np

from hagil_service.common.errors import InvalidInputError

HOLDOUT = "holdout"
"""Name of the artifact that holds a version's held-out samples."""
HoldoutSet = dict[str, np.ndarray]
"""Class name -> held-out landmarks (N x 21 x 2|3)."""


def split_holdout(
    samples: Mapping[str, np.ndarray], fraction: float, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], HoldoutSet]:
    """Per class, keep ``round(n * fraction)`` random samples out of training (at least one when the
    fraction is positive and the class has two or more samples; always at least one for training)."""
    train: dict[str, np.ndarray] = {}
    held: HoldoutSet = {}
    for name, arr in samples.items():
        n = len(arr)
        k = 0
        if fraction > 0 and n >= 2:
            k = min(max(1, round(n * fraction)), n - 1)
        order = rng.permutation(n)
        train[name] = arr[order[k:]]
        if k:
            held[name] = arr[order[:k]]
    return train, held


def holdout_to_bytes(
    holdout: Mapping[str, np.ndarray], subjects: Mapping[str, Sequence[str]] | None = None
) -> bytes:
    """``subjects``: per class, the subject tag of each held-out row (so erasure can find them)."""
    names = list(holdout)
    buf = io.BytesIO()
    arrays = {f"c{i}": np.asarray(holdout[n], dtype=np.float32) for i, n in enumerate(names)}
    tags = {n: [str(t) for t in (subjects or {}).get(n, ())] for n in names}
    if any(tags.values()):  # each distinct tag once (UTF-8), and per row its index in that table
        table = sorted({t for v in tags.values() for t in v})
        where = {t: i for i, t in enumerate(table)}
        arrays["subject_table"] = np.frombuffer(json.dumps(table).encode("utf-8"), dtype=np.uint8)
        for i, n in enumerate(names):
            if tags[n]:
                arrays[f"s{i}"] = np.asarray([where[t] for t in tags[n]], dtype=np.int32)
    np.savez(buf, names=np.array(json.dumps(names)), **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def holdout_subjects_from_bytes(data: bytes) -> dict[str, list[str]]:
    """The subject tags stored with a held-out set ({} for sets saved without them)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if "subject_table" in z.files:
                table = json.loads(z["subject_table"].tobytes().decode("utf-8"))
                names = json.loads(str(z["names"]))
                return {n: [table[k] for k in z[f"s{i}"]] for i, n in enumerate(names) if f"s{i}" in z.files}
            return json.loads(str(z["subjects"])) if "subjects" in z.files else {}  # one tag per row, before
    except Exception as exc:
        raise InvalidInputError(f"not a held-out sample set: {exc}") from None


def holdout_from_bytes(data: bytes) -> HoldoutSet:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = json.loads(str(z["names"]))
            return {n: z[f"c{i}"] for i, n in enumerate(names)}
    except Exception as exc:  # a foreign or damaged file
        raise InvalidInputError(f"not a held-out sample set: {exc}") from None
