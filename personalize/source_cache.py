"""The pretrained source model, cached in a folder next to the key it was made with.

Pretraining the source model is the slow part of the demo, the benchmark and the bench
scripts, and each needs the same model again on its next run. One folder holds one source
agent (written by :meth:`Agent.save`) and a ``source-key.json``: the :class:`SourceKey`, every
setting that changes the model. A folder whose key differs is stale and is pretrained again;
a folder is written whole or not at all (:func:`personalize.storage.atomic_directory`).

Where the folder lives is the caller's choice: the demo and the bench scripts keep theirs
under :func:`cache_root`, the benchmark in its run folder's ``source/``.

    key = SourceKey(corpus={"seed": 0}, iterations=200, keep_inputs_minutes=0)
    agent, pretrained = cached_source(cache_root() / "my-source", key, lambda: Agent.pretrain(...))
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from personalize.errors import ConfigError, PersonalizeError
from personalize.storage import atomic_directory

if TYPE_CHECKING:  # pragma: no cover
    from personalize.agent import Agent

KEY_FILE = "source-key.json"
"""The key of the cached model, inside its folder."""

KEY_FORMAT = 1
"""Version of :data:`KEY_FILE`; a key of another version never matches."""


def cache_root() -> Path:
    """Where source models are cached by default (``$PERSONALIZE_CACHE`` wins over
    ``~/.cache/personalize``)."""
    env = os.environ.get("PERSONALIZE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "personalize"


@dataclass(frozen=True)
class SourceKey:
    """Everything that changes a pretrained source model: two models with equal keys are the
    same model (pretraining is deterministic for a seed)."""

    corpus: dict[str, Any] = field(default_factory=dict)
    """The synthetic corpus's ``make_corpus`` arguments as given (``seed`` and sizes), or empty
    for data on disk."""
    generator_version: int | None = None
    """:data:`personalize.synthetic.GENERATOR_VERSION` for a synthetic corpus (a new
    generator makes another corpus), None for data on disk."""
    data: str | None = None
    """A PATS root or speaker-folder data dir; None for the synthetic corpus."""
    speaker: str | None = None
    """The source speaker (None: the corpus's source)."""
    preset: str = "cpu"
    iterations: int | None = None
    """Pretraining iterations (None: the preset's schedule)."""
    seed: int = 0
    """Seed of pretraining."""
    keep_inputs_minutes: float = 0.0
    """Minutes of the source speaker's inputs the agent keeps (:meth:`Agent.pretrain`)."""
    defaults: dict[str, Any] = field(default_factory=dict)
    """The library's defaults the model was made with: the preset's model config and the
    pretraining loop's settings (:func:`pretraining_defaults`, filled in when left empty). A
    release that changes a default (e.g. the decoder's mixture) makes every older cached
    model stale, where the settings above would still match (issue 11 met one such model)."""

    def __post_init__(self) -> None:
        if not self.defaults:
            object.__setattr__(self, "defaults", pretraining_defaults(self.preset, self.seed))

    def to_json(self) -> dict[str, Any]:
        """The JSON stored in :data:`KEY_FILE`."""
        return {"kind": "personalize-source", "format": KEY_FORMAT, **asdict(self)}


def pretraining_defaults(preset: str, seed: int = 0) -> dict[str, Any]:
    """The preset's model config and :func:`~personalize.training.pretrain_config`'s loop
    settings (iterations aside: the key has its own) as JSON."""
    from personalize.model.config import preset_config
    from personalize.training import pretrain_config

    loop = pretrain_config(preset=preset, seed=seed).model_dump(mode="json")
    loop.pop("iterations", None)
    return {"model": preset_config(preset).model_dump(mode="json"), "loop": loop}


def read_key(path: str | Path) -> dict[str, Any] | None:
    """The key stored in a source folder, or None when it has none (or an unreadable one)."""
    try:
        value = json.loads((Path(path) / KEY_FILE).read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def _normalised(value: dict[str, Any]) -> str:
    return json.dumps(value, sort_keys=True)


def matches(path: str | Path, key: SourceKey, *, unkeyed: bool = False) -> bool:
    """Whether ``path`` holds a source agent made with ``key``.

    Args:
        path: the cache folder.
        key: the settings wanted.
        unkeyed: also accept an agent folder with no key file (one written before the cache
            recorded its key, where the folder's name or its run's config says what it is).
    """
    path = Path(path)
    if not (path / "manifest.json").is_file():
        return False
    stored = read_key(path)
    if stored is None:
        return unkeyed and not (path / KEY_FILE).exists()
    wanted = key.to_json()
    if "defaults" not in stored:
        # Keys written before they recorded the defaults: their models were made after the
        # last change of a default the key did not cover, so the other settings decide.
        wanted.pop("defaults")
    return _normalised(stored) == _normalised(wanted)


def refuse_other_source(path: str | Path, key: SourceKey, *, what: str, fix: str) -> None:
    """Refuse a run folder's source made with settings other than ``key``.

    A run folder keeps its source in ``source/`` so that a rerun resumes; a source of other
    settings would make cells that are not the run's configuration. A folder with no key file
    (a run made before keys were recorded) passes: its run's config says what it is.

    Raises:
        ConfigError: naming ``what`` is in ``path`` and how to ``fix`` it.
    """
    if read_key(path) is not None and not matches(path, key):
        raise ConfigError(f"{path} holds {what} pretrained with other settings; {fix}")


def load_source(
    path: str | Path, key: SourceKey, *, device: str | None = None, unkeyed: bool = False
) -> Agent | None:
    """The source agent cached at ``path``, or None when it is absent, stale or unreadable.

    The agent commits into ``path`` until it is saved elsewhere: callers that teach it
    something save it to their own folder first.
    """
    from personalize.agent import Agent

    if not matches(path, key, unkeyed=unkeyed):
        return None
    try:
        return Agent.load(path, device=device)
    except (OSError, ValueError, PersonalizeError):
        return None


def _write_key(folder: Path, key: SourceKey) -> None:
    (folder / KEY_FILE).write_text(json.dumps(key.to_json(), indent=2, sort_keys=True) + "\n")


def store_source(path: str | Path, key: SourceKey, saved: str | Path) -> None:
    """Copy a saved agent folder into the cache folder ``path`` with its key (whole or not at
    all; an earlier model there is replaced). The agent keeps committing to ``saved``.

    Raises:
        OSError: if the folder cannot be written.
    """
    with atomic_directory(path, replace=True) as tmp:
        shutil.copytree(saved, tmp, dirs_exist_ok=True, ignore=shutil.ignore_patterns(".lock"))
        _write_key(tmp, key)


def cached_source(
    path: str | Path,
    key: SourceKey,
    pretrain: Callable[[], Agent],
    *,
    device: str | None = None,
    unkeyed: bool = False,
) -> tuple[Agent, bool]:
    """The source agent of ``key`` from ``path``, pretrained and stored there on a miss.

    Args:
        path: the cache folder (created; a stale model there is replaced).
        key: every setting that changes the model.
        pretrain: makes the model on a miss (called at most once).
        device: where the loaded agent lives (default: :meth:`Agent.load`'s).
        unkeyed: accept a folder with no key file (see :func:`matches`).

    Returns:
        ``(agent, pretrained)``: the agent loaded from ``path`` (it commits there until saved
        elsewhere) and whether it was pretrained now.
    """
    from personalize.agent import Agent

    agent = load_source(path, key, device=device, unkeyed=unkeyed)
    if agent is not None:
        return agent, False
    fresh = pretrain()
    with atomic_directory(path, replace=True) as tmp:
        fresh.save(tmp)
        _write_key(tmp, key)
    return Agent.load(path, device=device), True
