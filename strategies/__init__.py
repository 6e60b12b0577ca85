"""Learning strategies, one module per method (SPEC 5), resolved by name.

from strategies import get_strategy, available
get_strategy("cdiffgan")
"""

# Built-in strategies register themselves on import.
from strategies import finetune  # noqa: E402, F401, I001
from strategies import joint, mergan_jtr, mergan_ra, minegan, replay  # noqa: E402, F401, I001
from strategies import adapter, cdiffgan, diffgan  # noqa: E402, F401, I001
from strategies.base import (
    LearningContext,
    SpeakerMemory,
    Strategy,
    StrategyConfig,
    StrategyOutcome,
)
from strategies.registry import ENTRY_POINT_GROUP, available, get_strategy, make_strategy, register

__all__ = [
    "ENTRY_POINT_GROUP",
    "LearningContext",
    "SpeakerMemory",
    "Strategy",
    "StrategyConfig",
    "StrategyOutcome",
    "available",
    "get_strategy",
    "make_strategy",
    "register",
]
