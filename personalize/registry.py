"""The speaker registry: who the agent knows, and how it learned them (SPEC 4)."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from personalize.errors import ConfigError, UnknownSpeakerError

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\- ]{0,63}$")


def validate_speaker_name(name: str) -> str:
    """Return ``name`` if usable as a speaker name, else raise :class:`ConfigError`.

    Names are 1-64 characters of letters, digits, ``_ . - `` and spaces, start with a letter
    or digit, and contain no path separators.
    """
    if not isinstance(name, str) or not name.strip():
        raise ConfigError("speaker name must be a non-empty string")
    if "/" in name or "\\" in name or name in {".", ".."}:
        raise ConfigError(f"speaker name {name!r} contains a path separator")
    if not _NAME.match(name):
        raise ConfigError(
            f"speaker name {name!r} is invalid: use 1-64 letters, digits, '_', '.', '-' or "
            "spaces, starting with a letter or digit"
        )
    return name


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
    """Held-out scores at learning time."""
    memory_kind: str = "nothing"
    """What is kept of this speaker's data: ``nothing``, ``inputs`` or ``real data``."""
    memory_bytes: int = 0
    adapter_bytes: int = 0
    """Size of the speaker's private adapter (0 when the speaker lives in shared weights)."""
    data_source: str = ""
    license: str = ""
    """Free-text license / consent note for the speaker's data."""

    @field_validator("name")
    @classmethod
    def _valid_name(cls, v: str) -> str:
        return validate_speaker_name(v)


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
        raise UnknownSpeakerError(
            f"speaker {name!r} is unknown; known speakers: {known} "
            "(list them with `personalize speakers AGENT_DIR`)"
        )

    def add(self, record: SpeakerRecord, replace: bool = False) -> None:
        """Append ``record``; a duplicate name needs ``replace=True``."""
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
