"""Who teaches, which classes, how many photos, and who is tested: the splits of ``hagil bench fewshot``.

A user teaches a vocabulary from a handful of photos of one or two people; everyone else then shows
the gestures. On a data set with several people (Massey: 5) the teaching people are drawn per run
and the test is every other person, all their hands: those of the vocabulary are the known hands,
the others the unknown ones. A data set of one recorder (borisgraudt, kazuhito00) cannot give that:
each class's frames are cut in recording order, the photos are drawn from the first block and the
test is a later, disjoint block of the same recorder (not other people), and the output says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hagil_service.learning.data import LandmarkDataset, load_dataset
from hagil_service.learning.features.canonical import mirror_image, rotate_about_wrist, scale_about_wrist

SAME_SHAPE = (("0", "o"), ("2", "v"), ("6", "w"))
"""ASL pairs that are one hand shape under two names (Massey): counted known when either is taught."""
TEACH_BLOCK, TEST_BLOCK = 0.5, 0.3
"""One recorder: the first half of each class's frames teaches, the last 30 % tests (20 % gap between)."""
MAX_DEGREES = 45.0
SCALE_RANGE = (0.5, 2.0)
TRANSFORMS = ("mirrored", "rotated", "scaled")


@dataclass(frozen=True)
class Cell:
    """One regime: ``shots`` photos per class from ``people`` people, a vocabulary of ``vocab`` classes
    (None: all of them)."""

    people: int
    vocab: int | None
    shots: int

    @property
    def key(self) -> str:
        return f"people={self.people} vocab={'all' if self.vocab is None else self.vocab} shots={self.shots}"


@dataclass
class Split:
    """One run of a cell: the photos taught and the test hands with their truth."""

    vocab: list[int]  # class indices taught, in teaching order
    teachers: list[int]  # subject ids (-1: the one recorder)
    shots: dict[int, np.ndarray]  # class -> row indices of its photos
    shot_people: dict[int, np.ndarray]  # class -> subject of each photo
    test_rows: np.ndarray
    truth: np.ndarray  # per test row: position in ``vocab`` (a same-shape twin counts), -1 = unknown


