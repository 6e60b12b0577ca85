"""One registry resolves strategy names for the Agent, the CLI and the benchmark.

Built-in strategies register with :func:`register`; third-party packages add theirs through the
entry-point group ``personalize.strategies`` (the entry point names a :class:`Strategy`
subclass; its registered name is the entry point's name).
"""

from __future__ import annotations

from importlib.metadata import entry_points

from personalize.strategies.base import Strategy
from pydantic import ValidationError

from personalize.errors import ConfigError, UnknownStrategyError
from personalize.training import settings_error

ENTRY_POINT_GROUP = "personalize.strategies"

_REGISTRY: dict[str, type[Strategy]] = {}
_entry_points_loaded = False


def register(cls: type[Strategy]) -> type[Strategy]:
    """Class decorator: make a strategy available under ``cls.name``."""
    if not cls.name:
        raise ConfigError(f"strategy class {cls.__name__} has no name")
    existing = _REGISTRY.get(cls.name)
    if existing is not None and existing is not cls:
        raise ConfigError(f"strategy name {cls.name!r} is already taken by {existing.__name__}")
    _REGISTRY[cls.name] = cls
    return cls


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in _REGISTRY:
            continue
        cls = ep.load()
        if not (isinstance(cls, type) and issubclass(cls, Strategy)):
            raise ConfigError(
                f"entry point {ep.name!r} ({ep.value}) is not a personalize Strategy subclass"
            )
        if cls.name != ep.name:
            cls = type(cls.__name__, (cls,), {"name": ep.name})
        _REGISTRY[ep.name] = cls


def available() -> dict[str, type[Strategy]]:
    """Every registered strategy by name (built-ins first, then entry points)."""
    _load_entry_points()
    return dict(_REGISTRY)


def get_strategy(name: str) -> type[Strategy]:
    """The strategy class registered as ``name``.

    Raises:
        UnknownStrategyError: naming the known strategies.
    """
    strategies = available()
    if name not in strategies:
        raise UnknownStrategyError(
            f"unknown strategy {name!r}; available: {', '.join(sorted(strategies))} "
            "(see `personalize strategies`)"
        )
    return strategies[name]


def make_strategy(name: str, **settings) -> Strategy:
    """Instantiate a strategy by name with validated settings.

    Raises:
        UnknownStrategyError: for an unknown name.
        ConfigError: for unknown or invalid settings, listing the valid ones.
    """
    cls = get_strategy(name)
    try:
        return cls(cls.Config(**settings))
    except ValidationError as error:
        raise settings_error(error, f"strategy {name!r}", cls.Config.model_fields) from None
    except ConfigError:
        raise
    except ValueError as err:  # a third-party config's own check
        valid = ", ".join(sorted(cls.Config.model_fields))
        raise ConfigError(
            f"invalid settings for strategy {name!r}: {err}\nvalid settings: {valid}"
        ) from None
