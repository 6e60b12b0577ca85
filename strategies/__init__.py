"""Learning strategies, one module per method (SPEC 5), resolved by name.

The folder is installed as ``personalize.strategies``::

    from personalize.strategies import get_strategy, available
    get_strategy("cdiffgan")

Why that name: a top-level ``strategies`` package is shadowed by any folder of that name in a
user's project (``strategies/`` is a common name), which would break the SDK from the inside.
The folder stays at the top of the repository, as the design lays it out, and setuptools maps
it into the ``personalize`` namespace (``package-dir`` in pyproject.toml). The old top-level
name still imports, as a deprecated alias of the same modules (never a second copy, so the
registry stays one).
"""

if __name__ == "strategies":  # imported by its old name: alias the real package, warn once
    import importlib as _importlib
    import sys as _sys
    import warnings as _warnings

    _warnings.warn(
        "`import strategies` is deprecated; use `from personalize import strategies` "
        "(the same modules)",
        DeprecationWarning,
        stacklevel=2,
    )
    _real = _importlib.import_module("personalize.strategies")
    for _name, _module in list(_sys.modules.items()):
        if _name.startswith("personalize.strategies."):
            _sys.modules["strategies." + _name.removeprefix("personalize.strategies.")] = _module
    _sys.modules["strategies"] = _real
else:
    # Built-in strategies register themselves on import.
    from personalize.strategies import finetune  # noqa: F401, I001
    from personalize.strategies import joint, mergan_jtr, mergan_ra, minegan, replay  # noqa: F401
    from personalize.strategies import adapter, cdiffgan, diffgan  # noqa: F401
    from personalize.strategies.base import (
        LearningContext,
        SpeakerMemory,
        Strategy,
        StrategyConfig,
        StrategyOutcome,
    )
    from personalize.strategies.registry import (
        ENTRY_POINT_GROUP,
        available,
        get_strategy,
        make_strategy,
        register,
    )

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
