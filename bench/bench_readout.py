"""What a linear readout of the frozen source model's features learns from 2 minutes (issue 11).

``bench/bench_probe.py`` asks how much of the speech's acoustic context the source model's
features carry, with probes fitted on a speaker's whole train split and the corpus's true
labels. This script asks the question a strategy faces: given only the speaker's 2 training
minutes (the benchmark's subset, windows at the training hop), how well does the best *linear*
map from the frozen features to the poses do on held-out speech? Per frame, a ridge regression
from the features (``encoder``: the audio encoder's output; ``unet``: the U-Net's, with the
source speaker's style row, what the decoder reads), alone (``±0``) or with the frames 2 and 4
steps either side stacked beside them (``±4``), to the z-normalized poses. The ridge penalty
is chosen by 4-fold cross-validation *inside* the 2 minutes (folds of whole windows, L1 error),
never on the held-out clips. Scored as the benchmark scores, beside the median pose and the
retrieval baseline.

A strategy that trains the decoder on the same 2 minutes should beat this readout; where the
readout already matches the strategy, the frozen features are what limit it. With
``--adapter`` the script also learns the default adapter on the same subset (from a private
copy of the source, torch seeded with the subset's seed) and scores it alone, averaged pose by
pose with the ``unet±4`` readout (``adapter+readout``: whether the two err differently), and
averaged with the median pose (``adapter+median``, the adapter's motion halved: how much of
that average's gain is plain shrinkage towards the rest pose). ``--strategy cdiffgan`` learns
that strategy instead, each target first, under the same row names.

Every row's PCK is also split by what the speaker is doing (the corpus's own stroke envelopes,
``plan_strokes``): frames inside a stroke (envelope weight ≥ 0.5), and frames at rest, these
split again into rest while speaking (inside a syllable) and rest in a pause. A generator that
gestures where the speaker rests loses PCK on the rest frames, one that misses or mistakes
strokes on the stroke frames. To see whether the features could tell those phases apart, a
logistic probe of stroke against rest while speaking is fitted on the ``±4`` features of the
held-out frames themselves (5-fold cross-validation over runs of four windows; accuracy beside
the majority class).

Usage::

    python bench/bench_readout.py --source runs/synthetic-2min/source --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
from pathlib import Path

import numpy as np
import torch
from bench_adapter_ablation import load_corpus  # bench/, the script's folder
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.model_selection import GroupKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from personalize import Agent, synthetic
from personalize.baselines import median_baseline, retrieval_baseline
from personalize.continual import Task, score_learned
from personalize.data.experience import HOP, WINDOW
from personalize.data.poses import FPS
from personalize.evaluation import evaluation_windows, score_windows
from personalize.metrics import pck
from personalize.synthetic.body import _bump_weights
from personalize.synthetic.gestures import plan_strokes

ALPHAS = np.logspace(0, 5, 11)
FOLDS = 4
READOUTS = tuple(f"{kind}±{reach}" for kind in ("encoder", "unet") for reach in (0, 4))


@torch.no_grad()
def frame_features(agent: Agent, audio: np.ndarray, kind: str) -> np.ndarray:
    """``(W, 64, hidden)`` features of each window's frames: the encoder's or the U-Net's."""
    generator = agent.model.generator.eval()
    a = torch.from_numpy(audio)
    if kind == "encoder":
        features = generator.encode_audio(a)
    else:
        features = generator.encode(a, torch.zeros(len(a), dtype=torch.long)).features
    return features.permute(0, 2, 1).numpy()