@dataclass
class FewshotData:
    """A data set with what it can give: teaching pools and test hands per the module doc."""

    data: LandmarkDataset
    twins: dict[int, int] = field(default_factory=dict)
    by_people: bool = True
    teach_pool: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # one recorder: rows
    test_pool: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def name(self) -> str:
        return self.data.name

    @property
    def num_classes(self) -> int:
        return len(self.data.class_names)

    def describe(self) -> dict[str, str]:
        if self.by_people:
            n = len(np.unique(self.data.subjects[self.data.subjects >= 0]))
            return {
                "teach": f"photos of 1 or 2 of its {n} people, drawn per run",
                "test": "every other person: all their hands (known: the vocabulary's classes)",
            }
        order = "frame_index" if "frame_index" in self.data.extra else "row order (recording order)"
        return {
            "teach": f"one recorder: the first {TEACH_BLOCK:.0%} of each class's frames by {order}",
            "test": f"the last {TEST_BLOCK:.0%} of each class's frames by {order}, a disjoint later "
            "block of the SAME recorder: no other person to test on",
        }

    def cannot(self, cell: Cell) -> str | None:
        """Why this data set cannot give ``cell`` (None: it can)."""
        if cell.vocab is not None and cell.vocab > self.num_classes:
            return f"only {self.num_classes} classes"
        if cell.vocab is not None and cell.vocab == self.num_classes:
            return "the same as vocabulary 'all'"
        if cell.vocab is None and self.num_classes < 2:
            return "fewer than 2 classes"
        if cell.shots < cell.people:
            return f"{cell.shots} photo(s) cannot come from {cell.people} people"
        if not self.by_people and cell.people > 1:
            return "one recorder: no second person to teach"
        if self.by_people:
            people = np.unique(self.data.subjects[self.data.subjects >= 0])
            if cell.people >= len(people):
                return f"{len(people)} people: no other person to test on"
        return None

    def split(self, cell: Cell, rng: np.random.Generator) -> Split | str:
        """One run's split, or why this run cannot be drawn (too few photos of some class)."""
        k = self.num_classes if cell.vocab is None else cell.vocab
        vocab = sorted(int(c) for c in rng.choice(self.num_classes, k, replace=False))
        labels, subjects = self.data.labels, self.data.subjects
        per_person = [cell.shots // cell.people + (i < cell.shots % cell.people) for i in range(cell.people)]
        if self.by_people:
            people = np.unique(subjects[subjects >= 0])
            pool = {int(p): (subjects == p) for p in people}
            eligible = [
                p for p in pool if all(((labels == c) & pool[p]).sum() >= per_person[0] for c in vocab)
            ]
            if len(eligible) < cell.people:
                return f"fewer than {cell.people} people have {per_person[0]} photos of every class taught"
            teachers = sorted(int(p) for p in rng.choice(eligible, cell.people, replace=False))
            test = ~np.isin(subjects, teachers)
        else:
            teachers, pool = [-1], {-1: self.teach_pool}
            if any(((labels == c) & self.teach_pool).sum() < cell.shots for c in vocab):
                return f"fewer than {cell.shots} teaching frames of some class"
            test = self.test_pool
        shots, shot_people = {}, {}
        for c in vocab:
            rows = [rng.choice(np.flatnonzero((labels == c) & pool[p]), n, replace=False)
                    for p, n in zip(teachers, per_person, strict=True)]  # fmt: skip
            shots[c] = np.concatenate(rows)
            shot_people[c] = np.concatenate(
                [np.full(n, p) for p, n in zip(teachers, per_person, strict=True)]
            )
        test_rows = np.flatnonzero(test)
        return Split(vocab, teachers, shots, shot_people, test_rows, self.truth(vocab, labels[test_rows]))

    def truth(self, vocab: list[int], labels: np.ndarray) -> np.ndarray:
        """Position in ``vocab`` of each label, or of its same-shape twin when only that is taught; -1."""
        where = {c: i for i, c in enumerate(vocab)}
        out = np.full(len(labels), -1, np.int64)
        for j, c in enumerate(labels.tolist()):
            if c in where:
                out[j] = where[c]
            elif self.twins.get(c, -1) in where:
                out[j] = where[self.twins[c]]
        return out


def twin_classes(class_names: list[str], pairs: tuple[tuple[str, str], ...] = SAME_SHAPE) -> dict[int, int]:
    """Class index -> its same-shape twin, for the pairs whose both names the data set has."""
    out: dict[int, int] = {}
    for a, b in pairs:
        if a in class_names and b in class_names:
            ia, ib = class_names.index(a), class_names.index(b)
            out[ia], out[ib] = ib, ia
    return out


def frame_blocks(data: LandmarkDataset) -> tuple[np.ndarray, np.ndarray]:
    """(teaching rows, test rows): per class, the first and the last block in recording order."""
    order_key = data.extra.get("frame_index", np.arange(len(data)))
    teach, test = np.zeros(len(data), bool), np.zeros(len(data), bool)
    for c in np.unique(data.labels):
        rows = np.flatnonzero(data.labels == c)
        rows = rows[np.argsort(order_key[rows], kind="stable")]
        n = len(rows)
        teach[rows[: int(n * TEACH_BLOCK)]] = True
        test[rows[n - int(n * TEST_BLOCK) :]] = True
    return teach, test


def prepare(data: LandmarkDataset, pairs: tuple[tuple[str, str], ...] = SAME_SHAPE) -> FewshotData:
    """A data set split by people when it has two or more, else by recording order."""
    twins = twin_classes(list(data.class_names), pairs)
    if len(np.unique(data.subjects[data.subjects >= 0])) >= 2:
        return FewshotData(data, twins, True)
    teach, test = frame_blocks(data)
    return FewshotData(data, twins, False, teach, test)


def load(path: str | Path) -> FewshotData:
    return prepare(load_dataset(path))


def transformed(landmarks: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The test hands mirrored (x -> 1 - x), rotated within +-45 deg and scaled 0.5-2x about the wrist.

    Scale factors are log-uniform, so nearer and farther are equally likely."""
    n = len(landmarks)
    lo, hi = np.log(SCALE_RANGE[0]), np.log(SCALE_RANGE[1])
    return {
        "mirrored": mirror_image(landmarks),
        "rotated": rotate_about_wrist(landmarks, rng.uniform(-MAX_DEGREES, MAX_DEGREES, n)),
        "scaled": scale_about_wrist(landmarks, np.exp(rng.uniform(lo, hi, n))),
    }
