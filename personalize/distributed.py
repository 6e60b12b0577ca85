"""Distributed pretraining entry point for ``torchrun`` (SPEC 8).

Pretrains a source model under DistributedDataParallel: every rank draws the same global batch
from an identically seeded sampler and trains on its share of the rows, so the result matches
one process with the same seed and global batch up to floating-point noise. Gloo is used on CPU
and NCCL on CUDA (see :meth:`personalize.training.Distributed.from_env`). Rank 0 writes the
model with :meth:`GestureModel.save_pretrained` and a ``result.json``.

Two CPU processes on one machine::

    OMP_NUM_THREADS=1 python -m torch.distributed.run --nproc_per_node=2 --standalone \\
        -m personalize.distributed --out runs/source --synthetic-seed 0 --iterations 1000

A speaker folder (``<clip>.wav`` + ``<clip>.npz`` pairs, SPEC 9) instead of synthetic data::

    torchrun --nproc_per_node=4 -m personalize.distributed --out runs/noah \\
        --data data/noah/train --validation data/noah/test --preset paper

The same command without ``torchrun`` runs one process.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from personalize.cli.options import DATA, OUTPUT, TRAINING, parse_settings, seed_option
from personalize.cli.standalone import run_standalone, standalone_app
from personalize.data.experience import Experience

RESULT_NAME = "result.json"
PROG = "python -m personalize.distributed"

app = standalone_app("Pretrain a source gesture model, distributed when launched by torchrun.")


def load_data(
    data: str | Path | None = None,
    *,
    validation: str | Path | None = None,
    speaker: str | None = None,
    synthetic_seed: int = 0,
    source_minutes: float = 20.0,
) -> tuple[Experience, Experience | None]:
    """The training experience and the validation one: a speaker folder, else synthetic data.

    Synthetic data is the corpus's source speaker for ``synthetic_seed`` with
    ``source_minutes`` of training clips, validated on its own test clips.
    """
    if data:
        from personalize.data import load_speaker_dir

        train = load_speaker_dir(data, speaker=speaker)
        val = load_speaker_dir(validation, speaker=train.speaker) if validation else None
        return train, val
    from personalize import synthetic

    style = synthetic.speaker_styles(synthetic_seed, num_targets=1)[0]
    test_minutes = min(2.5, max(0.5, source_minutes / 4))
    source = synthetic.synthesize_speaker(
        style, seed=synthetic_seed, index=0, train_minutes=source_minutes,
        test_minutes=test_minutes, clip_seconds=min(30.0, source_minutes * 60),
    )  # fmt: skip
    return source.train, source.test


def _init_process_group(device: str | None) -> None:
    """Join the torchrun job: NCCL with one GPU per local rank, gloo on CPU (``--device cpu``)."""
    import os

    import torch
    import torch.distributed as torch_dist

    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or torch_dist.is_initialized():
        return
    use_cuda = torch.cuda.is_available() and (device is None or device.startswith("cuda"))
    if use_cuda:
        # Bind this process to its GPU before NCCL creates its communicators.
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    torch_dist.init_process_group(backend="nccl" if use_cuda else "gloo")


def run(
    out: str | Path,
    *,
    data: str | Path | None = None,
    synthetic_seed: int = 0,
    source_minutes: float = 20.0,
    validation: str | Path | None = None,
    speaker: str | None = None,
    preset: str = "cpu",
    iterations: int | None = None,
    batch_size: int = 32,
    lr: float = 5e-4,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    device: str | None = None,
):
    """Pretrain (distributed under torchrun); rank 0 saves to ``out``.

    ``overrides`` are :class:`~personalize.model.ModelConfig` fields. Returns the
    :class:`~personalize.training.PretrainResult`.
    """
    import torch.distributed as torch_dist

    from personalize.training import Distributed, pretrain

    _init_process_group(device)
    dist = Distributed.from_env()
    try:
        train, val = load_data(
            data, validation=validation, speaker=speaker, synthetic_seed=synthetic_seed,
            source_minutes=source_minutes,
        )  # fmt: skip
        result = pretrain(
            train, preset=preset, iterations=iterations, batch_size=batch_size, lr=lr,
            seed=seed, validation=val, device=device, progress=sys.stderr.isatty(), dist=dist,
            **(overrides or {}),
        )  # fmt: skip
        if dist.rank == 0:
            out = Path(out)
            result.model.save_pretrained(out, stats=result.stats)
            summary = {
                "world_size": dist.world_size,
                "speakers": result.speakers,
                "iterations": result.iterations,
                "batch_size": batch_size,
                "seed": seed,
                "seconds": result.seconds,
                "validation": result.validation,
                "baseline": result.baseline,
                "d_steps": sum(1 for h in result.history if h["d_step"]),
                "g_steps": sum(1 for h in result.history if not h["d_step"]),
            }
            (out / RESULT_NAME).write_text(json.dumps(summary, indent=2, sort_keys=True))
        if dist.enabled:
            torch_dist.barrier()
        return result
    finally:
        if dist.enabled and torch_dist.is_initialized():
            torch_dist.destroy_process_group()


@app.callback(invoke_without_command=True)
def pretrain_command(
    out: Annotated[
        Path,
        typer.Option(
            help="Folder for config.json, the model and its stats.", rich_help_panel=OUTPUT
        ),
    ],
    data: Annotated[
        Path | None,
        typer.Option(
            help="A speaker folder of clip pairs (e.g. data/noah/train).", rich_help_panel=DATA
        ),
    ] = None,
    synthetic_seed: Annotated[
        int | None,
        typer.Option(
            help="Seed of the synthetic source speaker used when --data is not given (default 0).",
            show_default=False,
            rich_help_panel=DATA,
        ),
    ] = None,
    source_minutes: Annotated[
        float,
        typer.Option(
            help="Minutes of synthetic source training data (the corpus default).",
            rich_help_panel=DATA,
        ),
    ] = 20.0,
    validation: Annotated[
        Path | None,
        typer.Option(
            help="Held-out speaker folder scored at the end (with --data; synthetic "
            "data is scored on its own test clips).",
            rich_help_panel=DATA,
        ),
    ] = None,
    speaker: Annotated[
        str | None,
        typer.Option(help="Speaker name (default: from the folder).", rich_help_panel=DATA),
    ] = None,
    preset: Annotated[
        str, typer.Option(help="Model preset: cpu or paper.", rich_help_panel=TRAINING)
    ] = "cpu",
    iterations: Annotated[
        int | None,
        typer.Option(help="Training iterations (default: the preset's).", rich_help_panel=TRAINING),
    ] = None,
    batch_size: Annotated[
        int, typer.Option(help="The global batch, over all ranks.", rich_help_panel=TRAINING)
    ] = 32,
    lr: Annotated[float, typer.Option(help="Adam learning rate.", rich_help_panel=TRAINING)] = 5e-4,
    seed: Annotated[int, seed_option("Training seed.")] = 0,
    overrides: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            rich_help_panel=TRAINING,
            help="Override a ModelConfig field (JSON value), e.g. --set hidden=64; repeatable.",
        ),
    ] = None,
    device: Annotated[
        str | None, typer.Option(help="Default: CUDA when present, else CPU.")
    ] = None,
) -> None:
    """Pretrain a source gesture model, distributed when launched by torchrun."""
    if data is not None and synthetic_seed is not None:
        raise typer.BadParameter("not allowed with --data", param_hint="--synthetic-seed")
    run(out, data=data, synthetic_seed=synthetic_seed or 0, source_minutes=source_minutes,
        validation=validation, speaker=speaker, preset=preset, iterations=iterations,
        batch_size=batch_size, lr=lr, seed=seed, overrides=parse_settings(overrides),
        device=device)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m personalize.distributed`` (under ``torchrun`` or alone): the exit code."""
    return run_standalone(app, argv, PROG)


if __name__ == "__main__":
    sys.exit(main())
