"""The sections of the settings tree: one pydantic model per top-level key, with defaults."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hagil_service.learning.embedding.registry import load_embedding
from hagil_service.learning.features import DEFAULT_FEATURES, FeatureSpec
from hagil_service.learning.features.canonical import Invariance
from hagil_service.learning.openset.scores import prior_spaces
from hagil_service.registry.types import RetentionPolicy

MiB = 1024 * 1024
DEFAULT_METRICS_PORT = 9464  # /metrics is on by default, on server.host (loopback unless changed)
METRICS_OFF = ("off", "none", "no", "false", "")


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ServerSettings(_Section):
    host: str = Field("127.0.0.1", description="listen address; 0.0.0.0 or [::] to accept other machines")
    port: int = Field(50051, ge=0, le=65535, description="0 picks a free port")
    grpc_threads: int = Field(64, ge=2, description="RPC handler threads (each open stream holds one)")
    workers: int = Field(
        1,
        ge=1,
        le=64,
        description="serving processes sharing the port (SO_REUSEPORT, Linux), each with its own "
        "models in memory, following the same registry; more than 1 uses more cores, one GIL each",
    )
    grace_seconds: float = Field(
        20.0, ge=0, description="on SIGTERM, how long in-flight calls and training get"
    )
    drain_seconds: float = Field(
        0.5,
        ge=0,
        description="on SIGTERM, how long health says NOT_SERVING while calls are still served, so "
        "load balancers and readiness probes move traffic away first (counted within grace_seconds)",
    )
    reflection: bool = Field(True, description="serve grpc.reflection.v1alpha")
    max_connections: int = Field(
        1000,
        ge=1,
        description="client connections held at once (fewer when the file-descriptor limit leaves less "
        "after fd_reserve); one past the cap is closed at once",
    )
    fd_reserve: int = Field(
        256, ge=16, description="file descriptors never given to client connections (registry, models, logs)"
    )
    handshake_timeout_seconds: float = Field(
        10.0,
        gt=0,
        description="a connection that has not finished its TLS / HTTP/2 handshake by then is closed",
    )
    connection_idle_seconds: float = Field(
        300.0, gt=0, description="a connection with no call for this long is closed (clients reconnect)"
    )
    connection_max_age_seconds: float = Field(
        3600.0, gt=0, description="a connection older than this is asked to go away (load spreads again)"
    )
    connection_age_grace_seconds: float = Field(
        30.0, ge=0, description="how long an aged connection's calls get to finish before it is closed"
    )
    progress_stall_seconds: float = Field(
        10.0,
        gt=0,
        description="health says NOT_SERVING while a lock every model call needs stays held this long "
        "(model calls cannot make progress); SERVING again once it comes free",
    )
    console_port: int | None = Field(
        None, ge=0, le=65535, description="web console and HTTP/JSON API on this port (unset: off; 0: any)"
    )
    console_host: str | None = Field(None, description="address of the console (default: server.host)")


class StorageSettings(_Section):
    kind: Literal["sqlite"] = Field("sqlite", description="catalogue backend (embedded SQLite + files)")
    data_dir: Path = Field(Path("data"), description="registry catalogue and version files")
    retention: RetentionPolicy = Field(default_factory=RetentionPolicy)
    gc_after_commit: bool = Field(False, description="apply the retention policy after every commit")


class RegistrySettings(_Section):
    """Where the registry lives. Unset ``url``: the embedded SQLite + files in ``storage.data_dir``."""

    url: str | None = Field(
        None,
        description="postgresql://USER:PASSWORD@HOST:PORT/DB to share one registry between replicas "
        "(catalogue and version blobs in PostgreSQL); unset: embedded in storage.data_dir",
    )
    pool_size: int = Field(8, ge=1, le=256, description="database connections per replica")
    connect_timeout: float = Field(10.0, gt=0, description="seconds to wait for the database")
    recheck_seconds: float = Field(
        5.0, gt=0, description="safety-net re-check of other replicas' commits (besides LISTEN/NOTIFY)"
    )
    negative_cache_seconds: float = Field(
        2.0,
        ge=0,
        description="a model the registry did not have (or had no version of) is not asked for again "
        "this long (0: ask on every miss); a version committed or seen by the watcher ends it at once",
    )
    lock_timeout: float | None = Field(
        None, gt=0, description="how long a job waits for another replica training the same model"
    )
    replica_name: str | None = Field(
        None, max_length=200, description="this replica's name in the job table (default: host/pid)"
    )
    job_heartbeat_seconds: float = Field(
        2.0, gt=0, description="how often a replica heartbeats its open jobs in the job table"
    )
    job_stale_seconds: float = Field(
        30.0, gt=0, description="an open job not heartbeated this long is marked failed (its replica died)"
    )

    @model_validator(mode="after")
    def _check_url(self) -> RegistrySettings:
        if self.url is not None and not self.url.startswith(("postgresql://", "postgres://")):
            raise ValueError("registry.url must start with postgresql:// (or be unset for SQLite)")
        if self.job_stale_seconds < 3 * self.job_heartbeat_seconds:
            raise ValueError("registry.job_stale_seconds must be at least 3 x job_heartbeat_seconds")
        return self


class BackendSettings(_Section):
    name: str = Field("mediapipe", description="entry point in hagil.landmark_backends")
    params: dict[str, Any] = Field(default_factory=dict)


class OpenSetSettings(_Section):
    """Open-set recognition: answer "unknown" for hands that look like no taught class."""

    enabled: bool = Field(True, description="say 'unknown' below the calibrated known-ness threshold")
    target_tpr: float = Field(
        0.95, gt=0, lt=1, description="share of held-out hands of known classes the threshold accepts"
    )
    spread: float = Field(
        2.0,
        ge=1,
        description="widen the threshold around the held-out median for new people (openset.calibration)",
    )


class TeachingSettings(_Section):
    """Checks AddClass runs on the new samples against the current version before training."""

    on_confusable: Literal["warn", "reject"] = Field(
        "warn", description="new samples that look like an existing class: warn, or fail the job"
    )
    confusable_share: float = Field(
        0.3, gt=0, le=1, description="share of a new class's samples taken for one existing class"
    )


ForgettingRule = Literal["class", "mean"]
FORGETTING_RULES: tuple[str, ...] = get_args(ForgettingRule)
"""The forgetting gate's rules (hagil_service.training.gate.GATE_RULES)."""


