"""Learning many adapter speakers in parallel, on one machine or across a torchrun job.

Adapters are independent: each speaker is learned from the same frozen base, so N speakers are
N independent jobs that each write a speaker pack (:mod:`personalize.packs`, the format); the
packs are then merged into the agent under its lock, all or nothing
(:meth:`Agent.import_speakers <personalize.agent.Agent.import_speakers>`). Names the agent
already knows are refused before anything is learned.

One machine, K worker processes::

    personalize add-speakers AGENT_DIR --data DIR --workers 4

Several machines (or ranks), one speaker group per rank, packs written to a shared folder and
merged by rank 0 once every rank is done::

    torchrun --nnodes 2 --nproc_per_node 8 -m personalize.parallel AGENT_DIR --data DIR \\
        --packs SHARED/packs --merge

(Ranks only synchronize at the end through a ``torch.distributed`` barrier; gloo suffices.
``-m personalize.packs`` runs the same command line, as it did before this module existed.)
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from personalize.errors import ConfigError, DataError
from personalize.threads import available_cores


@dataclass(frozen=True)
class PackJob:
    """One speaker to learn into a pack."""

    agent_dir: str
    data_dir: str
    speaker: str
    pack: str
    minutes: float | None = None
    license: str = ""
    settings: tuple[tuple[str, Any], ...] = ()
    threads: int = 1


def learn_pack(job: PackJob) -> str:
    """Learn one speaker with ``adapter`` from the agent's base and write its pack."""
    from personalize.agent import Agent
    from personalize.data.speaker_dir import load_speaker
    from personalize.threads import configure_threads

    configure_threads(job.threads)
    agent = Agent.load(job.agent_dir, device="cpu")
    agent.path = None  # learn in memory: the agent directory is only changed by the merge
    experience = load_speaker(job.data_dir, job.speaker, "train")
    if job.minutes:
        experience = experience.subset(minutes=job.minutes, seed=dict(job.settings).get("seed", 0))
    agent.learn_speaker(
        job.speaker, experience, strategy="adapter", license=job.license, **dict(job.settings)
    )
    agent.export_speaker(job.speaker, job.pack)
    return job.pack


def check_new_speakers(agent_dir: str | Path, names: Sequence[str]) -> None:
    """Refuse, before anything is learned, names that are invalid or that the agent knows.

    Reads only the agent's manifest (no weights). The merge would refuse them anyway, but only
    after every adapter was trained.

    Raises:
        ConfigError: naming the invalid or known speakers.
        AgentStorageError: if ``agent_dir`` is not a readable agent.
    """
    from personalize.registry import validate_speaker_name
    from personalize.storage import read_manifest

    for name in names:
        validate_speaker_name(name)
    known = read_manifest(Path(agent_dir)).current.registry.names()
    taken = [n for n in names if n in known]
    if taken:
        raise ConfigError(f"the agent already knows {', '.join(taken)}; nothing was learned")


def plan_jobs(
    agent_dir: str | Path,
    data_dir: str | Path,
    packs_dir: str | Path,
    speakers: Sequence[str] | None = None,
    *,
    minutes: float | None = None,
    license: str = "",
    workers: int = 1,
    **settings,
) -> list[PackJob]:
    """One job per speaker folder of ``data_dir`` (or the named ``speakers``), sorted by name."""
    from personalize.data.speaker_dir import list_speakers

    names = sorted(speakers) if speakers else sorted(list_speakers(data_dir))
    if not names:
        raise DataError(f"no speaker folders in {str(data_dir)!r}")
    threads = max(1, available_cores() // max(1, workers))
    packs_dir = Path(packs_dir)
    packs_dir.mkdir(parents=True, exist_ok=True)
    return [
        PackJob(str(agent_dir), str(data_dir), name, str(packs_dir / f"{name}.safetensors"),
                minutes, license, tuple(sorted(settings.items())), threads)
        for name in names
    ]  # fmt: skip


def learn_packs(jobs: Sequence[PackJob], workers: int = 1) -> list[str]:
    """Run ``jobs`` with ``workers`` processes (1: in this process); returns the pack paths."""
    if workers <= 1:
        return [learn_pack(job) for job in jobs]
    from personalize.workers import process_pool

    with process_pool(workers) as pool:
        return list(pool.map(learn_pack, jobs))


def add_speakers(
    agent_dir: str | Path,
    data_dir: str | Path,
    *,
    workers: int = 1,
    packs_dir: str | Path | None = None,
    speakers: Sequence[str] | None = None,
    **settings,
):
    """Learn every speaker of ``data_dir`` (or the named ``speakers``) as an adapter, in
    parallel, and merge them into the agent as one new version.

    Returns:
        The new registry records, in name order.

    Raises:
        ConfigError: before any training, if a name is invalid or already known to the agent.
    """
    import tempfile

    from personalize.agent import Agent
    from personalize.storage import agent_lock

    with tempfile.TemporaryDirectory(prefix="packs-") as tmp:
        jobs = plan_jobs(agent_dir, data_dir, packs_dir or tmp, speakers, workers=workers,
                         **settings)  # fmt: skip
        check_new_speakers(agent_dir, [job.speaker for job in jobs])
        packs = learn_packs(jobs, workers)
        with agent_lock(Path(agent_dir)):
            agent = Agent.load(agent_dir)
            return agent.import_speakers(packs)


def main(argv: Sequence[str] | None = None) -> int:
    """``torchrun … -m personalize.parallel``: each rank learns its share of the speakers.

    Returns the exit code (errors are one ``error:`` line and exit 1, as in ``personalize``).
    The command line is :mod:`personalize.cli.ranks`, imported here so that this module, which
    spawned workers and ``add-speakers`` import, does not load the CLI.
    """
    from personalize.cli.ranks import PROG, app
    from personalize.cli.standalone import run_standalone

    return run_standalone(app, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
