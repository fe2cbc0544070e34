"""Class lifecycle on a learner: update a class, remove, rename or merge classes, erase a person.

Each operation is transactional like ``IncrementalLearner.learn``: inputs are checked first and any
failure puts the previous state back. Class indices stay dense: an operation is a relabelling
``mapping`` (old index -> new index, -1 removed) applied to the head, the exemplar memory, the
strategy's per-class state and the class names. The strategy's capabilities (``rehearses``,
``refresh``, ``forget_subject``) decide the rest: iCaRL with NEM never trains except on update.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, NotFoundError
from hagil_service.common.naming import validate_class_name
from hagil_service.learning.features import validate_landmarks
from hagil_service.learning.learner.incremental import IncrementalLearner
from hagil_service.learning.learner.records import OperationReport, TaskReport
from hagil_service.learning.memory import herding_select, random_select
from hagil_service.learning.strategies import TaskContext, capabilities
from hagil_service.learning.strategies.base import ProgressFn
from hagil_service.learning.strategies.relabel import first_sources


def _index(learner: IncrementalLearner, name: str) -> int:
    try:
        return learner.class_names.index(name)
    except ValueError:
        raise NotFoundError(f"the model has no class {name!r}") from None


def _check_new_name(learner: IncrementalLearner, name: str, allowed: Sequence[str] = ()) -> str:
    """``name`` in NFC if it is a valid new class name (hagil_service.common.naming); exact duplicates
    refused here, look-alikes by the service front, which knows the config."""
    others = [n for n in learner.class_names if n not in allowed]
    return validate_class_name(name, others, allow_casefold_duplicates=True)


def _transaction(learner: IncrementalLearner, fn: Any) -> Any:
    if learner.is_one_class:  # a detector keeps its samples untagged and has no head to edit
        raise FailedPreconditionError(
            "a one-class model can only be renamed; teach it a second class first (AddClass)"
        )
    snapshot = learner._snapshot()
    learner._reset_scorers()
    try:
        return fn()
    except BaseException:
        learner._restore(snapshot)
        raise
    finally:
        learner._reset_scorers()


def _relabel(learner: IncrementalLearner, mapping: np.ndarray, names: list[str]) -> None:
    """Apply ``mapping`` to head, memory, strategy and names (``names``: the new class names)."""
    count = len(names)
    src = first_sources(mapping, count)
    head = learner.net.head
    assert head is not None
    new_head = nn.Linear(learner.net.feature_dim, count)
    with torch.no_grad():
        idx = torch.from_numpy(src)
        new_head.weight.copy_(head.weight[idx])
        new_head.bias.copy_(head.bias[idx])
    learner.net.head = new_head
    learner.memory.relabel(mapping)
    capabilities.relabel_classes(learner.strategy, mapping, count)
    learner.class_names = list(names)


def _seed(learner: IncrementalLearner, operation: str, key: str) -> int:
    return learner.config.seed * 100_003 + len(learner.tasks) + zlib.crc32(f"{operation}:{key}".encode())


def _context(
    learner: IncrementalLearner,
    x: torch.Tensor,
    y: torch.Tensor,
    landmarks: np.ndarray,
    new_classes: list[int],
    seed: int,
    progress: ProgressFn | None,
    tags: np.ndarray | None,
) -> TaskContext:
    return TaskContext(
        net=learner.net,
        memory=learner.memory,
        x=x,
        y=y,
        landmarks=landmarks,
        new_classes=new_classes,
        task_index=max(len(learner.tasks), 1),
        generator=torch.Generator().manual_seed(seed),
        rng=np.random.default_rng(seed),
        progress=progress,
        extra={} if tags is None else {"subjects": tags},
    )


def _rehearse(learner: IncrementalLearner, operation: str, target: int, seed: int) -> bool:
    """A short rehearsal on the stored samples when the strategy asks for it after ``operation``."""
    if not capabilities.rehearses(learner.strategy, operation):
        return False
    width = learner.net.in_features
    empty_lm = np.zeros((0, 21, learner.feature_spec.dims), np.float32)
    ctx = _context(
        learner, torch.zeros(0, width), torch.zeros(0, dtype=torch.long), empty_lm, [target], seed, None, None
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        x, _ = learner.strategy.training_set(ctx)
        if len(x) < 2:
            return False
        learner.strategy.train_loop(ctx)
    learner.net.eval()
    return True


def update_class(
    learner: IncrementalLearner,
    name: str,
    samples: np.ndarray,
    progress: ProgressFn | None = None,
    subjects: Sequence[str] | None = None,
) -> OperationReport:
    """Teach an existing class more samples: an increment on the new samples plus its exemplars.

    The class moves to the end of the class order (it is the most recently taught): distillation
    then keeps every other class and lets this one change, and herding re-selects its exemplars
    from its old exemplars and the new samples together.
    """
    start = time.perf_counter()
    c = _index(learner, name)
    arr = validate_landmarks(samples, learner.feature_spec.dims)
    tags_new = None
    if subjects is not None:
        if len(subjects) != len(arr):
            raise InvalidInputError(f"{len(arr)} samples but {len(subjects)} subject tags")
        tags_new = [str(t) for t in subjects]

    def run() -> OperationReport:
        count = learner.num_classes
        mapping = np.array([i if i < c else i - 1 for i in range(count)], dtype=np.int64)
        mapping[c] = count - 1
        names = [n for n in learner.class_names if n != name] + [name]
        _relabel(learner, mapping, names)
        last = count - 1
        old_x, old_lm, old_tags = (
            learner.memory.pop_class(last)
            if last in learner.memory.features
            else (np.zeros((0, learner.net.in_features), np.float32), arr[:0], [])
        )
        d = min(arr.shape[2], old_lm.shape[2]) if len(old_lm) else arr.shape[2]
        lms = np.concatenate([arr[:, :, :d], old_lm[:, :, :d]]).astype(np.float32)
        x = torch.from_numpy(np.concatenate([learner.extractor(arr), old_x]).astype(np.float32))
        y = torch.full((len(x),), last, dtype=torch.long)
        tags = np.asarray((tags_new or [""] * len(arr)) + list(old_tags), dtype=object)
        seed = _seed(learner, "update", name)
        ctx = _context(learner, x, y, lms, [last], seed, progress, tags)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            learner.strategy.before_task(ctx)
            stats = learner.strategy.train_loop(ctx)
            learner.strategy.after_task(ctx)
        learner.net.eval()
        learner.tasks = [[n for n in t if n != name] for t in learner.tasks] + [[name]]
        if name in learner.class_shots:
            learner.class_shots[name] += len(arr)
        report = TaskReport.of_training(ctx.task_index, [name], stats, start)
        learner.reports.append(report)
        return OperationReport(
            "update",
            {"class": name, "samples": len(arr)},
            count,
            count,
            time.perf_counter() - start,
            train=report,
        )

    result: OperationReport = _transaction(learner, run)
    return result


def _drop(learner: IncrementalLearner, drop: Sequence[str]) -> int:
    """Remove classes by name (head rows, exemplars, strategy state); returns exemplars dropped."""
    gone = {_index(learner, n) for n in drop}
    mapping = np.full(learner.num_classes, -1, dtype=np.int64)
    mapping[[i for i in range(learner.num_classes) if i not in gone]] = np.arange(
        learner.num_classes - len(gone)
    )
    exemplars = sum(len(learner.memory.features.get(i, ())) for i in gone)
    names = [n for n in learner.class_names if n not in drop]
    _relabel(learner, mapping, names)
    learner.tasks = [[n for n in t if n not in drop] for t in learner.tasks]
    return exemplars


def remove_class(learner: IncrementalLearner, name: str) -> OperationReport:
    """The class is gone: its head row, exemplars, class mean and IL2M statistics. No training."""
    start = time.perf_counter()
    _index(learner, name)
    if learner.num_classes <= 1:
        raise FailedPreconditionError(f"{name!r} is the model's only class; delete the model instead")

    def run() -> OperationReport:
        count = learner.num_classes
        dropped = _drop(learner, [name])
        rehearsed = _rehearse(learner, "remove", 0, _seed(learner, "remove", name))
        if rehearsed:  # otherwise the other classes' derived state was only reindexed, not changed
            capabilities.refresh(learner.strategy, learner.net, learner.memory, learner.num_classes)
        return OperationReport(
            "remove",
            {"class": name},
            count,
            learner.num_classes,
            time.perf_counter() - start,
            exemplars_removed=dropped,
            removed_classes=[name],
            rehearsed=rehearsed,
        )

    result: OperationReport = _transaction(learner, run)
    return result


def rename_class(learner: IncrementalLearner, name: str, new_name: str) -> OperationReport:
    start = time.perf_counter()
    c = _index(learner, name)
    new_name = _check_new_name(learner, new_name)
    learner.class_names[c] = new_name
    learner.tasks = [[new_name if n == name else n for n in t] for t in learner.tasks]
    if name in learner.class_shots:
        learner.class_shots[new_name] = learner.class_shots.pop(name)
    learner._reset_scorers()
    count = learner.num_classes
    return OperationReport(
        "rename", {"class": name, "new_name": new_name}, count, count, time.perf_counter() - start
    )


def _reherd(learner: IncrementalLearner, label: int, seed: int) -> None:
    """Re-select ``label``'s exemplars (joined from several classes) down to the memory budget."""
    mem = learner.memory
    budget = mem.config.budget(learner.num_classes)
    feats = mem.features.get(label)
    if feats is None or len(feats) <= budget:
        return
    if mem.config.selection == "herding":
        order = herding_select(
            learner.strategy.herding_features(learner.net, torch.from_numpy(feats)), budget
        )
    else:
        order = random_select(budget, len(feats), np.random.default_rng(seed))
    mem.take(label, order)


