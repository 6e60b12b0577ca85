"""Speaker packs: one adapter speaker as a portable file.

A pack is one safetensors file: the speaker's adapter tensors, and in the file's metadata
(key ``personalize.card``) a JSON :class:`SpeakerCard` naming the speaker, the fingerprint of
the base model the adapter was learned on, the adapter's shape, the data duration, the metrics
and the licence/consent note. Reading a pack never unpickles anything.

A pack fits only an agent whose shared generator has the same fingerprint
(:func:`check_base`). :class:`SpeakerPacksMixin` gives the Agent its adapter-speaker methods:
``export_speaker`` writes a pack, ``import_speaker``/``import_speakers`` read them (all or
none), ``blend_speakers`` mixes two adapter speakers.

Learning many packs in parallel (worker processes or a torchrun job) is
:mod:`personalize.parallel`; its names (``add_speakers``, ``PackJob``, ``learn_pack``,
``plan_jobs``, ``learn_packs``, ``main``) are still importable from here, deprecated, and
``python -m personalize.packs`` still runs its command line.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import torch
from pydantic import BaseModel, ConfigDict, Field
from safetensors.torch import save as save_safetensors

from personalize.errors import AgentStorageError, ConfigError
from personalize.model import GestureModel
from personalize.model.adapters import SpeakerAdapter, base_fingerprint
from personalize.registry import Registry, SpeakerRecord, validate_speaker_name
from personalize.storage import atomic_write

CARD_KEY = "personalize.card"
"""The safetensors metadata key holding the card's JSON."""

PACK_FORMAT_VERSION = 2
"""Newest pack format this library reads and writes. 1: LoRA deltas and the style row (every
pack before issue 16); 2: also shift deltas (``shift.*`` tensors: biases and norm scales).
A pack without shift deltas is still written as version 1, so older libraries read it."""


class SpeakerCard(BaseModel):
    """The JSON card of a speaker pack."""

    model_config = ConfigDict(extra="forbid")

    format: str = "personalize-speaker-pack"
    format_version: int = Field(1, ge=1)
    speaker: str
    base_fingerprint: str
    rank: int
    blocks: list[str]
    alpha: float
    data_seconds: float = 0.0
    metrics: dict[str, float] = Field(default_factory=dict)
    license: str = ""
    data_source: str = ""
    learned_at: str = ""
    strategy_config: dict[str, Any] = Field(default_factory=dict)


def card_for(record: SpeakerRecord, adapter: SpeakerAdapter, fingerprint: str) -> SpeakerCard:
    """The card of an adapter speaker, from its registry record and adapter."""
    return SpeakerCard(
        format_version=2 if adapter.shift_targets else 1,
        speaker=record.name,
        base_fingerprint=fingerprint,
        rank=adapter.rank,
        blocks=adapter.blocks,
        alpha=adapter.alpha,
        data_seconds=record.data_seconds,
        metrics=record.metrics,
        license=record.license,
        data_source=record.data_source,
        learned_at=record.learned_at,
        strategy_config=record.strategy_config,
    )


def write_pack(path: str | Path, card: SpeakerCard, adapter: SpeakerAdapter) -> Path:
    """Write ``adapter`` with ``card`` as a pack at ``path`` (atomically)."""
    path = Path(path)
    data = save_safetensors(adapter.tensors(), metadata={CARD_KEY: card.model_dump_json()})
    atomic_write(path, data)
    return path


def read_pack(path: str | Path) -> tuple[SpeakerCard, dict[str, torch.Tensor]]:
    """The card and tensors of a speaker pack (never unpickles).

    Raises:
        AgentStorageError: for a missing, corrupt or foreign file.
    """
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise AgentStorageError(f"speaker pack {str(path)!r} does not exist")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # noqa: BLE001 - safetensors raises several types
        raise AgentStorageError(f"{path} is not a safetensors speaker pack: {err}") from None
    if CARD_KEY not in meta:
        raise AgentStorageError(f"{path} has no speaker card; it is not a personalize pack")
    try:
        card = SpeakerCard.model_validate_json(meta[CARD_KEY])
    except ValueError as err:
        raise AgentStorageError(f"{path} has an invalid speaker card: {err}") from None
    if card.format_version > PACK_FORMAT_VERSION:
        raise AgentStorageError(
            f"{path} is a version {card.format_version} speaker pack; this library reads "
            f"versions 1 to {PACK_FORMAT_VERSION}: upgrade personalize to import it"
        )
    return card, tensors


