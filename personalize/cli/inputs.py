"""Reading what a command was pointed at: an agent directory (loaded, or locked) and ``--data``.

The data layouts themselves are :mod:`personalize.data.layout`'s; what this module adds is the
command line's manner: optional splits that are missing become a ``note:`` on stderr, and
``--minutes`` errors say which option to change.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from personalize.cli.core import one_line
from personalize.cli.options import check_minutes
from personalize.cli.output import err, note
from personalize.errors import DataError, PersonalizeError, UnknownSpeakerError

if TYPE_CHECKING:  # pragma: no cover
    from personalize.agent import Agent
    from personalize.data.experience import Experience


def check_agent_dir(path: Path) -> None:
    """Raise a clean error unless ``path`` holds an agent (before anything creates it)."""
    from personalize.storage import read_manifest

    read_manifest(path)


def load_agent(path: Path) -> Agent:
    """The agent saved in ``path``."""
    from personalize.agent import Agent

    return Agent.load(path)


@contextmanager
def locked(path: Path, wait: float = 600.0, quiet: bool = False) -> Iterator[None]:
    """Hold the agent's lock; say so on stderr when another process has it first."""
    from personalize.storage import agent_lock

    check_agent_dir(path)
    with ExitStack() as stack:
        try:
            stack.enter_context(agent_lock(path, timeout=0))
        except PersonalizeError:
            if not quiet:
                err.print(
                    f"waiting for another process to finish with {str(path)!r} "
                    f"(up to {wait:.0f} s)…",
                    markup=False,
                )
            stack.enter_context(agent_lock(path, timeout=wait))
        yield


def load_data(data: Path, speaker: str, split: str = "train") -> Experience:
    """One speaker's data from ``--data``, in any layout (see :mod:`personalize.data.layout`)."""
    from personalize.data.layout import load_speaker_data

    return load_speaker_data(data, speaker, split)


def held_out_data(data: Path, speaker: str, explain: bool = False) -> Experience | None:
    """``speaker``'s held-out test data in a data folder or PATS root (None when it has none).

    A PATS root whose test split holds nothing of the speaker gets a note when ``explain``.
    """
    from personalize.data.layout import find_split, is_pats_root

    try:
        return find_split(data, speaker, "test")
    except DataError as error:  # e.g. no interval of the speaker falls in the test split
        if not is_pats_root(data):
            raise
        if explain:
            note(f"no test data for {speaker!r}: {error}")
        return None


def baseline_data(data: Path, speaker: str, explain: bool = False) -> Experience | None:
    """``speaker``'s train split in a data folder or PATS root, for the baselines (None when
    there is none: a folder of test clips alone); with ``explain``, a note says why."""
    from personalize.data.layout import find_split

    try:
        found = find_split(data, speaker, "train")
    except (DataError, UnknownSpeakerError) as error:
        found, why = None, one_line(str(error))
    else:
        why = f"no {speaker}/train folder in {str(data)!r}"
    if found is None and explain:
        note(f"no baselines for {speaker!r}: {why}")
    return found


def take_minutes(exp: Experience, minutes: float, seed: int) -> Experience:
    """A ``minutes`` subset of ``exp`` (0: all of it), with a hint when there is too little."""
    check_minutes(minutes)
    if minutes == 0:
        return exp
    try:
        return exp.subset(minutes=minutes, seed=seed)
    except DataError as error:
        raise DataError(
            f"{error}; pass a smaller --minutes, or --minutes 0 to use all of it"
        ) from None
