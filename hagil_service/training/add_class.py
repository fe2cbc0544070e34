"""What an AddClass job does once it leaves the queue: extract, split, train, evaluate, commit.

One ``JobWork`` for the job runner; other kinds of job (update, remove, rename, merge, erase a
class) are written the same way: a callable on the job that ends in ``JobRunner.commit``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hagil_service.api.types import AddClassSpec
from hagil_service.common.errors import AlreadyExistsError, InvalidInputError
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset.calibration import (
    HOLDOUT,
    HoldoutSet,
    calibrate_version,
    holdout_from_bytes,
    holdout_subjects_from_bytes,
    holdout_to_bytes,
    split_holdout,
)
from hagil_service.registry import ModelRegistry, VersionMeta, VersionRecord
from hagil_service.registry.registry import LEARNER
from hagil_service.registry.types import AccuracyFigures
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.evaluation import holdout_figures
from hagil_service.serving.input.decoding import extract_samples, report_skipped
from hagil_service.serving.predictor import Predictor
from hagil_service.training.confusability import Confusable, check_confusable, confusable
from hagil_service.training.gate import check_gate
from hagil_service.training.jobs import Job
from hagil_service.training.runner import JobRunner
from hagil_service.training.workers import TrainRequest

log = logging.getLogger("hagil.service")
Tags = dict[str, list[str]]


def unpack_holdout(raw: bytes | None) -> tuple[HoldoutSet, Tags]:
    """A version's held-out samples and their subject tags (both empty where it stored none)."""
    if raw is None:
        return {}, {}
    return holdout_from_bytes(raw), holdout_subjects_from_bytes(raw)


def read_holdout(registry: ModelRegistry, record: VersionRecord) -> tuple[HoldoutSet, Tags]:
    """``unpack_holdout`` of the version's HOLDOUT artifact, read from the registry."""
    has = HOLDOUT in record.artifacts
    return unpack_holdout(registry.read_artifact(record, HOLDOUT) if has else None)


def holdout_fraction(settings: HagilSettings, spec: AddClassSpec) -> float:
    """The request's held-out fraction, or the server's default where it names none."""
    if spec.holdout_fraction is None:
        return settings.training.holdout_fraction
    return spec.holdout_fraction


def dry_run_note(figures: AccuracyFigures) -> str:
    """What a validate-only job reports in place of a commit."""
    overall = "n/a" if figures.overall is None else f"{figures.overall:.1%}"
    return f"dry run: held-out accuracy {overall}; nothing committed"


def version_meta(
    learner: IncrementalLearner, parent_version: int, figures: AccuracyFigures, **fields: Any
) -> VersionMeta:
    """The metadata of a version trained or edited from ``parent_version``, as far as the
    learner itself tells it; ``fields`` add what the job knows (timings, extra, note)."""
    return VersionMeta(
        kind="train",
        parent_version=parent_version,
        class_names=list(learner.class_names),
        tasks=[list(t) for t in learner.tasks],
        strategy=learner.config.strategy,
        strategy_params=learner.strategy.params.model_dump(mode="json"),
        features=learner.feature_spec.name,
        feature_dims=learner.feature_spec.dims,
        feature_normalization=learner.feature_spec.normalization,
        accuracy=figures,
        **fields,
    )


def learner_config(settings: HagilSettings, model_id: str) -> dict[str, Any]:
    """The learner config a new model starts from; INVALID_ARGUMENT if the settings are bad."""
    fields = settings.model_settings(model_id).learner_fields()
    try:
        config = LearnerConfig.model_validate(fields)
    except Exception as exc:
        raise InvalidInputError(f"config for model {model_id!r} is invalid: {exc}") from None
    IncrementalLearner(config)  # the strategy exists and accepts its parameters
    return config.model_dump(mode="json")