AUTO = "auto"
AUTO_EMBEDDING = "hand-v1"
"""The embedding 'auto' picks where the feature fields are its own."""


class ModelSettings(_Section):
    """How a new model learns. Applied when a model is created; its versions then record it."""

    strategy: str = Field(
        AUTO,
        description="entry point in hagil.strategies, or 'auto': 'ncm' (nearest class mean, no training) "
        "on a frozen embedding, else 'icarl'",
    )
    strategy_params: dict[str, Any] = Field(default_factory=dict)
    features: str = DEFAULT_FEATURES
    feature_dims: int = Field(2, ge=2, le=3)
    feature_normalization: Literal["none", "scale"] = "none"
    feature_invariance: str = Field(
        "all",
        description="what the features ignore: 'none', 'all' or '+'-joined mirror (either hand), "
        "rotation (camera roll), scale (distance); features.canonical",
    )
    open_set_score: Literal["prior", "strategy"] = Field(
        "prior",
        description="known-ness: 'prior' (threshold holds for new people from one photo up, "
        "openset.prior) or 'strategy' (the strategy's own score, fitted on held-out hands)",
    )
    open_set_space: str = Field(
        "hand-v1",
        description="with open_set_score 'prior': where known-ness is measured, 'hand-v1' (the shipped "
        "hand-shape embedding: rejects more untaught gestures) or 'features' (the canonical hand's "
        "paper features; versions taught before hand-v1 was the default)",
    )
    embedding: str | None = Field(
        AUTO,
        description="a pretrained hand-shape embedding (hagil.embeddings, e.g. 'hand-v1'), none, or 'auto': "
        "hand-v1 for strategy 'auto' or 'ncm' when the feature fields are its own (the defaults), none "
        "otherwise (e.g. for feature_invariance 'none', a vocabulary that needs the hand)",
    )
    embedding_mode: Literal["frozen", "init"] = Field(
        "frozen",
        description="'frozen': the embedding is the feature extractor under every strategy; "
        "'init': HagilNet's body starts from its weights and is fine-tuned",
    )
    net: dict[str, Any] = Field(default_factory=dict, description="HagilNet fields (hidden, dropout, ...)")
    memory: dict[str, Any] = Field(default_factory=dict, description="exemplar memory fields")
    seed: int = 0
    backend: BackendSettings = Field(default_factory=BackendSettings)
    open_set: OpenSetSettings = Field(default_factory=OpenSetSettings)
    teaching: TeachingSettings = Field(default_factory=TeachingSettings)
    max_forgetting_points: float | None = Field(
        None,
        ge=0,
        description="gate of AddClass/UpdateClass: refuse a version whose old classes lose more than "
        "this many points of held-out accuracy, as forgetting_rule says (off when unset; a request may "
        "set it)",
    )
    forgetting_rule: ForgettingRule = Field(
        "class",
        description="the gate's rule: 'class' refuses when the mean drops by more than "
        "max_forgetting_points or the new classes took more than that percent of one old class's "
        "held-out samples (a confidence bound); 'mean' the mean only (docs/LIFECYCLE.md)",
    )

    @field_validator("feature_invariance")
    @classmethod
    def _known_invariance(cls, v: str) -> str:
        return Invariance.parse(v).name  # raises ValueError naming the unknown word

    @field_validator("open_set_space")
    @classmethod
    def _known_space(cls, v: str) -> str:
        if v not in prior_spaces():
            raise ValueError(f"open_set_space {v!r}: the shipped prior has tables for {prior_spaces()}")
        return v

    def resolved(self) -> ModelSettings:
        """These settings with 'auto' replaced by what it means for the feature fields: the user's
        regime (few photos, any hand, any camera) gets the nearest class mean on hand-v1 (docs/RESULTS.md,
        section 15); a model whose features keep the hand or the camera's roll, iCaRL on them."""
        embedding, strategy = self.embedding, self.strategy
        if embedding == AUTO:
            spec = FeatureSpec.parse(
                self.features, self.feature_dims, self.feature_normalization, self.feature_invariance
            )
            wants = strategy in (AUTO, "ncm")  # an explicit strategy keeps the features it was built on
            embedding = AUTO_EMBEDDING if wants and spec == load_embedding(AUTO_EMBEDDING).spec else None
        if strategy == AUTO:
            strategy = "ncm" if embedding is not None and self.embedding_mode == "frozen" else "icarl"
        if (embedding, strategy) == (self.embedding, self.strategy):
            return self
        return self.model_copy(update={"embedding": embedding, "strategy": strategy})

    def learner_fields(self) -> dict[str, Any]:
        """The fields of ``LearnerConfig`` (validated there, where the strategy is known)."""
        return self.resolved().model_dump(
            exclude={"backend", "open_set", "teaching", "max_forgetting_points", "forgetting_rule"}
        )


