"""How a learner takes a pretrained embedding (``LearnerConfig.embedding``), and the check on load.

With an embedding the features are the embedding's own (its feature spec, canonical pose included):
the config's feature fields must be left at their defaults or name the same spec. ``frozen`` makes
the embedding the extractor, so HagilNet and every strategy train on its outputs; ``init`` keeps
the features and starts HagilNet's body from the embedding's weights. A version records the
embedding's name and weights hash, and never loads with other weights under that name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError
from hagil_service.learning.embedding import EmbeddedFeatures, Embedding, load_embedding
from hagil_service.learning.features import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec

if TYPE_CHECKING:
    from hagil_service.learning.learner.records import LearnerConfig


def _feature_fields_agree(cfg: LearnerConfig, spec: FeatureSpec) -> bool:
    mine = FeatureSpec.parse(
        cfg.features, cfg.feature_dims, cfg.feature_normalization, cfg.feature_invariance
    )
    default = (cfg.features, cfg.feature_dims, cfg.feature_normalization, cfg.feature_invariance) == (
        DEFAULT_FEATURES,
        2,
        "none",
        "none",
    )
    return default or mine == spec


def embedding_input(
    cfg: LearnerConfig,
) -> tuple[Embedding, FeatureSpec, FeatureExtractor | EmbeddedFeatures, int]:
    """(embedding, feature spec, extractor, HagilNet input width) for ``cfg.embedding``."""
    assert cfg.embedding is not None
    emb = load_embedding(cfg.embedding)
    if not _feature_fields_agree(cfg, emb.spec):
        raise InvalidInputError(
            f"embedding {cfg.embedding!r} takes the features {emb.spec.name} on {emb.spec.dims} coordinates, "
            f"invariance {emb.spec.invariance.name}: leave features, feature_dims, feature_normalization "
            "and feature_invariance at their defaults, or set them to these"
        )
    if cfg.embedding_mode == "frozen":
        return emb, emb.spec, EmbeddedFeatures(emb), emb.dims
    if (
        tuple(cfg.net.hidden) != tuple(emb.net_config.hidden)
        or cfg.net.batch_norm != emb.net_config.batch_norm
    ):
        raise InvalidInputError(
            f"embedding_mode 'init' starts HagilNet's body from {cfg.embedding!r}, whose body is "
            f"{list(emb.net_config.hidden)} with batch_norm={emb.net_config.batch_norm}; "
            f"net.hidden={list(cfg.net.hidden)}, batch_norm={cfg.net.batch_norm} does not match"
        )
    return emb, emb.spec, FeatureExtractor(emb.spec), emb.spec.size


def check_embedding(embedding: Embedding | None, recorded: dict[str, Any] | None) -> None:
    """Refuse a state whose recorded embedding is not the one installed now (or is missing)."""
    if recorded is None and embedding is None:
        return
    if recorded is None or embedding is None:
        raise InvalidInputError("a learner state's embedding record does not match its config")
    if recorded.get("weights_sha256") != embedding.weights_hash or recorded.get("name") != embedding.name:
        raise FailedPreconditionError(
            f"this version was trained on embedding {recorded.get('name')!r} with weights "
            f"{str(recorded.get('weights_sha256'))[:16]}, but the installed {embedding.name!r} has weights "
            f"{embedding.weights_hash[:16]}: its scores would be meaningless; install the embedding it was "
            "trained with, or teach the model again"
        )