def with_context(features: np.ndarray, reach: int) -> np.ndarray:
    """Each frame's features with those ``reach`` and ``reach / 2`` frames either side
    stacked beside them (edge frames repeat at a window's edge)."""
    if reach == 0:
        return features
    offsets = np.arange(-reach, reach + 1, max(1, reach // 2))
    near = np.clip(np.arange(features.shape[1])[:, None] + offsets[None], 0, features.shape[1] - 1)
    return features[:, near].reshape(features.shape[0], features.shape[1], -1)


def fit_readout(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> Ridge:
    """The ridge with the penalty of least cross-validated L1 error (folds by ``groups``)."""
    errors = []
    for alpha in ALPHAS:
        error = 0.0
        for fit, held in GroupKFold(FOLDS).split(x, y, groups):
            guess = Ridge(alpha=alpha).fit(x[fit], y[fit]).predict(x[held])
            error += float(np.abs(guess - y[held]).mean())
        errors.append(error)
    return Ridge(alpha=ALPHAS[int(np.argmin(errors))]).fit(x, y)


def frame_phases(speaker: synthetic.SpeakerData) -> np.ndarray:
    """``(N, 64)`` phase of every frame of the test split's evaluation windows: 0 inside a
    stroke (the speaker's stroke envelopes sum to at least 0.5), 1 at rest inside a syllable,
    2 at rest in a pause."""
    windows = []
    for i in range(len(speaker.specs("test"))):
        clip = speaker.synthesize("test", i, features=False)
        ev = clip.events
        t = np.arange(len(clip.poses)) / FPS
        active = _bump_weights(t, plan_strokes(speaker.style, ev)).sum(axis=1) >= 0.5
        inside = (t[:, None] >= ev.onset) & (t[:, None] < ev.onset + ev.duration)
        phase = np.where(active, 0, np.where(inside.any(axis=1), 1, 2))
        windows += [phase[s : s + WINDOW] for s in range(0, len(t) - WINDOW + 1, WINDOW)]
    return np.stack(windows)


PHASES = ("stroke", "rest_speaking", "rest_pause")


def summary(pred: np.ndarray, test, stats, phase: np.ndarray, **extra) -> dict[str, float]:
    """The scores reported for ``pred``: PCK, diversity and grounding gap as the benchmark
    scores them, PCK in each of :data:`PHASES` (:func:`frame_phases`) and at rest overall."""
    scores = score_windows(pred, test, stats)
    keep = ("pck", "diversity", "grounding_pck")
    phases = {
        f"pck_{n}": pck(pred[phase == k], test.poses[phase == k]) for k, n in enumerate(PHASES)
    }
    phases["pck_rest"] = pck(pred[phase > 0], test.poses[phase > 0])
    return {**{k: float(scores[k]) for k in keep}, **phases, **extra}


def source_phases(agent: Agent, speaker: synthetic.SpeakerData) -> None:
    """Print the unadapted source model's PCK by phase on its own speaker's held-out clips,
    beside that speaker's median training pose: what the model does with tens of minutes of
    a speaker, against which the targets' 2 minutes compare."""
    from personalize.inference import generate_for_windows

    test = evaluation_windows(speaker.test)
    phase = frame_phases(speaker)
    median = summary(median_baseline(speaker.train, speaker.test), test, agent.stats, phase)
    model = summary(
        generate_for_windows(agent.model, agent.stats, test, 0), test, agent.stats, phase
    )
    print(f"{speaker.name} (the source), PCK / in a stroke / at rest while speaking / in a pause:")
    for label, scores in (("median pose", median), ("source model", model)):
        parts = " / ".join(f"{scores[f'pck_{p}']:.3f}" for p in PHASES)
        print(f"  {label:>12}: {scores['pck']:.3f} / {parts}", flush=True)


def phase_probe(features: np.ndarray, phase: np.ndarray) -> tuple[float, float]:
    """Cross-validated accuracy of a logistic probe of stroke (phase 0) against rest while
    speaking (phase 1) from ``(N, 64, C)`` features of the same frames, and the majority
    class's share."""
    x, y = features.reshape(-1, features.shape[-1]), phase.reshape(-1)
    groups = np.repeat(np.arange(len(features)) // 4, features.shape[1])
    keep = y < 2
    probe = make_pipeline(StandardScaler(), LogisticRegression(C=0.01, max_iter=2000))
    scores = cross_val_score(probe, x[keep], y[keep], groups=groups[keep], cv=GroupKFold(5))
    return float(scores.mean()), float(max(np.mean(y[keep] == 0), np.mean(y[keep] == 1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument(
        "--corpus", choices=("synthetic", "check"), default="synthetic",
        help="the default synthetic corpus, or bench/check_corpus.py's (real speakers' statistics)",
    )  # fmt: skip
    parser.add_argument("--targets", default=None, help="default: the corpus's targets")
    parser.add_argument("--adapter", action="store_true", help="also learn the default adapter")
    parser.add_argument(
        "--strategy",
        default="adapter",
        help="with --adapter, the strategy to learn instead (default settings, learned first); "
        "its rows keep the names adapter, adapter+readout and adapter+median",
    )
    parser.add_argument(
        "--settings", type=json.loads, default={},
        help="with --adapter, a JSON object of strategy settings (pose_modes, iterations, ...)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    agent = Agent.load(args.source, device="cpu")
    stats = agent.stats
    corpus = load_corpus(args.corpus)
    targets = args.targets.split(",") if args.targets else [t.name for t in corpus.targets]
    source_phases(agent, corpus.source)
    rows = []
    probes: dict[str, dict[str, tuple[float, float]]] = {}
    adapter_rows = ("adapter", "adapter+readout", "adapter+median")
    readouts = (*READOUTS, *adapter_rows) if args.adapter else READOUTS
    for name in targets:
        speaker = corpus.speaker(name)
        test = evaluation_windows(speaker.test)
        phase = frame_phases(speaker)
        assert phase.shape == test.poses.shape[:2]
        shares = np.bincount(phase.ravel(), minlength=len(PHASES)) / phase.size

        test_features = {k: frame_features(agent, test.audio, k) for k in ("encoder", "unet")}
        probes[name] = {
            kind: phase_probe(with_context(test_features[kind], 4), phase) for kind in test_features
        }
        for seed in [int(s) for s in args.seeds.split(",")]:
            subset = speaker.train.subset(minutes=2, seed=seed)
            train = subset.windows(length=WINDOW, hop=HOP)
            y = stats.encode(train.poses).reshape(len(train.poses) * WINDOW, -1)
            # Folds of whole 64-frame windows' frames (neighbouring windows overlap, so
            # each fold takes a run of them).
            groups = np.repeat(np.arange(len(train.poses)) * FOLDS // len(train.poses), WINDOW)
            median_poses = median_baseline(subset, speaker.test)
            median = summary(median_poses, test, stats, phase)
            row = {"speaker": name, "seed": seed, "median": median["pck"], "median_pose": median}
            row["phase_shares"] = dict(zip(PHASES, shares.tolist(), strict=True))
            row["retrieval"] = summary(retrieval_baseline(subset, speaker.test), test, stats, phase)
            train_features = {k: frame_features(agent, train.audio, k) for k in test_features}
            made_by = {}
            for readout in READOUTS:
                kind, reach = readout.split("±")
                x = with_context(train_features[kind], int(reach))
                xt = with_context(test_features[kind], int(reach))
                x, xt = x.reshape(-1, x.shape[-1]), xt.reshape(-1, xt.shape[-1])
                mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
                ridge = fit_readout((x - mean) / std, y, groups)
                guess = ridge.predict((xt - mean) / std).astype(np.float32)
                made_by[readout] = stats.decode(guess.reshape(len(test.poses), WINDOW, -1))
                row[readout] = summary(
                    made_by[readout], test, stats, phase, alpha=float(ridge.alpha)
                )
            if args.adapter:
                learner = copy.deepcopy(agent)
                learner.path = None
                torch.manual_seed(seed)
                learner.learn_speaker(
                    name, subset, strategy=args.strategy, seed=seed, holdout=0.0, **args.settings
                )
                _, made = score_learned(learner, [Task(name, subset, speaker.test)], 1)
                made = made[name].reshape(test.poses.shape)
                row["adapter"] = summary(made, test, stats, phase)
                both = (made + made_by["unet±4"]) / 2
                row["adapter+readout"] = summary(both, test, stats, phase)
                halved = (made + median_poses) / 2
                row["adapter+median"] = summary(halved, test, stats, phase)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\n{'speaker':>10} {'median':>7} " + " ".join(f"{r:>22}" for r in readouts))
    print(f"{'':>10} {'PCK':>7} " + " ".join(f"{'PCK / div / gap':>22}" for _ in readouts))
    for name in targets:
        mine = [r for r in rows if r["speaker"] == name]
        cells = []
        for readout in readouts:
            m = {k: statistics.mean(r[readout][k] for r in mine) for k in mine[0][readout]}
            cells.append(f"{m['pck']:.3f} / {m['diversity']:.2f} / {m['grounding_pck']:.3f}")
        median = statistics.mean(r["median"] for r in mine)
        print(f"{name:>10} {median:>7.3f} " + " ".join(f"{c:>22}" for c in cells))
    print("\nPCK in a stroke / at rest while speaking / at rest in a pause (share of frames)")
    header = ("median", "retrieval", *readouts)
    print(f"{'speaker':>10} {'shares':>16} " + " ".join(f"{r:>21}" for r in header))
    for name in targets:
        mine = [r for r in rows if r["speaker"] == name]
        cells = []
        for readout in ("median_pose", "retrieval", *readouts):
            parts = [statistics.mean(r[readout][f"pck_{p}"] for r in mine) for p in PHASES]
            cells.append(" / ".join(f"{v:.3f}" for v in parts))
        share = " / ".join(f"{mine[0]['phase_shares'][p]:.2f}" for p in PHASES)
        print(f"{name:>10} {share:>16} " + " ".join(f"{c:>21}" for c in cells))
    print("\nProbe of stroke against rest while speaking, held-out frames (majority class)")
    for name, by_kind in probes.items():
        cells = " ".join(
            f"{k}±4 {acc:.3f} ({majority:.3f})" for k, (acc, majority) in by_kind.items()
        )
        print(f"{name:>10} {cells}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "phase_probes": probes}, indent=1))


if __name__ == "__main__":
    main()