def merge_classes(learner: IncrementalLearner, names: Sequence[str], into: str) -> OperationReport:
    """Join classes into one (``2`` and ``v`` -> ``2/v``): exemplars joined and re-herded to the
    budget, means recomputed; the first class's head row and statistics are kept."""
    start = time.perf_counter()
    names = list(names)
    if len(names) < 2 or len(set(names)) != len(names):
        raise InvalidInputError("a merge needs two or more different classes")
    idx = sorted(_index(learner, n) for n in names)
    into = _check_new_name(learner, into, allowed=names)

    def run() -> OperationReport:
        count = learner.num_classes
        target, others = idx[0], set(idx[1:])
        mapping = np.zeros(count, dtype=np.int64)
        nxt = 0
        for i in range(count):
            if i in others:
                continue
            mapping[i] = nxt
            nxt += 1
        for i in others:
            mapping[i] = mapping[target]
        new_names = [into if i == target else n for i, n in enumerate(learner.class_names) if i not in others]
        _relabel(learner, mapping, new_names)
        merged = int(mapping[target])
        tasks: list[list[str]] = []
        placed = False
        for ts in learner.tasks:  # the merged class takes the place of the first of its parts
            tasks.append([])
            for n in ts:
                if n not in names:
                    tasks[-1].append(n)
                elif not placed:
                    tasks[-1].append(into)
                    placed = True
        learner.tasks = tasks
        shots = [learner.class_shots.pop(n) for n in names if n in learner.class_shots]
        if len(shots) == len(names):
            learner.class_shots[into] = sum(shots)
        seed = _seed(learner, "merge", into)
        before = len(learner.memory)
        _reherd(learner, merged, seed)
        learner.memory.shrink_to_budget()
        rehearsed = _rehearse(learner, "merge", merged, seed)
        capabilities.refresh(learner.strategy, learner.net, learner.memory, learner.num_classes)
        return OperationReport(
            "merge",
            {"classes": names, "into": into},
            count,
            learner.num_classes,
            time.perf_counter() - start,
            exemplars_removed=before - len(learner.memory),
            rehearsed=rehearsed,
        )

    result: OperationReport = _transaction(learner, run)
    return result


