"""Fine-tuning on new data only: the lower bound that shows what forgetting looks like."""

from __future__ import annotations

from hagil_service.learning.strategies import Strategy, StrategyParams


class FinetuneParams(StrategyParams):
    pass


class Finetune(Strategy):
    """Fine-tuning on the new classes only, no exemplars: the lower bound."""

    name = "finetune"
    Params = FinetuneParams
    uses_memory = False