class TrainingSettings(_Section):
    isolation: Literal["process", "thread"] = Field(
        "process", description="'process': train in worker processes, so serving keeps its CPU and GIL"
    )
    workers: int = Field(2, ge=1, description="jobs (of different models) that train at the same time")
    torch_threads: int = Field(1, ge=1, description="torch threads per training worker")
    nice: int = Field(10, ge=0, le=19, description="CPU niceness of training workers (process isolation)")
    idle_priority: bool = Field(
        True,
        description="Linux SCHED_IDLE for training workers: Predict preempts training at once (no tail "
        "latency from a running AddClass); under full serving load training waits for spare CPU",
    )
    cpus: Literal["auto", "none"] | list[int] = Field(
        "auto",
        description="CPUs training workers are pinned to: 'auto' = the upper half of the CPUs (none on "
        "one CPU), 'none', or a list of CPU ids; keeps training off the cores serving wakes up on",
    )
    holdout_fraction: float = Field(
        0.2, ge=0.0, lt=1.0, description="share of new samples kept to measure accuracy"
    )


class PredictionSettings(_Section):
    top_k: int = Field(3, ge=1, description="(class, score) pairs per hand when a request says 0")
    max_batch: int = Field(1024, ge=1, description="hands of concurrent calls scored in one forward pass")
    torch_threads: int = Field(1, ge=1, description="torch and BLAS threads of the serving process")
    version_cache: int = Field(4, ge=0, description="non-current versions kept loaded for pinned requests")