def erase_subject(learner: IncrementalLearner, subject: str, remove_orphans: bool = False) -> OperationReport:
    """Drop every stored sample tagged ``subject``. A class left with no exemplar is refused unless
    ``remove_orphans`` (then the class is removed too: its mean would be a function of theirs only)."""
    start = time.perf_counter()
    if not isinstance(subject, str) or not subject:
        raise InvalidInputError("erase needs a non-empty subject tag")
    if learner.is_one_class:
        return _erase_solo(learner, subject, start)

    def run() -> OperationReport:
        count = learner.num_classes
        mem = learner.memory
        removed = 0
        orphans: list[str] = []
        for c in mem.classes:
            keep = np.asarray([t != subject for t in mem.subjects_of(c)], dtype=bool)
            if keep.all():
                continue
            removed += int((~keep).sum())
            mem.take(c, keep)
            if not keep.any():
                orphans.append(learner.class_names[c])
        if orphans and len(orphans) == count:
            raise FailedPreconditionError(
                f"every class of the model has exemplars of subject {subject!r} only; delete the model"
            )
        if orphans and not remove_orphans:
            raise FailedPreconditionError(
                f"classes {orphans} have exemplars of subject {subject!r} only; remove them (or pass "
                "remove_orphans) or update them with another person's samples first"
            )
        removed += capabilities.forget_subject(learner.strategy, subject)
        if orphans:
            _drop(learner, orphans)
        capabilities.refresh(learner.strategy, learner.net, learner.memory, learner.num_classes)
        return OperationReport(
            "erase",
            {"subject": subject},
            count,
            learner.num_classes,
            time.perf_counter() - start,
            exemplars_removed=removed,
            removed_classes=orphans,
        )

    result: OperationReport = _transaction(learner, run)
    return result


def _erase_solo(learner: IncrementalLearner, subject: str, start: float) -> OperationReport:
    """A one-class model keeps its samples (``solo``) in place of exemplars: drop the subject's."""
    assert learner.solo is not None
    tags = np.asarray(learner.solo_subjects or [""] * len(learner.solo), dtype=object)
    keep = tags != subject
    if not keep.any():
        raise FailedPreconditionError(
            f"every class of the model has samples of subject {subject!r} only; delete the model"
        )
    learner._reset_scorers()  # the detector's mean is recomputed from the samples kept
    learner.solo = learner.solo[keep]
    learner.solo_subjects = [str(t) for t in tags[keep]]
    return OperationReport(
        "erase", {"subject": subject}, 1, 1, time.perf_counter() - start, exemplars_removed=int((~keep).sum())
    )
