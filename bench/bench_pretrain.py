"""Pretraining the default source model: wall time and held-out quality.

Pretrains the ``cpu`` preset with the default schedule (1000 iterations, batch 32, lr 5e-4,
L_adv weight 0.1) on the default synthetic source speaker of ``synthetic.make_corpus(seed=0)``
(20 minutes), then scores it on the speaker's held-out test clips next to the constant
mean-pose baseline (the source mean, which every model should beat on PCK and FID).

    python bench/bench_pretrain.py                       # about 5 min on 2 idle cores
    python bench/bench_pretrain.py --json out.json --out agents/source

Every 250 iterations the loss means are printed, so a log shows the course of training.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from personalize import Agent, synthetic
from personalize import training as T
from personalize.agent import SOURCE_KEEP_INPUTS_MINUTES


class _Log(T.LoopPlugin):
    """Prints the mean generator and discriminator losses every ``every`` iterations."""

    def __init__(self, every: int):
        self.every, self.start = every, time.perf_counter()

    def after_iteration(self, loop: T.GanLoop) -> None:
        if (loop.iteration + 1) % self.every:
            return
        recent = [h for h in loop.history if h["iteration"] > loop.iteration - self.every]
        means = {
            k: float(np.mean([h[k] for h in recent if k in h]))
            for k in ("rec", "adv", "mix", "d")
            if any(k in h for h in recent)
        }
        text = " ".join(f"{k} {v:.3f}" for k, v in means.items())
        print(f"  it {loop.iteration + 1}: {text} ({time.perf_counter() - self.start:.0f} s)",
              flush=True)  # fmt: skip


class SpeechTarget(T.LoopPlugin):
    """An auxiliary target from the speech itself (issue 11, twelfth session): a small head
    reconstructs each pose frame's pooled, normalized log-mel from the decoder's input (L1,
    ``weight``), so that the U-Net keeps what the encoder read. The head has its own Adam
    optimizer (the loop's steps only the generator) and is thrown away after pretraining."""

    def __init__(self, weight: float):
        self.weight, self.head, self.opt = weight, None, None

    def g_losses(self, loop: T.GanLoop, batch, output) -> dict:
        import torch.nn.functional as F

        z = output.activations[0]  # (B, C, T): the decoder's input
        g = loop.model.generator
        audio = (batch.audio - g.audio_mean) / g.audio_std
        target = F.adaptive_avg_pool1d(audio.transpose(1, 2), z.shape[-1])  # (B, n_mels, T)
        if self.head is None:
            self.head = torch.nn.Conv1d(z.shape[1], target.shape[1], 3, padding=1).to(z.device)
            self.opt = torch.optim.Adam(self.head.parameters(), lr=loop.config.lr)
        self.opt.zero_grad(set_to_none=True)
        return {"speech": self.weight * F.l1_loss(self.head(z), target)}

    def after_g_step(self, loop: T.GanLoop) -> None:
        if self.opt is not None:
            self.opt.step()


class _Curve(T.LoopPlugin):
    """Scores held-out and (a 2-minute slice of) train PCK every ``every`` iterations."""

    def __init__(self, every: int, speaker):
        from personalize.data.poses import PoseStats

        self.every, self.test = every, speaker.test
        self.train = speaker.train.subset(minutes=2, seed=0)
        self.stats = PoseStats.fit(speaker.train.windows().poses)  # what pretrain fits

    def after_iteration(self, loop: T.GanLoop) -> None:
        if (loop.iteration + 1) % self.every:
            return
        from personalize.evaluation import evaluate_model

        loop.model.eval()
        with torch.no_grad():
            test = evaluate_model(loop.model, self.stats, self.test, 0)
            train = evaluate_model(loop.model, self.stats, self.train, 0)
        loop.model.train()
        print(f"  curve it {loop.iteration + 1}: held-out PCK {test['pck']:.4f} L1 "
              f"{test['l1']:.2f} FID {test['fid']:.2f}, train PCK {train['pck']:.4f}",
              flush=True)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--iterations", type=int, default=None, help="default: the preset's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default=None, help="default: CUDA when present, else CPU")
    parser.add_argument("--log-every", type=int, default=250)
    parser.add_argument("--adv-weight", type=float, default=T.PRETRAIN_ADV_WEIGHT)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument(
        "--curve-every", type=int, default=0,
        help="also score held-out and train PCK every N iterations (the schedule's curve)",
    )  # fmt: skip
    parser.add_argument(
        "--audio-masking", action="store_true",
        help="mask the audio while pretraining (personalize.augment.AudioMasking, its defaults)",
    )  # fmt: skip
    parser.add_argument(
        "--speech-target", type=float, default=0.0, metavar="WEIGHT",
        help="add the auxiliary speech-reconstruction term with this weight (SpeechTarget)",
    )  # fmt: skip
    parser.add_argument(
        "--weight-average", type=float, default=0.0, metavar="DECAY",
        help="end pretraining on the exponential moving average of the generator's weights "
        "with this decay per G step (personalize.training.WeightAverage; 0: off)",
    )  # fmt: skip
    parser.add_argument(
        "--source-minutes", type=float, default=20.0,
        help="minutes of the source speaker's training data (make_corpus's default: 20); the "
        "targets' data does not depend on it",
    )  # fmt: skip
    parser.add_argument(
        "--corpus", choices=("synthetic", "check"), default="synthetic",
        help="the default synthetic corpus, or bench/check_corpus.py's (real speakers' statistics)",
    )  # fmt: skip
    parser.add_argument(
        "--extra-speakers", type=int, default=0, metavar="N",
        help="also pretrain on N more speakers, each with --source-minutes of data, scored on the "
        "source speaker only: the synthetic corpus's targets after the benchmark's four (lec_evol, "
        "speaker_6, ...), or the check corpus's next real speakers' statistics in name order "
        "(bee, corden, ellen, ...)",
    )  # fmt: skip
    parser.add_argument(
        "--keep-inputs-minutes", type=float, default=SOURCE_KEEP_INPUTS_MINUTES, metavar="M",
        help="minutes of each source speaker's inputs the saved agent keeps for rehearsal (the "
        "product default; the benchmark's protocol keeps 0)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, help="save the pretrained agent here")
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = parser.parse_args(argv)

    start = time.perf_counter()
    if args.corpus == "check":
        from check_corpus import make_check_corpus

        corpus = make_check_corpus(0, source_minutes=args.source_minutes)
    else:
        corpus = synthetic.make_corpus(seed=0, source_minutes=args.source_minutes)
    source = corpus.source
    train = [source.train]
    if args.extra_speakers > 0:  # speakers after the benchmark's targets of a larger corpus
        bench_targets = len(corpus.targets)
        if args.corpus == "check":
            from check_corpus import SOURCE, TARGETS, load_stats

            others = [n for n in sorted(load_stats()) if n not in (SOURCE, *TARGETS)]
            if args.extra_speakers > len(others):
                parser.error(f"the check corpus has {len(others)} more speakers")
            larger = make_check_corpus(
                0, targets=(*TARGETS, *others[: args.extra_speakers]),
                target_minutes=args.source_minutes,
            )  # fmt: skip
        else:
            larger = synthetic.make_corpus(
                seed=0, num_targets=bench_targets + args.extra_speakers,
                target_minutes=args.source_minutes, cache=False,
            )  # fmt: skip
        extra = larger.targets[bench_targets:]
        train += [speaker.train for speaker in extra]
        print(f"# extra source speakers: {', '.join(s.name for s in extra)}", flush=True)
    corpus_seconds = time.perf_counter() - start
    print(
        f"# source {source.name}: {source.train.duration / 60:.1f} min train, "
        f"{source.test.duration / 60:.1f} min test (corpus built in {corpus_seconds:.0f} s); "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"{platform.processor() or platform.machine()}",
        flush=True,
    )
    plugins: list[T.LoopPlugin] = [_Log(args.log_every)] if args.log_every > 0 else []
    if args.curve_every > 0:
        plugins.append(_Curve(args.curve_every, source))
    if args.audio_masking:
        from personalize.augment import AudioMasking

        plugins.append(AudioMasking(seed=args.seed))
    if args.speech_target > 0:
        plugins.append(SpeechTarget(args.speech_target))
    if args.weight_average > 0:
        plugins.append(T.WeightAverage(args.weight_average))
    start = time.perf_counter()
    agent = Agent.pretrain(
        train if len(train) > 1 else source.train, preset=args.preset,
        iterations=args.iterations, seed=args.seed,
        validation=source.test, device=args.device, plugins=plugins, adv_weight=args.adv_weight,
        lr=args.lr, keep_inputs_minutes=args.keep_inputs_minutes,
    )  # fmt: skip
    wall = time.perf_counter() - start
    result = agent.pretrain_result
    summary = {
        "corpus": args.corpus,
        "preset": args.preset,
        "adv_weight": args.adv_weight,
        "lr": args.lr,
        "audio_masking": args.audio_masking,
        "speech_target": args.speech_target,
        "weight_average": args.weight_average,
        "iterations": result.iterations,
        "train_minutes": source.train.duration / 60,
        "extra_speakers": args.extra_speakers,
        "keep_inputs_minutes": args.keep_inputs_minutes,
        "pretrain_seconds": result.seconds,
        "wall_seconds": wall,
        "corpus_seconds": corpus_seconds,
        "validation": result.validation,
        "mean_pose_baseline": result.baseline,
        "threads": torch.get_num_threads(),
        "device": str(agent.model.device),
    }
    print(f"pretraining: {result.iterations} iterations in {result.seconds:.0f} s "
          f"(wall {wall:.0f} s incl. statistics, k-means, evaluation)")  # fmt: skip
    for key in ("pck", "l1", "fid", "w1_speed", "w1_accel"):
        model, base = result.validation.get(key), result.baseline.get(key)
        print(f"  held-out {key:>8}: model {model:9.3f}   mean pose {base:9.3f}")
    if args.out:
        agent.save(args.out)
        print(f"saved the agent to {args.out}")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
