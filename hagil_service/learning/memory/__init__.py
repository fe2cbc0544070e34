"""Exemplar memory and the selection rules that fill it."""

from hagil_service.learning.memory.exemplars import (
    ExemplarMemory,
    MemoryConfig,
    herding_select,
    random_select,
)

__all__ = ["ExemplarMemory", "MemoryConfig", "herding_select", "random_select"]
