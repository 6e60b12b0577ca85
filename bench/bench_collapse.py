"""Why a learned speaker's gestures collapse towards the mean pose (issue 11, item 4).

Learns one target speaker (default ``oliver``, 2 minutes, seed 0) from the cached default (or
``--source``) source with ``cdiffgan`` for ``--iterations`` iterations and scores the generator at
checkpoints on the speaker's held-out clips *and on its own 2 training minutes*. Whether the
diversity ratio is low on the training windows too tells underfitting (the generator has not
yet learned the gestures it was shown) from a generalization limit (it has, but cannot tell
from new speech which gesture comes). Each ``--variant`` overrides strategy settings
(``name:key=value;key=value``, values in JSON), e.g. ``adv1:adv_weight=1.0``; the key
``audio_masking`` takes :class:`personalize.augment.AudioMasking`'s bounds as a JSON object
instead and masks the audio while learning (seeded with ``--seed``), ``time_stretch`` takes
:class:`personalize.augment.TimeStretch`'s (``stretch:time_stretch={}`` for its defaults), and
``random_crop`` :class:`personalize.augment.RandomCrop`'s (``crop:random_crop={}``).

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_collapse.py \
        --checkpoints 300,600,1200,2400 --variant default: --variant adv1:adv_weight=1.0

Prints one JSON line per checkpoint and split, then a table. With a constant learning rate and
no adversarial ramp (the strategies' loops), the score at checkpoint n is that of an
n-iteration run (``common.Checkpoints``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import add_source_option, source_agent  # noqa: E402

from personalize import synthetic  # noqa: E402
from personalize.augment import AudioMasking, RandomCrop, TimeStretch  # noqa: E402
from personalize.baselines import baseline_scores  # noqa: E402
from personalize.evaluation import evaluate_model  # noqa: E402
from personalize.training import LoopPlugin  # noqa: E402

KEYS = ("pck", "diversity", "grounding_pck", "bc", "fid")


class SplitCheckpoints(LoopPlugin):
    """Scores the generator on held-out and training data at given iterations (eval mode)."""

    def __init__(self, at, splits, stats, name):
        self.at, self.splits, self.stats, self.name = set(at), splits, stats, name
        self.points: list[dict] = []

    def after_iteration(self, loop) -> None:
        n = loop.iteration + 1
        if n not in self.at:
            return
        row = loop.model.generator.style.num_embeddings - 1  # the speaker being learned
        loop.generator.eval()
        with torch.no_grad():
            for split, exp in self.splits.items():
                scores = evaluate_model(loop.model, self.stats, exp, row, loop.generator)
                point = {"variant": self.name, "iterations": n, "split": split}
                point.update({k: round(float(scores[k]), 4) for k in KEYS})
                self.points.append(point)
                print(json.dumps(point), flush=True)
        loop.generator.train()


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, rest = text.partition(":")
    settings = {}
    for item in filter(None, rest.split(";")):
        key, _, value = item.partition("=")
        settings[key] = json.loads(value)
    return name, settings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speaker", default="oliver", help="target speakers, comma-separated")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--strategy", default="cdiffgan")
    parser.add_argument("--checkpoints", default="300,600,1200,2400")
    parser.add_argument("--variant", action="append", default=None)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for every point")
    add_source_option(parser)
    args = parser.parse_args()
    at = [int(x) for x in args.checkpoints.split(",")]
    corpus = synthetic.make_corpus(seed=0)
    variants = [parse_variant(text) for text in args.variant or ["default:"]]

    def new_source():
        """A private copy of the source, so that every variant starts from the same model."""
        return source_agent(args.source)

    source = new_source()
    base, points = {}, []
    for speaker in args.speaker.split(","):
        target = next(t for t in corpus.targets if t.name == speaker)
        train = target.train.subset(minutes=2, seed=args.seed)
        base[speaker] = baseline_scores(train, target.test, source.stats, source=source)
        for name, scores in base[speaker].items():
            print(
                json.dumps(
                    {"speaker": speaker, "baseline": name, **{k: scores.get(k) for k in KEYS}}
                )
            )
        for name, settings in variants:
            agent = new_source()
            plugin = SplitCheckpoints(at, {"test": target.test, "train": train}, agent.stats, name)
            settings = dict(settings)
            augment = []  # loop plugins, not settings
            for key, kind in (
                ("audio_masking", AudioMasking),
                ("time_stretch", TimeStretch),
                ("random_crop", RandomCrop),
            ):
                if key in settings:
                    augment.append(kind(seed=args.seed, **settings.pop(key)))
            start = time.perf_counter()
            agent.learn_speaker(
                target.name,
                train,
                strategy=args.strategy,
                holdout=0.0,
                seed=args.seed,
                plugins=[*augment, plugin],
                **{"iterations": max(at), **settings},
            )
            print(f"# {speaker} {name}: {time.perf_counter() - start:.0f} s", flush=True)
            points += [{"speaker": speaker, **p} for p in plugin.points]
    head = f"{'speaker':>10} {'variant':>14} {'it':>5} {'split':>5} "
    print("\n" + head + " ".join(f"{k:>13}" for k in KEYS))
    for p in points:
        print(
            f"{p['speaker']:>10} {p['variant']:>14} {p['iterations']:>5} {p['split']:>5} "
            + " ".join(f"{p[k]:>13.3f}" for k in KEYS)
        )
    if args.out:
        args.out.write_text(json.dumps({"baselines": base, "points": points}, indent=1))


if __name__ == "__main__":
    main()
