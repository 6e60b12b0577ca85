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

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from personalize.data.experience import Experience
from personalize.errors import ConfigError, PersonalizeError

RESULT_NAME = "result.json"


def _parse_override(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set expects KEY=VALUE (a ModelConfig field), got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return key, parsed


def build_parser() -> argparse.ArgumentParser:
    """The command-line arguments of :func:`main`."""
    parser = argparse.ArgumentParser(
        prog="python -m personalize.distributed",
        description="Pretrain a source gesture model, distributed when launched by torchrun.",
    )
    parser.add_argument("--out", required=True, help="folder for config.json, model and stats")
    data = parser.add_mutually_exclusive_group()
    data.add_argument("--data", help="a speaker folder of clip pairs (e.g. data/noah/train)")
    data.add_argument(
        "--synthetic-seed", type=int, default=0,
        help="seed of the synthetic source speaker used when --data is not given (default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--source-minutes", type=float, default=20.0,
        help="minutes of synthetic source training data (default 20, the corpus default)",
    )  # fmt: skip
    parser.add_argument(
        "--validation",
        help="held-out speaker folder scored at the end (with --data; synthetic data is "
        "scored on its own test clips)",
    )
    parser.add_argument("--speaker", help="speaker name (default: from the folder)")
    parser.add_argument("--preset", default="cpu", help="model preset: cpu or paper")
    parser.add_argument("--iterations", type=int, default=None, help="default: the preset's")
    parser.add_argument("--batch-size", type=int, default=32, help="global batch (default 32)")
    parser.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate")
    parser.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a ModelConfig field (JSON value), e.g. --set hidden=64; repeatable",
    )  # fmt: skip
    parser.add_argument("--device", default=None, help="default: CUDA when present, else CPU")
    return parser


def load_data(args: argparse.Namespace) -> tuple[Experience, Experience | None]:
    """The training experience (and validation) named by the arguments."""
    if args.data:
        from personalize.data import load_speaker_dir

        train = load_speaker_dir(args.data, speaker=args.speaker)
        val = load_speaker_dir(args.validation, speaker=train.speaker) if args.validation else None
        return train, val
    from personalize import synthetic

    style = synthetic.speaker_styles(args.synthetic_seed, num_targets=1)[0]
    test_minutes = min(2.5, max(0.5, args.source_minutes / 4))
    source = synthetic.synthesize_speaker(
        style, seed=args.synthetic_seed, index=0, train_minutes=args.source_minutes,
        test_minutes=test_minutes, clip_seconds=min(30.0, args.source_minutes * 60),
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


def run(args: argparse.Namespace):
    """Pretrain as the arguments say; rank 0 saves. Returns the :class:`PretrainResult`."""
    import torch.distributed as torch_dist

    from personalize.training import Distributed, pretrain

    overrides = dict(_parse_override(item) for item in args.overrides)
    _init_process_group(args.device)
    dist = Distributed.from_env()
    try:
        train, validation = load_data(args)
        result = pretrain(
            train, preset=args.preset, iterations=args.iterations, batch_size=args.batch_size,
            lr=args.lr, seed=args.seed, validation=validation, device=args.device,
            progress=sys.stderr.isatty(), dist=dist, **overrides,
        )  # fmt: skip
        if dist.rank == 0:
            out = Path(args.out)
            result.model.save_pretrained(out, stats=result.stats)
            summary = {
                "world_size": dist.world_size,
                "speakers": result.speakers,
                "iterations": result.iterations,
                "batch_size": args.batch_size,
                "seed": args.seed,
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``python -m personalize.distributed`` (under ``torchrun`` or alone)."""
    args = build_parser().parse_args(argv)
    try:
        run(args)
    except PersonalizeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
