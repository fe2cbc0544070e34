"""The incremental learner: network, memory, strategy and class names as one object."""

from hagil_service.learning.learner.incremental import (
    IncrementalLearner,
    LearnerConfig,
    Prediction,
    TaskReport,
)

__all__ = ["IncrementalLearner", "LearnerConfig", "Prediction", "TaskReport"]
