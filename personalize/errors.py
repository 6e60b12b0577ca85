"""Exceptions raised by personalize.

Every error a user can cause derives from :class:`PersonalizeError`, so the CLI can turn it into
one clear line on stderr instead of a traceback. Messages name the bad value and the fix.
"""

from __future__ import annotations


class PersonalizeError(Exception):
    """Base class of every user-facing error of the SDK."""


class AudioError(PersonalizeError, ValueError):
    """Audio that cannot be turned into features: unreadable, empty, too short, silent, NaN."""


class PoseError(PersonalizeError, ValueError):
    """Pose data of the wrong shape, with NaNs, or with no person in it."""


class DataError(PersonalizeError, ValueError):
    """A data folder or file that does not hold what it should (pairs, splits, speakers)."""


class ConfigError(PersonalizeError, ValueError):
    """An invalid configuration value or an unknown option."""


class UnknownSpeakerError(PersonalizeError, KeyError):
    """A speaker name the agent (or the data) does not know."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable.
        return str(self.args[0]) if self.args else ""


class UnknownStrategyError(PersonalizeError, KeyError):
    """A strategy name that no registry entry or entry point provides."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class AgentStorageError(PersonalizeError, OSError):
    """An agent directory that is missing, corrupt, locked or of an unsupported format."""


class DivergenceError(PersonalizeError, FloatingPointError):
    """A model or a training run that produced NaN or infinite values.

    Raised when a learning run's losses or weights stop being finite (nothing is committed) and
    when a model generates non-finite poses (nothing is returned or written).
    """


class ForgettingWarning(UserWarning):
    """Learning a speaker changes weights that earlier speakers share without rehearsing some
    of them: those speakers may be forgotten (e.g. ``replay`` after ``cdiffgan`` speakers,
    whose memory holds inputs only, or any shared-weight strategy after adapter speakers)."""
