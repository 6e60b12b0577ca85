"""The command line of ``torchrun … -m personalize.parallel``: one speaker group a rank.

Every rank plans the same jobs (one per speaker folder, sorted by name) and learns every
``WORLD_SIZE``-th of them into a pack in the shared ``--packs`` folder; with ``--merge``, rank 0
imports all packs into the agent once every rank has passed the final barrier. The learning is
:mod:`personalize.parallel`; ``personalize add-speakers`` is the one-machine form.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

import typer

from personalize.cli.options import AgentDir, seed_option
from personalize.cli.standalone import standalone_app

PROG = "python -m personalize.parallel"

app = standalone_app("Learn adapter speaker packs, one group a rank.")


@app.callback(invoke_without_command=True)
def learn_packs_command(
    agent_dir: AgentDir,
    data: Annotated[Path, typer.Option(help="A folder of speaker folders (each SPEAKER/train/).")],
    packs: Annotated[Path, typer.Option(help="Shared folder for the packs.")],
    iterations: Annotated[
        int | None, typer.Option(help="Adapter iterations (default: the strategy's).")
    ] = None,
    minutes: Annotated[
        float | None, typer.Option(help="Minutes of each speaker's data (default: all).")
    ] = None,
    seed: Annotated[int, seed_option("Subset and training seed.", panel=None)] = 0,
    merge: Annotated[
        bool, typer.Option("--merge", help="Rank 0 merges the packs at the end.")
    ] = False,
) -> None:
    """Learn adapter speaker packs, one speaker group per rank of a torchrun job."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    settings: dict[str, Any] = {"seed": seed}
    if iterations is not None:
        settings["iterations"] = iterations
    from personalize import parallel, strategies

    strategies.make_strategy("adapter", **settings)  # every rank: settings before any data
    jobs = parallel.plan_jobs(agent_dir, data, packs, minutes=minutes, **settings)
    if merge:
        parallel.check_new_speakers(agent_dir, [job.speaker for job in jobs])
    mine = jobs[rank::world]
    for job in mine:
        parallel.learn_pack(job)
        print(f"rank {rank}: wrote {job.pack}", flush=True)
    if world > 1:
        dist.barrier()
    if merge and rank == 0:
        from personalize.agent import Agent
        from personalize.storage import agent_lock

        with agent_lock(Path(agent_dir)):
            records = Agent.load(agent_dir).import_speakers([j.pack for j in jobs])
        print(f"merged {len(records)} speakers: {', '.join(r.name for r in records)}")
    if world > 1:
        dist.destroy_process_group()
