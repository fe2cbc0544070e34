"""Records of the registry: what a version is, what a model is, and the retention policy."""

from __future__ import annotations

import re
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from hagil_service.common.errors import InvalidInputError

# Used with fullmatch: re.match with "$" would also accept a final "\n".
_MODEL_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
VersionKind = Literal["train", "rollback", "import"]


def validate_model_id(model_id: str) -> str:
    """Model ids name files and URLs: 1-64 of letters, digits, '_', '.', '-', starting alphanumeric."""
    if not isinstance(model_id, str) or not _MODEL_ID.fullmatch(model_id):
        raise InvalidInputError(
            f"bad model id {model_id!r}: use 1-64 letters, digits, '_', '.' or '-', "
            "starting with a letter or digit"
        )
    return model_id


class AccuracyFigures(BaseModel):
    """Accuracy (fractions in [0, 1]) on the held-out samples of every class a version knows.

    ``None`` means there was nothing to measure (no held-out samples of that kind).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    overall: float | None = None
    new_classes: float | None = None
    old_classes: float | None = None
    per_class: dict[str, float] = Field(default_factory=dict)
    samples: int = 0


class VersionMeta(BaseModel):
    """What the committer knows about a version; the registry adds number, time and hashes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: VersionKind = "train"
    parent_model_id: str = ""
    parent_version: int = 0
    class_names: list[str] = Field(default_factory=list)
    new_classes: list[str] = Field(default_factory=list)
    tasks: list[list[str]] = Field(default_factory=list)
    strategy: str = ""
    strategy_params: dict[str, Any] = Field(default_factory=dict)
    features: str = ""
    feature_dims: int = 2
    feature_normalization: str = "none"
    backend: str = ""
    backend_version: str = ""
    train_seconds: float = 0.0
    total_seconds: float = 0.0
    epochs: int = 0
    train_samples: int = 0
    accuracy: AccuracyFigures = Field(default_factory=AccuracyFigures)
    note: str = ""
    extra: dict[str, Any] = Field(default_factory=dict)


class VersionRecord(VersionMeta):
    """An immutable, committed version."""

    model_id: str
    version: int
    created_at: float  # seconds since the epoch (UTC)
    content_hash: str  # "sha256:<hex>" of the "learner" artifact
    size_bytes: int  # all artifacts together
    artifacts: dict[str, str] = Field(default_factory=dict)  # artifact name -> blob hash


class ModelRecord(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    model_id: str
    current_version: int  # 0: none yet
    num_versions: int
    created_at: float
    updated_at: float


class RetentionPolicy(BaseModel):
    """Which versions ``gc`` keeps. The current version is always kept.

    A version is kept when it is among the ``keep_last`` newest of its model, or younger than
    ``keep_within_days`` (when set). Files that no version references are removed once they are older
    than ``orphan_grace_seconds`` (younger ones may belong to a commit in progress). Rows of jobs that
    ended (committed, validated, failed, cancelled) more than ``keep_jobs_days`` ago are pruned; open
    jobs are never touched.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    keep_last: int = Field(20, ge=1, description="newest versions kept per model")
    keep_within_days: float | None = Field(None, gt=0, description="also keep versions younger than this")
    orphan_grace_seconds: float = Field(3600.0, ge=0, description="age before an orphan file goes")
    keep_jobs_days: float | None = Field(
        30.0, gt=0, description="finished job rows older than this are pruned (None: kept forever)"
    )