def check_base(path: str | Path, card: SpeakerCard, fingerprint: str) -> None:
    """Refuse a pack made for another base model than the one of ``fingerprint``.

    Raises:
        ConfigError: naming both fingerprints.
    """
    if card.base_fingerprint != fingerprint:
        raise ConfigError(
            f"pack {str(path)!r} was made for another base model (fingerprint "
            f"{card.base_fingerprint[:12]}…, this agent's base is {fingerprint[:12]}…); "
            "import it into an agent that shares its source model"
        )


def adapter_from_pack(
    path: str | Path,
    card: SpeakerCard,
    tensors: dict[str, torch.Tensor],
    generator: torch.nn.Module,
    row: int,
) -> SpeakerAdapter:
    """The pack's adapter on ``generator`` at style row ``row`` (in eval mode).

    Raises:
        AgentStorageError: if the tensors do not fit the generator.
    """
    try:
        adapter = SpeakerAdapter.from_tensors(
            generator, row, tensors, card.rank, card.blocks, card.alpha
        )
    except ConfigError as err:
        raise AgentStorageError(f"pack {str(path)!r} does not fit this model: {err}") from None
    return adapter.eval()


def record_from_pack(
    card: SpeakerCard, name: str, row: int, adapter: SpeakerAdapter
) -> SpeakerRecord:
    """The registry record of a pack's speaker imported as ``name`` at ``row``.

    ``learned_at`` is the import time; the card's scores were measured when the speaker was
    learned in the exporting agent, so ``scored_at`` says that (``personalize speakers``).
    """
    return SpeakerRecord(
        name=name, row=row, strategy="adapter", strategy_config=card.strategy_config,
        data_seconds=card.data_seconds, metrics=card.metrics, data_source=card.data_source,
        license=card.license, adapter_bytes=adapter.nbytes,
        scored_at=card.learned_at or None,
    )  # fmt: skip


