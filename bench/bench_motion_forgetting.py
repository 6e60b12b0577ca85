"""Where a continual strategy loses an old speaker's motion (issue 11): held-out or kept windows.

The benchmark's report shows ``cdiffgan`` keeping its speakers' PCK (forgetting ≈ 0) while their
diversity ratio falls by about 0.11 after later speakers are learned. This script learns the
target speakers in order (the benchmark's order and 2-minute subsets of ``--seed``) and, after
every experience, scores each speaker learned so far on its held-out clips *and* on the 2
training minutes it was learned from. For ``cdiffgan`` those training windows are its
reminiscences: their inputs are kept and rehearsed against the previous generator's poses. If
motion shrinks on the kept windows too, rehearsal itself loses it (each generator copies its
predecessor imperfectly and the copies compound); if it shrinks on held-out clips alone, the
rehearsal holds the windows it sees and the shared weights drift elsewhere.

Each ``--variant`` overrides strategy settings as in ``bench_collapse.py``
(``name:key=value;key=value``, JSON values). The bench-only key ``remembered_real=true`` adds
a loop plugin that shows the remembered rows (every row not of the new speaker, with its
pseudo target) to the discriminator as real data and puts them under L_adv, as MeRGAN-JTR
treats its pseudo pairs: a target for the spread of the old speakers' poses, not only a copy.
``remembered_noise_free=true`` zeroes the training noise of the remembered rows, so that the
learning generator sees what G_{j-1} saw when it made their targets (noise 0).
``own_anchors=true`` replaces each remembered row's target G_{j-1}(X, e) by the poses the
generator made for it right after that speaker was learned (G_i, computed once and held for
the run, which a product would have to store): rehearsal then copies the speaker's own
generator instead of a copy of a copy, which tells whether the copies compound.
``copy_only=true`` learns the first speaker as usual and then nothing new: in every later learn
the new speaker's rows get the starting generator's own poses as targets and are hidden from
D, so every step trains G to copy itself. If old speakers'
motion shrinks even then, the copy itself shrinks it, not the new speaker's learning. (The
speaker is still registered; its scores then say nothing.)

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_motion_forgetting.py \
        [--source runs/synthetic-2min/source] [--strategy cdiffgan] [--seed 0] \
        [--speakers oliver,maher,chemistry,ytch_prof] [--variant default:] [--out out.json]

Prints one JSON line per score, then per speaker and split the PCK and diversity after each
experience, and each one's forgetting (score right after learning minus final score).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_collapse import parse_variant  # noqa: E402
from common import add_source_option, source_agent  # noqa: E402

from personalize import synthetic  # noqa: E402
from personalize.batching import WindowBank, pseudo_targets  # noqa: E402
from personalize.training import LoopPlugin  # noqa: E402

KEYS = ("pck", "diversity", "grounding_pck")


class RememberedAsReal(LoopPlugin):
    """Marks every row that is not the new speaker's as ``adversarial`` (D sees it as real)."""

    def transform_batch(self, loop, batch):
        return replace(batch, adversarial=batch.adversarial | ~batch.current)


class OwnAnchors(LoopPlugin):
    """Remembered rows' targets from the generator right after their speaker was learned."""

    def __init__(self):
        self.anchors: dict[tuple[int, bytes], tuple] = {}

    def add(self, agent, name: str) -> None:
        """Hold G_i's poses (and mode labels) for every kept window of ``name``, just learned."""
        memory = agent.memory[name]
        row = agent.registry.get(name).row
        bank = WindowBank(memory.windows(), agent.stats, row, keep_poses=False)
        centers = agent.model.mode_centers.cpu().numpy()
        poses, modes = pseudo_targets(agent.model.generator, bank.all(), centers)
        for i in range(len(bank)):
            key = (row, bank.audio[i].numpy().tobytes())
            self.anchors[key] = (poses[i], None if modes is None else modes[i])

    def transform_batch(self, loop, batch):
        rows = (~batch.current).nonzero().flatten().tolist()
        if not rows:
            return batch
        target = batch.target.clone()
        modes = None if batch.modes is None else batch.modes.clone()
        for i in rows:
            key = (int(batch.speaker[i]), batch.audio[i].cpu().numpy().tobytes())
            pose, mode = self.anchors[key]  # a KeyError here: a row this run never anchored
            target[i] = pose.to(target.device)
            if modes is not None:
                modes[i] = mode.to(modes.device)
        return replace(batch, target=target, modes=modes)


