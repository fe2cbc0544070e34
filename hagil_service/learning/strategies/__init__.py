"""Continual-learning strategies: one small base class, plugins found by entry point."""

from hagil_service.learning.strategies.base import Strategy, StrategyParams, TaskContext, TrainStats
from hagil_service.learning.strategies.registry import available_strategies, load_strategy

__all__ = [
    "Strategy",
    "StrategyParams",
    "TaskContext",
    "TrainStats",
    "available_strategies",
    "load_strategy",
]