class LimitsSettings(_Section):
    max_message_bytes: int = Field(64 * MiB, ge=1024, description="largest request or response")
    max_image_bytes: int = Field(16 * MiB, ge=1)
    max_image_pixels: int = Field(50_000_000, ge=1)
    max_images_per_request: int = Field(2000, ge=1)
    max_landmarks_per_request: int = Field(100_000, ge=1, description="landmark rows (hands) per request")
    max_classes_per_request: int = Field(100, ge=1)
    max_classes_per_model: int = Field(1000, ge=1)
    max_queue_per_model: int = Field(16, ge=1, description="AddClass jobs waiting or running per model")
    max_concurrent_rpcs: int | None = Field(None, ge=1, description="beyond this, RESOURCE_EXHAUSTED")
    max_models: int = Field(1000, ge=1, description="models one server holds; AddClass creating more fails")
    max_jobs_per_server: int = Field(
        64, ge=1, description="AddClass jobs queued or running on the server (each holds its samples)"
    )
    max_note_chars: int = Field(4096, ge=0, description="length of an AddClass or Rollback note")
    max_subject_chars: int = Field(
        128, ge=1, description="length of a subject tag (AddClass, UpdateClass, EraseSubject): a person's id"
    )
    max_smoothing_window: int = Field(
        300, ge=1, description="largest StreamConfig.smoothing_window (frames of history per hand)"
    )
    allow_casefold_duplicate_classes: bool = Field(
        False, description="accept a class name equal to an existing one after case-folding ('A' beside 'a')"
    )
    max_decoded_bytes_per_request: int = Field(
        2048 * MiB, ge=1, description="decoded RGB bytes of all images of one request, from their headers"
    )
    max_decoded_bytes_in_flight: int = Field(
        384 * MiB, ge=1, description="decoded image memory held at once by the whole server (a semaphore)"
    )
    decode_workers: int = Field(
        default_factory=lambda: max(1, (os.cpu_count() or 2) // 2),
        ge=1,
        description="threads that decode images and find hands (default: half the CPUs, so serving "
        "keeps the rest)",
    )
    decode_parallel_per_request: int = Field(
        2, ge=1, description="images of one request decoded at the same time"
    )
    max_streams: int = Field(
        32,
        ge=1,
        description="StreamPredict calls open at once (at most a quarter of server.grpc_threads "
        "is always kept free for health checks and unary calls)",
    )
    max_streams_per_token: int = Field(8, ge=1, description="StreamPredict calls open at once per token")
    max_hands_per_frame: int = Field(
        16,
        ge=1,
        description="landmark rows (hands) in one StreamPredict frame (each keeps a smoothing history)",
    )
    max_answer_bytes_in_flight: int = Field(
        64 * MiB,
        ge=1024,
        description="estimated Predict and StreamPredict answer bytes built at once by the whole server; "
        "beyond, RESOURCE_EXHAUSTED at once. Building an answer holds the GIL: 64 MiB (one answer at the "
        "send limit) kept other callers' p99 at 29 ms under hagil bench abuse, 256 MiB let it reach 87 ms",
    )
    stream_first_message_seconds: float = Field(
        10.0, gt=0, description="a stream that sends nothing this long after opening is cancelled"
    )
    stream_idle_seconds: float = Field(
        60.0, gt=0, description="a stream whose next message takes longer than this is cancelled"
    )


class RerunSettings(_Section):
    """Rerun recording of sampled predictions, accuracy per increment and exemplars."""

    mode: Literal["off", "save", "connect", "serve"] = Field(
        "off", description="save: to `path`; connect: to a viewer at `url`; serve: web viewer on `web_port`"
    )
    path: Path = Field(Path("hagil.rrd"), description="recording file (mode save)")
    url: str = Field("rerun+http://127.0.0.1:9876/proxy", description="viewer to stream to (mode connect)")
    grpc_port: int = Field(9876, ge=1, le=65535, description="in-process Rerun gRPC server (mode serve)")
    web_port: int = Field(9090, ge=1, le=65535, description="web viewer over HTTP (mode serve)")
    sample_every: int = Field(10, ge=1, description="log every Nth Predict / StreamPredict frame")
    queue_size: int = Field(
        64, ge=1, description="sampled predictions waiting to be logged; more are dropped"
    )


class ObservabilitySettings(_Section):
    metrics_port: int | None = Field(
        DEFAULT_METRICS_PORT,
        ge=0,
        le=65535,
        description="Prometheus /metrics on this port, on by default (0: any free port; off: none)",
    )
    metrics_host: str | None = Field(None, description="address of /metrics (default: server.host)")
    metrics_token_env: str | None = Field(
        None, description="environment variable holding a bearer token that /metrics then requires"
    )
    metrics_token_file: Path | None = Field(
        None, description="file holding a bearer token that /metrics then requires"
    )

    @field_validator("metrics_port", mode="before")
    @classmethod
    def _metrics_off(cls, value: Any) -> Any:
        """``off`` (``false`` / ``null`` in YAML, ``off`` in a variable or flag) turns /metrics off."""
        if value is False or (isinstance(value, str) and value.strip().lower() in METRICS_OFF):
            return None
        return value

    def metrics_token(self) -> str | None:
        """The secret /metrics requires, read now (checked like the gRPC tokens); None: open."""
        if self.metrics_token_env is None and self.metrics_token_file is None:
            return None
        from hagil_service.config.security import TokenSettings

        source = TokenSettings(
            name="metrics",
            token_env=self.metrics_token_env,
            token_file=self.metrics_token_file,
            roles=["predict"],
        )
        return source.secret()

    rerun: RerunSettings = Field(default_factory=RerunSettings)