class CopyOnly(LoopPlugin):
    """New-speaker rows targeted by the generator as the learn started, and not adversarial."""

    def before_training(self, loop) -> None:
        self.start = copy.deepcopy(loop.generator).eval()
        self.centers = loop.model.mode_centers.cpu().numpy()

    def transform_batch(self, loop, batch):
        new = batch.current
        if not bool(new.any()):
            return batch
        part = replace(batch.select(new), audio_features=None)
        poses, modes = pseudo_targets(self.start, part, self.centers)
        target = batch.target.clone()
        target[new] = poses
        labels = None
        if batch.modes is not None:
            labels = batch.modes.clone()
            labels[new] = modes
        return replace(batch, target=target, modes=labels, adversarial=batch.adversarial & ~new)


class NoiseFreeRemembered(LoopPlugin):
    """Zeroes the training noise of every row that is not the new speaker's."""

    def transform_noise(self, loop, noise):
        return noise * loop.batch.current.to(noise.dtype).unsqueeze(1).to(noise.device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speakers", default="oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--strategy", default="cdiffgan")
    parser.add_argument("--variant", action="append", default=None)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for every score")
    add_source_option(parser)
    args = parser.parse_args()
    corpus = synthetic.make_corpus(seed=0)
    targets = {t.name: t for t in corpus.targets}
    order = args.speakers.split(",")
    unknown = [name for name in order if name not in targets]
    if unknown:
        parser.error(f"unknown target speakers {unknown}; the corpus has {sorted(targets)}")
    subsets = {name: targets[name].train.subset(minutes=2, seed=args.seed) for name in order}
    points = []
    for variant, settings in [parse_variant(v) for v in args.variant or ["default:"]]:
        agent = source_agent(args.source)
        settings = dict(settings)
        plugins = [RememberedAsReal()] if settings.pop("remembered_real", False) else []
        if settings.pop("remembered_noise_free", False):
            plugins.append(NoiseFreeRemembered())
        copy_only = settings.pop("copy_only", False)
        anchors = OwnAnchors() if settings.pop("own_anchors", False) else None
        if anchors is not None:
            plugins.append(anchors)
        for after, name in enumerate(order):
            start = time.perf_counter()
            agent.learn_speaker(
                name, subsets[name], strategy=args.strategy, holdout=0.0, seed=args.seed,
                plugins=[*plugins, *([CopyOnly()] if copy_only and after else [])], **settings,
            )  # fmt: skip
            print(f"# {variant}: learned {name} in {time.perf_counter() - start:.0f} s", flush=True)
            if anchors is not None:
                anchors.add(agent, name)
            for old in order[: after + 1]:
                for split, data in (("test", targets[old].test), ("train", subsets[old])):
                    scores = agent.evaluate(data, old)
                    point = {"variant": variant, "after": after, "speaker": old, "split": split}
                    point.update({k: round(float(scores[k]), 4) for k in KEYS})
                    points.append(point)
                    print(json.dumps(point), flush=True)
    print()
    for variant in dict.fromkeys(p["variant"] for p in points):
        print(f"{variant}: PCK / diversity after each experience; forgetting = diagonal − final")
        for name in order:
            for split in ("test", "train"):
                row = [p for p in points if p["variant"] == variant and p["speaker"] == name
                       and p["split"] == split]  # fmt: skip
                cells = " ".join(f"{p['pck']:.3f}/{p['diversity']:.3f}" for p in row)
                pad = " " * 12 * (len(order) - len(row))
                first, last = row[0], row[-1]
                forget = (
                    f"{first['pck'] - last['pck']:+.3f}/"
                    f"{first['diversity'] - last['diversity']:+.3f}"
                )
                print(f"  {name:>10} {split:>5} {pad}{cells}   {forget}")
    if args.out:
        args.out.write_text(
            json.dumps({"seed": args.seed, "order": order, "points": points}, indent=1)
        )


if __name__ == "__main__":
    main()