class SpeakerPacksMixin:
    """The agent's operations on adapter speakers: packs (export, import) and blends.

    Mixed into :class:`~personalize.agent.Agent` (as diffusers mixes its LoRA loaders into
    pipelines). Every change goes through the agent's one transaction: it commits a new version
    or, on any error, leaves the agent as it was.
    """

    model: GestureModel
    registry: Registry
    adapters: dict[str, SpeakerAdapter]
    _transaction: Callable[[str], AbstractContextManager[None]]

    def export_speaker(self, name: str, path: str | Path) -> Path:
        """Write an adapter speaker as a pack: one safetensors file with a JSON card.

        The card (in the file's metadata) names the speaker, the base-model fingerprint, the
        rank and blocks, the data duration, the metrics and the licence/consent note
        (:mod:`personalize.packs`).

        Raises:
            ConfigError: if the speaker was not learned with the ``adapter`` strategy.
        """
        record = self.registry.get(name)
        adapter = self.adapters.get(name)
        if adapter is None:
            raise ConfigError(
                f"speaker {name!r} lives in the shared weights ({record.strategy}); only "
                "speakers learned with strategy='adapter' can be exported as packs"
            )
        card = card_for(record, adapter, base_fingerprint(self.model.generator))
        return write_pack(path, card, adapter)

    def import_speaker(
        self, path: str | Path, *, name: str | None = None, replace: bool = False
    ) -> SpeakerRecord:
        """Add the speaker of a pack made by :meth:`export_speaker` for the same base model.

        Args:
            path: the pack file.
            name: the name to import it as (default: the card's).
            replace: replace a speaker of that name.

        Raises:
            AgentStorageError: if the file is not a valid pack.
            ConfigError: if the pack was made for another base model, or the name is taken.
        """
        return self._import_packs([(path, name)], replace)[0]

    def import_speakers(
        self, paths: Sequence[str | Path], *, replace: bool = False
    ) -> list[SpeakerRecord]:
        """Import several packs as one new version: all of them, or (on any error) none.

        Raises:
            AgentStorageError, ConfigError: naming the first pack that cannot be imported;
                the agent is then unchanged.
        """
        return self._import_packs([(p, None) for p in paths], replace)

    def _import_packs(
        self, packs: Sequence[tuple[str | Path, str | None]], replace: bool
    ) -> list[SpeakerRecord]:
        mine = base_fingerprint(self.model.generator)
        read: list[tuple[Path, str, SpeakerCard, dict[str, torch.Tensor]]] = []
        for path, name in packs:
            card, tensors = read_pack(path)
            check_base(path, card, mine)
            read.append((Path(path), validate_speaker_name(name or card.speaker), card, tensors))
        names = [name for _, name, _, _ in read]
        for path, name, _, _ in read:
            if names.count(name) > 1:
                raise ConfigError(f"speaker {name!r} is in more than one of the packs")
            if name in self.registry and not replace:
                raise ConfigError(
                    f"speaker {name!r} of {str(path)!r} already exists; pass replace=True "
                    "to import it again"
                )
        work = self.model.clone()
        records = []
        with self._transaction(f"import {', '.join(names)}"):
            for path, name, card, tensors in read:
                row = work.add_speaker("mean")
                adapter = adapter_from_pack(path, card, tensors, work.generator, row)
                record = record_from_pack(card, name, row, adapter)
                self.registry.add(record, replace=replace)
                self.adapters[name] = adapter
                records.append(record)
            self.model = work
        return records

    def blend_speakers(self, name: str, first: str, second: str, weight: float = 0.5):
        """A new speaker whose style interpolates two adapter speakers' (exactly, in weights).

        ``weight`` 0 gives ``first``, 1 gives ``second``; the blend is (1 − w)·ΔW₁ + w·ΔW₂ on
        every adapted weight and the same mix of the two style rows.
        """
        if not 0.0 <= weight <= 1.0:
            raise ConfigError(f"blend weight must be in [0, 1], got {weight}")
        a, b = (self.adapters.get(s) for s in (first, second))
        for speaker, adapter in ((first, a), (second, b)):
            self.registry.get(speaker)
            if adapter is None:
                raise ConfigError(f"speaker {speaker!r} has no adapter; blend adapter speakers")
        validate_speaker_name(name)
        if name in self.registry:
            raise ConfigError(f"speaker {name!r} already exists")
        work = self.model.clone()
        row = work.add_speaker("mean")
        mix = a.blended(b, weight, row)
        record = SpeakerRecord(
            name=name, row=row, strategy="adapter",
            strategy_config={"blend": [first, second], "weight": weight, "rank": mix.rank,
                             "blocks": mix.blocks, "alpha": mix.alpha},
            data_source=f"blend of {first} and {second}", adapter_bytes=mix.nbytes,
        )  # fmt: skip
        with self._transaction(f"blend {name}"):
            self.registry.add(record)
            self.adapters[name] = mix
            self.model = work
        return record


_MOVED = ("PackJob", "learn_pack", "plan_jobs", "learn_packs", "add_speakers", "main")


def __getattr__(name: str) -> Any:
    # The parallel runner lived here before the pack format did (issue 14).
    if name in _MOVED:
        warnings.warn(
            f"personalize.packs.{name} moved to personalize.parallel.{name}",
            DeprecationWarning,
            stacklevel=2,
        )
        from personalize import parallel

        return getattr(parallel, name)
    raise AttributeError(f"module 'personalize.packs' has no attribute {name!r}")


__all__ = [
    "CARD_KEY",
    "SpeakerCard",
    "SpeakerPacksMixin",
    "adapter_from_pack",
    "card_for",
    "check_base",
    "read_pack",
    "record_from_pack",
    "write_pack",
]


if __name__ == "__main__":  # `python -m personalize.packs` (and torchrun) as before
    import sys

    from personalize.parallel import main

    sys.exit(main())