@dataclass(eq=False)  # jobs compare and hash their work by identity
class ModelWork:
    """What the work of a job on a model's versions reaches (AddClassWork, jobs.LifecycleWork)."""

    settings: HagilSettings
    cache: VersionCache
    predictor: Predictor  # backends
    runner: JobRunner


class AddClassWork(ModelWork):
    """Teaches ``job.spec``'s classes to the model's current version (or its base model)."""

    def __call__(self, job: Job) -> VersionRecord | None:
        t0 = time.perf_counter()
        spec = job.spec
        registry = self.cache.registry
        current = self.cache.current(spec.model_id)
        base_holdout: HoldoutSet = {}
        base_tags: Tags = {}
        parent_model = ""
        if current is not None:
            base_record: VersionRecord | None = current.record
            expect, base_classes = current.version, current.class_names
        elif spec.base_model_id:
            base_record = self.cache.serving(spec.base_model_id, spec.base_version).record
            expect, base_classes = 0, base_record.class_names
            parent_model = spec.base_model_id
        else:
            base_record, expect, base_classes = None, 0, []
        for c in spec.classes:  # a job queued before this one may have taught it meanwhile
            if c.name in base_classes:
                raise AlreadyExistsError(f"model {spec.model_id!r} already has class {c.name!r}")
        if base_record is not None:
            base_bytes: bytes | None = registry.read_artifact(base_record, LEARNER)
            base_holdout, base_tags = read_holdout(registry, base_record)
            config: dict[str, Any] = {}
            dims = base_record.feature_dims
        else:
            base_bytes = None
            config = learner_config(self.settings, spec.model_id)
            dims = int(config["feature_dims"])

        # 1. landmarks from images
        images_total = sum(len(c.images) for c in spec.classes)
        backend = self.predictor.backend_for(spec.model_id) if images_total else None
        done = [0]

        def extracted(n: int) -> None:
            done[0] += n
            if done[0] == images_total or done[0] % max(1, images_total // 20) == 0:
                job.emit("extracting", images_done=done[0], images_total=images_total)

        if images_total:
            job.emit("extracting", images_done=0, images_total=images_total)
        samples: dict[str, np.ndarray] = {}
        no_hand: dict[str, int] = {}
        job.deadline.check("extracting landmarks")  # the caller may have left while it was queued
        for c in spec.classes:
            bad: list[tuple[int, str]] | None = [] if spec.skip_unreadable else None
            arr, missing = extract_samples(
                backend, c, dims, self.predictor.decoder, extracted, job.deadline, bad
            )
            if missing:
                no_hand[c.name] = missing
            if bad:
                report_skipped(job, c.name, bad, done[0], images_total)
            if arr is None:
                raise InvalidInputError(
                    f"class {c.name!r}: no hand found in any of its {len(c.images)} images"
                    + (f" ({len(bad)} unreadable)" if bad else "")
                )
            samples[c.name] = arr

        # 1b. confusability: what the current version takes the new samples for (open set)
        model_cfg = self.settings.model_settings(spec.model_id)
        before: list[Confusable] = []
        if current is not None and current.class_names:
            before = confusable(current.learner, samples, "before")
            teaching = model_cfg.teaching
            warnings = check_confusable(before, teaching.confusable_share, teaching.on_confusable)
            if warnings:
                job.emit("extracting", message="; ".join(warnings))

        # 2. held-out split, then training (in a worker process by default)
        fraction = holdout_fraction(self.settings, spec)
        seed = (base_record.version if base_record else 0) * 7919 + len(base_classes)
        train, held = split_holdout(samples, fraction, np.random.default_rng(seed))
        note = ""
        if no_hand:
            note = "no hand found in " + ", ".join(f"{n} image(s) of {k!r}" for k, n in no_hand.items())
        if not self.runner.training_worker_free():
            note = "; ".join(filter(None, [note, "waiting for a free training worker"]))
        job.deadline.check("training")  # the last step a caller who left can still save
        job.emit("training", epoch=0, epochs=0, message=note)
        subject = {c.name: c.subject for c in spec.classes if c.subject}
        tags = {n: [subject[n]] * len(train[n]) for n in subject} or None
        result = self.runner.train(
            TrainRequest(base_bytes, config, train, subjects=tags),
            progress=lambda e, n, loss: job.emit("training", epoch=e, epochs=n, loss=loss),
        )

        # 3. accuracy on the held-out samples of every class the new version knows
        job.emit("evaluating")
        learner = IncrementalLearner.from_bytes(result.learner)
        holdout = {k: v for k, v in base_holdout.items() if k in learner.class_names}
        holdout.update(held)
        figures = heldout_accuracy(learner, holdout, list(samples))
        held_tags = {k: v for k, v in base_tags.items() if k in holdout}
        held_tags.update({n: [subject.get(n, "")] * len(v) for n, v in held.items()})
        rows = check_gate(job, self.settings, base_bytes, learner, holdout, exclude=set(samples))
        after = confusable(learner, held, "after", exclude=True)
        if spec.validate_only:
            looks = "; ".join(
                f"{c.new_class!r} looks like {c.existing!r} ({c.share:.0%})" for c in before + after
            )
            job.emit(
                "validated",
                message=dry_run_note(figures) + (f"; {looks}" if looks else ""),
                forgetting=rows,
            )
            return None
        # open set: the "unknown" threshold, fitted on the same held-out samples, stored in the learner
        open_set = calibrate_version(learner, holdout, model_cfg.open_set)
        learner_bytes = learner.to_bytes()

        # 4. commit and swap
        report = result.report
        meta = version_meta(
            learner,
            base_record.version if base_record else 0,
            figures,
            parent_model_id=parent_model,
            new_classes=list(samples),
            backend=self.predictor.backend_settings(spec.model_id).name if images_total else "",
            backend_version=str(getattr(backend, "version", "")) if images_total else "",
            train_seconds=float(report["train_seconds"]),
            total_seconds=time.perf_counter() - t0,
            epochs=int(report["epochs"]),
            train_samples=int(report["samples"]),
            note=spec.note,
            extra={
                "job_id": job.id,
                "samples_per_class": {k: int(len(v)) for k, v in samples.items()},
                "holdout_per_class": {k: int(len(v)) for k, v in held.items()},
                "images_without_hand": no_hand,
                "operation": "add",
                "arguments": {"classes": list(samples)},
                "open_set": open_set,
                "confusable": [c.to_dict() for c in before + after],
            },
        )
        artifacts = {LEARNER: learner_bytes, HOLDOUT: holdout_to_bytes(holdout, held_tags)}
        record = self.runner.commit(spec.model_id, meta, artifacts, expect, learner)
        log.info(
            "model %s: version %d committed (+%s) in %.1f s, held-out accuracy %s",
            spec.model_id,
            record.version,
            ", ".join(samples),
            record.total_seconds,
            "n/a" if figures.overall is None else f"{figures.overall:.1%}",
        )
        return record


def heldout_accuracy(
    learner: IncrementalLearner, holdout: HoldoutSet, new_classes: list[str]
) -> AccuracyFigures:
    """The accuracy figures stored with a version, from its held-out samples."""
    names = learner.class_names
    index = {n: i for i, n in enumerate(names)}
    dims = learner.feature_spec.dims
    parts = [(index[k], v) for k, v in holdout.items() if k in index and len(v) and v.shape[2] >= dims]
    if not parts or learner.is_one_class:  # accuracy over one class means nothing: see open_set
        return holdout_figures(np.zeros(0, np.int64), np.zeros(0, np.int64), names, new_classes)
    x = np.concatenate([v[:, :, :dims] for _, v in parts])
    true = np.concatenate([np.full(len(v), i, np.int64) for i, v in parts])
    pred = learner.scores(x).argmax(axis=1)
    return holdout_figures(true, pred, names, new_classes)
