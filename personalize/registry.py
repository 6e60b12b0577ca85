"""The speaker registry: who the agent knows, and how it learned them (SPEC 4)."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from personalize.errors import ConfigError, UnknownSpeakerError

_NAME = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9_.\- ]{0,62}[A-Za-z0-9_.\-])?")
"""A whole name (``fullmatch``): no control character, no trailing newline or space."""


def validate_speaker_name(name: str) -> str:
    """Return ``name`` if usable as a speaker name, else raise :class:`ConfigError`.

    Names are 1-64 characters of letters, digits, ``_ . - `` and spaces, start with a letter
    or digit, do not end with a space, and contain no path separators or control characters
    (the whole name must match: a trailing newline is refused).
    """
    if not isinstance(name, str) or not name.strip():
        raise ConfigError("speaker name must be a non-empty string")
    if "/" in name or "\\" in name or name in {".", ".."}:
        raise ConfigError(f"speaker name {name!r} contains a path separator")
    if not _NAME.fullmatch(name):
        raise ConfigError(
            f"speaker name {name!r} is invalid: use 1-64 letters, digits, '_', '.', '-' or "
            "spaces, starting with a letter or digit and not ending with a space"
        )
    return name


def name_key(name: str) -> str:
    """What two names that look alike share: case folded, runs of whitespace as one space,
    no leading or trailing whitespace (``"Oliver "`` and ``"oliver"`` have the same key)."""
    return " ".join(name.split()).casefold()


_STORED_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\- ]{0,63}$")
"""The rule before whole-name matching (``re.match`` with ``$`` also let one trailing newline
through, and trailing spaces were allowed): registries written then still load, so such a
speaker can still be used, forgotten or erased. New names follow :func:`validate_speaker_name`."""


def _stored_name(name: str) -> str:
    if isinstance(name, str) and _STORED_NAME.match(name):
        return name
    return validate_speaker_name(name)


class SpeakerRecord(BaseModel):
    """One known speaker."""

    model_config = ConfigDict(extra="forbid")

    name: str
    row: int
    """Row of the style-embedding table."""
    learned_at: str = Field(default_factory=lambda: datetime.now(UTC).isoformat())
    strategy: str
    """``pretrain`` for source speakers, else the strategy that learned the speaker."""
    strategy_config: dict[str, Any] = Field(default_factory=dict)
    data_seconds: float = 0.0
    """Duration of the data the speaker was learned from."""
    metrics: dict[str, float] = Field(default_factory=dict)
    """Held-out scores: at learning time, or when last re-scored (``scored_at``)."""
    scored_at: str | None = None
    """When ``metrics`` were measured (ISO 8601, UTC), set by :meth:`Agent.rescore`. None
    until a re-score (and in every record written before this field existed): the scores are
    then those of learning time, and :attr:`scored` falls back to ``learned_at``."""
    memory_kind: str = "nothing"
    """What is kept of this speaker's data: ``nothing``, ``inputs`` or ``real data``."""
    memory_bytes: int = 0
    adapter_bytes: int = 0
    """Size of the speaker's private adapter (0 when the speaker lives in shared weights)."""
    data_source: str = ""
    license: str = ""
    """Free-text license / consent note for the speaker's data."""
    data_quality: list[dict[str, Any]] = Field(default_factory=list, max_length=1000)
    """Quality reports of the data, one per source file, where the data was extracted (e.g.
    ``personalize add-speaker --video``: frames with a body and with each hand, the longest
    gap, the mean confidence); empty for data that came as poses."""

    @field_validator("name")
    @classmethod
    def _valid_name(cls, v: str) -> str:
        return _stored_name(v)

    @property
    def scored(self) -> str:
        """When ``metrics`` were measured: ``scored_at``, else ``learned_at``."""
        return self.scored_at or self.learned_at


class Registry(BaseModel):
    """The ordered list of speaker records (learning order)."""

    model_config = ConfigDict(extra="forbid")

    speakers: list[SpeakerRecord] = Field(default_factory=list)

    def names(self) -> list[str]:
        return [s.name for s in self.speakers]

    def __contains__(self, name: str) -> bool:
        return any(s.name == name for s in self.speakers)

    def get(self, name: str) -> SpeakerRecord:
        """The record of ``name``.

        Raises:
            UnknownSpeakerError: listing the known speakers.
        """
        for record in self.speakers:
            if record.name == name:
                return record
        known = ", ".join(self.names()) or "none"
        similar = self.lookalike(name) if isinstance(name, str) else None
        hint = f"did you mean {similar!r}? " if similar else ""
        raise UnknownSpeakerError(
            f"speaker {name!r} is unknown; {hint}known speakers: {known} "
            "(list them with `personalize speakers AGENT_DIR`)"
        )

    def lookalike(self, name: str) -> str | None:
        """The known speaker whose name differs from ``name`` only by case or whitespace
        (None when there is none, or when ``name`` itself is known)."""
        key = name_key(name)
        for record in self.speakers:
            if record.name != name and name_key(record.name) == key:
                return record.name
        return None

    def check_new_name(self, name: str) -> str:
        """Refuse ``name`` for a new speaker if it is invalid or looks like a known one.

        Raises:
            ConfigError: naming the existing speaker it could be mistaken for.
        """
        validate_speaker_name(name)
        similar = self.lookalike(name)
        if similar is not None:
            raise ConfigError(
                f"speaker name {name!r} differs from the known speaker {similar!r} only by case "
                f"or spaces; use {similar!r} (with --replace to learn it again) or a distinct name"
            )
        return name

    def add(self, record: SpeakerRecord, replace: bool = False) -> None:
        """Append ``record``; a duplicate name needs ``replace=True``; a name that differs
        from a known one only by case or whitespace is refused (:meth:`check_new_name`)."""
        self.check_new_name(record.name)
        if record.name in self:
            if not replace:
                raise ConfigError(
                    f"speaker {record.name!r} already exists; pass replace=True "
                    "(--replace) to learn it again"
                )
            self.speakers = [s for s in self.speakers if s.name != record.name]
        self.speakers.append(record)

    def remove(self, name: str) -> SpeakerRecord:
        record = self.get(name)
        self.speakers = [s for s in self.speakers if s.name != name]
        return record
