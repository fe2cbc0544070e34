"""Hand-landmark feature representations of the HAGIL paper, vectorised over a batch."""

from hagil_service.learning.features.spec import (
    DEFAULT_FEATURES,
    FEATURE_NAMES,
    FeatureExtractor,
    FeatureSpec,
    validate_landmarks,
)

__all__ = ["DEFAULT_FEATURES", "FEATURE_NAMES", "FeatureExtractor", "FeatureSpec", "validate_landmarks"]
