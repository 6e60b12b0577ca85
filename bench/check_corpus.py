"""A check corpus whose speakers take their poses and audio statistics from real PATS speakers.

The default corpus (``synthetic.make_corpus``) has hand-made speaker archetypes, so a strategy
can look good on it by luck of the archetypes. This corpus keeps the generator (speech,
kinematics, grounding, beats: :func:`personalize.synthetic.corpus_from_styles`) and replaces
what makes each speaker *that* speaker with statistics of a real one, read from
``../shared/reference/pats-stats`` (statistics published with AISLe, each speaker's whole PATS
training split; no frame of PATS):

- **rest pose**: the arm angles (shoulder, elbow, wrist; forearm reach) that put the elbows,
  wrists and hands at the real speaker's mean pose (``pose_mean``), by inverse kinematics of the
  synthetic skeleton;
- **pose modes**: one gesture stroke per real k-means pose mode (``pose_modes_8``, each mode
  rescaled to shoulder 167 first), the arm angles of that mode, as an offset from rest;
- **spread**: the gesture extent is set so that the synthetic wrist standard deviation matches
  the real one (``pose_var``; two rounds on a 90 s calibration clip), and the dominant arm is
  the one that moves more (both when neither moves 1.4 times more);
- **audio statistics**: every log-mel band is mapped affinely so that the speaker's training
  features have the real speaker's per-band mean and variance (``log_mel_400_mean/var``); the
  same map is applied to the held-out clips.

Voice, gesture rate, lag, beat and sway come from the generator's seeded random archetype of
the speaker's name. ``SpeakerData.synthesize`` would regenerate a clip's waveform, whose
features are the *unmapped* ones: use the experiences' features.

This is a corpus for checking, built here in bench/, not a product default. Speakers: source
``almaram``; targets ``angelica``, ``conan``, ``seth``, ``shelly`` (four real speakers with
pose modes: angelica and seth move least, conan and shelly most; seth moves his right wrist
most).

Usage::

    .venv/bin/python bench/check_corpus.py [--seed 0] [--pretrain]   # stats (and the source)

and from Python ``make_check_corpus(seed)``, ``check_source(seed)``, ``check_benchmark_data``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from personalize import Agent, synthetic
from personalize.data.experience import Clip, Experience
from personalize.data.poses import NUM_JOINTS
from personalize.errors import DataError

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import cached_pretrained  # noqa: E402

STATS_PATH = (
    Path(__file__).resolve().parents[1] / ".." / "shared" / "reference" / "pats-stats"
).resolve() / "pats_speaker_stats.npz"
"""The real speaker statistics (outside the project, for checking)."""

SOURCE = "almaram"
TARGETS = ("angelica", "conan", "seth", "shelly")

CHECK_VERSION = 1
"""Bumped whenever a change here alters the check corpus for a given seed."""

_KEPT = [j for j in range(NUM_JOINTS) if j not in (0, 7, 8, 9)]
"""Joints of the masked 96-d layout of ``pose_modes_8`` (neck and head dropped)."""

_ARMS = ((-1.0, 1, 2, 3, 31), (1.0, 4, 5, 6, 10))
"""(side, shoulder, elbow, wrist, hand root) of the right and left arms."""


def load_stats(path: Path = STATS_PATH) -> dict[str, dict[str, np.ndarray]]:
    """Every real speaker's statistics as ``{speaker: {key: array}}``.

    Raises:
        DataError: if the statistics file is missing.
    """
    if not Path(path).is_file():
        raise DataError(f"{path} is missing; the check corpus needs the PATS statistics there")
    data = np.load(path)
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in data.files:
        name, _, field = key.partition("/")
        out.setdefault(name, {})[field] = np.asarray(data[key], dtype=np.float64)
    return out


def _joints_from_mean(mean: np.ndarray) -> np.ndarray:
    """``(104,)`` PATS mean (x of 52 joints, then y; neck absolute) → ``(52, 2)`` neck-relative."""
    rel = np.stack([mean[:NUM_JOINTS], mean[NUM_JOINTS:]], axis=-1).copy()
    rel[0] = 0.0
    return rel


def _joints_from_mode(mode: np.ndarray) -> np.ndarray:
    """``(96,)`` masked mode centre → ``(52, 2)`` neck-relative joints at shoulder 167."""
    rel = np.zeros((NUM_JOINTS, 2))
    rel[_KEPT] = np.stack([mode[:48], mode[48:]], axis=-1)
    return rel * (167.0 / np.linalg.norm(rel[1]))


def _angle(vec: np.ndarray, side: float) -> float:
    """Angle in degrees of a limb vector from straight down, outward positive (the skeleton's)."""
    return math.degrees(math.atan2(side * vec[0], vec[1]))


def arm_poses(joints: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Inverse kinematics: ``(52, 2)`` neck-relative joints → right and left :data:`ArmPose`.

    The synthetic skeleton puts the shoulders at (∓167, 0) with fixed bone lengths; the angles
    of the real upper arm, forearm and hand (root to the middle finger's base) are kept, and the
    forearm's length relative to the skeleton's gives the reach. Values are clipped to what
    ``synthetic.animate`` allows. The middle finger's base sits 5 units off the skeleton's hand
    axis (58 along it), so on a synthetic pose the wrist flexion comes out 4.9° high: kept
    as it is (the check corpus of version 1 was made with it).
    """
    poses = []
    for side, s, e, w, h in _ARMS:
        upper = _angle(joints[e] - joints[s], side)
        fore = _angle(joints[w] - joints[e], side)
        hand = _angle(joints[h + 9] - joints[h], side)
        reach = np.linalg.norm(joints[w] - joints[e]) / synthetic.FOREARM
        poses.append(
            (
                float(round(np.clip(upper, -30.0, 80.0), 3)),
                float(round(np.clip(upper - fore, 0.0, 165.0), 3)),
                float(round(np.clip(fore - hand, -45.0, 45.0), 3)),
                float(round(np.clip(reach, 0.3, 1.0), 3)),
            )
        )
    return poses[0], poses[1]


def _wrist_sd(poses: np.ndarray) -> np.ndarray:
    """Standard deviation of the neck-relative wrists, ``(right, left)``, mean over x and y."""
    rel = poses - poses[:, :1]
    sd = rel.std(axis=0)
    return np.array([sd[3].mean(), sd[6].mean()])


def check_style(
    name: str, stats: dict[str, np.ndarray], *, seed: int = 0, role: str = "target"
) -> synthetic.SpeakerStyle:
    """A speaker style with a real speaker's rest pose, pose modes and motion spread.

    Raises:
        DataError: if the speaker has no pose modes in the statistics.
    """
    if "pose_modes_8" not in stats:
        raise DataError(f"speaker {name!r} has no pose_modes_8 in the PATS statistics")
    base = synthetic.make_style(name, seed=seed, role=role)  # voice, rate, lag, beats, sway
    rest_right, rest_left = arm_poses(_joints_from_mean(stats["pose_mean"]))
    rest = np.array([*rest_right, *rest_left])
    rng = np.random.default_rng([seed, CHECK_VERSION, *name.encode()])
    shapes = list(synthetic.HAND_SHAPES)
    strokes = []
    for mode in stats["pose_modes_8"]:
        right, left = arm_poses(_joints_from_mode(mode))
        offset = np.array([*right, *left]) - rest
        hand = shapes[int(rng.integers(len(shapes)))]
        strokes.append(
            synthetic.Stroke(
                right=tuple(float(round(v, 3)) for v in offset[:4]),
                left=tuple(float(round(v, 3)) for v in offset[4:]),
                right_hand=hand,
                left_hand=hand,
            )
        )
    sd = np.sqrt(stats["pose_var"])
    real = np.array([0.5 * (sd[3] + sd[NUM_JOINTS + 3]), 0.5 * (sd[6] + sd[NUM_JOINTS + 6])])
    dominant = "right" if real[0] > 1.4 * real[1] else "left" if real[1] > 1.4 * real[0] else "both"
    grounding = tuple(int(k) for k in rng.permutation(np.arange(synthetic.NUM_CONTEXT_BINS) % 8))
    style = dataclasses.replace(
        base, dominant_arm=dominant, extent=1.0, orientation_deg=0.0, tilt_deg=0.0,
        rest_right=rest_right, rest_left=rest_left, strokes=tuple(strokes), grounding=grounding,
    )  # fmt: skip
    for step in range(2):  # the extent that gives the real wrist spread
        clip = synthetic.synthesize_clip(
            style, 90.0, (seed, CHECK_VERSION, 99, step), features=False
        )
        ratio = float(real.mean() / _wrist_sd(clip.poses).mean())
        extent = float(round(np.clip(style.extent * ratio, 0.5, 2.0), 4))
        style = dataclasses.replace(style, extent=extent)
    return style


def _feature_map(exp: Experience) -> tuple[np.ndarray, np.ndarray]:
    """Per-band mean and standard deviation of an experience's features."""
    audio = np.concatenate([c.audio for c in exp.clips]).astype(np.float64)
    return audio.mean(axis=0), audio.std(axis=0) + 1e-8


def _mapped(speaker: synthetic.SpeakerData, stats: dict[str, np.ndarray], label: str):
    """The speaker with features mapped to the real per-band mean and variance."""
    mean, sd = _feature_map(speaker.train)
    real_mean, real_sd = stats["log_mel_400_mean"], np.sqrt(stats["log_mel_400_var"])

    def exp(e: Experience) -> Experience:
        clips = []
        for c in e.clips:
            audio = ((c.audio - mean) / sd * real_sd + real_mean).astype(np.float32)
            audio.flags.writeable = False
            clips.append(Clip(audio, c.poses, name=c.name.replace(e.source, label, 1)))
        return Experience(e.speaker, tuple(clips), source=label)

    return dataclasses.replace(speaker, train=exp(speaker.train), test=exp(speaker.test))


def make_check_corpus(
    seed: int = 0,
    *,
    stats_path: Path = STATS_PATH,
    source: str = SOURCE,
    targets: tuple[str, ...] = TARGETS,
    **sizes: float,
) -> synthetic.Corpus:
    """The check corpus: real speakers' statistics on the synthetic generator.

    Args:
        seed: corpus seed (the same seed gives the same corpus).
        stats_path: the PATS statistics file.
        source: the real speaker whose statistics the source speaker takes.
        targets: the real speakers of the targets, in learning order.
        sizes: ``source_minutes``, ``target_minutes``, ``test_minutes``, ``clip_seconds`` as in
            :func:`personalize.synthetic.make_corpus` (same defaults).

    Returns:
        a :class:`personalize.synthetic.Corpus` (``source`` of its experiences:
        ``check:pats-stats:v<CHECK_VERSION>:seed=<seed>``).
    """
    stats = load_stats(stats_path)
    styles = [check_style(source, stats[source], seed=seed, role="source")]
    styles += [check_style(t, stats[t], seed=seed) for t in targets]
    corpus = synthetic.corpus_from_styles(styles, seed, **sizes)
    label = f"check:pats-stats:v{CHECK_VERSION}:seed={seed}"
    mapped = [_mapped(s, stats[s.name], label) for s in corpus.speakers]
    return synthetic.Corpus(source=mapped[0], targets=tuple(mapped[1:]), seed=seed)


def stats_digest(path: Path = STATS_PATH) -> str:
    """sha256 of the statistics file (part of the cached source's key)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def check_source_key(seed: int = 0, iterations: int | None = None):
    """The :class:`~personalize.source_cache.SourceKey` of the check source of ``seed``,
    pretrained for ``iterations`` (default the preset's)."""
    from personalize.source_cache import SourceKey

    return SourceKey(
        corpus={"check": "pats-stats", "check_version": CHECK_VERSION, "seed": seed,
                "source": SOURCE, "targets": list(TARGETS), "stats": stats_digest()},
        generator_version=synthetic.GENERATOR_VERSION,
        iterations=iterations,
        seed=seed,
        keep_inputs_minutes=0,
    )  # fmt: skip


def check_source(seed: int = 0, iterations: int | None = None, verbose: bool = True):
    """The source model pretrained on the check corpus's source speaker, cached like
    ``bench/common.py``'s ``default_source`` (:mod:`personalize.source_cache`), under
    ``$PERSONALIZE_CACHE/check-source-v<G>.<C>-seed<N>-it<N>``. Returns a private copy."""
    from personalize.source_cache import cache_root

    tag = "default" if iterations is None else str(iterations)
    version = f"v{synthetic.GENERATOR_VERSION}.{CHECK_VERSION}"
    path = cache_root() / f"check-source-{version}-seed{seed}-it{tag}"
    key = check_source_key(seed, iterations)
    return cached_pretrained(
        path, key, lambda: make_check_corpus(seed), "the check source", verbose
    )


def check_benchmark_data(corpus: synthetic.Corpus):
    """The corpus as the benchmark protocol's :class:`BenchmarkData` (source, then targets)."""
    from personalize.benchmark.protocol import BenchmarkData

    return BenchmarkData(
        corpus.source.train,
        corpus.source.test,
        [(t.name, t.train, t.test) for t in corpus.targets],
    )


def run_check_benchmark(
    out: Path,
    strategies: list[str],
    seeds: list[int],
    corpus_seed: int = 0,
    pretrain_iterations: int | None = None,
) -> dict:
    """The published protocol (``personalize benchmark``'s own cells, baselines and report)
    on the check corpus, in ``out``: the cached check source (pretrained for
    ``pretrain_iterations``, default the preset's) is copied to ``out/source``.

    The benchmark's CLI only knows the synthetic corpus and data on disk, so this drives
    :func:`personalize.benchmark.protocol.run_cell` with the check corpus's data; cells,
    baselines and the report have the run folder layout of ``personalize benchmark``.

    Raises:
        ConfigError: if ``out/source`` holds a source of other settings (another schedule, an
            older generator): its cells would not be this configuration's.
    """
    import shutil

    from personalize.baselines import baseline_scores
    from personalize.benchmark.protocol import BASELINE_FORMAT, BenchmarkConfig, run_cell
    from personalize.benchmark.report import write_report
    from personalize.source_cache import refuse_other_source

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = f"check:pats-stats:v{CHECK_VERSION}"
    config = BenchmarkConfig(
        strategies=strategies, seeds=seeds, data=label, corpus_seed=corpus_seed,
        source=SOURCE, targets=list(TARGETS), holdout=0.0,
        pretrain_iterations=pretrain_iterations,
    )  # fmt: skip
    refuse_other_source(
        out / "source", check_source_key(corpus_seed, pretrain_iterations),
        what="a check source",
        fix="another --pretrain-iterations, or older defaults? use a new --bench folder",
    )  # fmt: skip
    (out / "config.json").write_text(json.dumps(config.model_dump(mode="json"), indent=2))
    corpus = make_check_corpus(corpus_seed)
    data = check_benchmark_data(corpus)
    if not (out / "source" / "manifest.json").is_file():
        source = check_source(corpus_seed, iterations=pretrain_iterations)
        shutil.copytree(source.path, out / "source")
    source = Agent.load(out / "source", device="cpu")
    baselines = []
    for seed in seeds:
        path = out / "baselines" / f"seed{seed}.json"
        if not path.is_file():
            scores = {
                name: baseline_scores(
                    train.subset(minutes=config.minutes, seed=seed), test, source.stats,
                    source=source,
                )
                for name, train, test in data.targets
            }  # fmt: skip
            record = {"format": BASELINE_FORMAT, "seed": seed, "minutes": config.minutes,
                      "speakers": list(TARGETS), "scores": scores}  # fmt: skip
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(record, indent=2, sort_keys=True))
        baselines.append(json.loads(path.read_text()))
    start = time.perf_counter()
    cells = [run_cell(config, data, s, seed, out) for seed in seeds for s in strategies]
    result = {"config": config.model_dump(mode="json"), "cells": cells,
              "seconds": time.perf_counter() - start, "baselines": baselines}  # fmt: skip
    write_report(result, out, data)
    return result


def speaker_table(corpus: synthetic.Corpus, stats: dict[str, dict[str, np.ndarray]]) -> list[dict]:
    """Per speaker, synthetic against real: wrist sd, elbow sd, feature mean and sd."""
    rows = []
    for spk in corpus.speakers:
        poses = np.concatenate([c.poses for c in spk.train.clips]).astype(np.float64)
        rel = poses - poses[:, :1]
        sd = rel.std(axis=0)
        real_sd = np.sqrt(stats[spk.name]["pose_var"])
        real_j = 0.5 * (real_sd[:NUM_JOINTS] + real_sd[NUM_JOINTS:])
        mean, fsd = _feature_map(spk.train)
        rows.append(
            {
                "speaker": spk.name,
                "wrist_sd": float(sd[[3, 6]].mean()),
                "real_wrist_sd": float(real_j[[3, 6]].mean()),
                "elbow_sd": float(sd[[2, 5]].mean()),
                "real_elbow_sd": float(real_j[[2, 5]].mean()),
                "feature_mean": float(mean.mean()),
                "real_feature_mean": float(stats[spk.name]["log_mel_400_mean"].mean()),
                "extent": spk.style.extent,
                "dominant_arm": spk.style.dominant_arm,
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pretrain", action="store_true", help="pretrain (or load) the source")
    parser.add_argument("--bench", type=Path, default=None, help="run the protocol into DIR")
    parser.add_argument("--strategies", default="joint", help="strategies of --bench")
    parser.add_argument("--seeds", default="0,1,2", help="subset seeds of --bench")
    parser.add_argument(
        "--pretrain-iterations", type=int, default=None,
        help="source iterations of --bench (default: the preset's)",
    )  # fmt: skip
    args = parser.parse_args()
    if args.bench is not None:
        seeds = [int(s) for s in args.seeds.split(",")]
        result = run_check_benchmark(
            args.bench, args.strategies.split(","), seeds, args.seed, args.pretrain_iterations
        )
        print(f"report: {args.bench / 'report.md'} ({result['seconds']:.0f} s)")
        return
    corpus = make_check_corpus(args.seed)
    stats = load_stats()
    print(f"check corpus v{CHECK_VERSION}, seed {args.seed}: {', '.join(corpus.names)}")
    print(f"{'speaker':10s} {'wrist sd':>15s} {'elbow sd':>15s} {'feat mean':>15s} extent arm")
    for r in speaker_table(corpus, stats):
        print(
            f"{r['speaker']:10s} {r['wrist_sd']:7.1f}/{r['real_wrist_sd']:<7.1f} "
            f"{r['elbow_sd']:7.1f}/{r['real_elbow_sd']:<7.1f} "
            f"{r['feature_mean']:7.2f}/{r['real_feature_mean']:<7.2f} {r['extent']:.2f} "
            f"{r['dominant_arm']}"
        )
    print("(synthetic/real)")
    if args.pretrain:
        agent = check_source(args.seed)
        print(f"check source: {agent.path}")


if __name__ == "__main__":
    main()
