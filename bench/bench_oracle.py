"""How much of a synthetic speaker 2 minutes can teach, given perfect parsing of the speech.

The synthetic corpus makes each speaker's strokes from the speech events by a known rule
(``personalize/synthetic/gestures.py``): a stressed syllable's acoustic context bin (pitch
tertile × long × loud, 12 bins) picks one of the speaker's 4–6 strokes through the speaker's
grounding table. A generator has to (1) parse the speech into those events and (2) learn the
speaker's mapping from bin to stroke pose from its 2 minutes. This script removes (1): it reads
the true events of every clip and gives a ridge regression, per frame, the weight of every
context bin's strokes at that frame (the corpus's own rise/hold/retract envelopes), then fits
the speaker's z-normalized poses from them. Two oracles:

- ``bins``: 12 features, one per context bin; the grounding table must be learned from data.
- ``strokes``: one feature per stroke of the speaker's vocabulary (the grounding table given).
- ``read``: as ``bins``, but each stroke is counted under the bin that a linear probe of the
  source model's U-Net features reads for its syllable (``bench/bench_probe.py``, fitted on the
  speaker's whole train split): the true timing, the source's own reading of the speech.

Each is fitted on the benchmark's 2-minute subset (the same 28 windows as ``subset(minutes=2,
seed=seed)``) and on the whole train split, and scored on the held-out clips as the benchmark
scores (:func:`personalize.evaluation.score_windows`), beside the median pose. The idle sway,
the syllable beats and the keypoint noise are not in the features: they bound what any
oracle of this kind can reach.

Usage::

    python bench/bench_oracle.py --source runs/ablation/synth-bench/source --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np
from sklearn.linear_model import Ridge

sys.path.insert(0, str(Path(__file__).resolve().parent))

from personalize import Agent, synthetic  # noqa: E402
from personalize.baselines import median_baseline  # noqa: E402
from personalize.data.experience import WINDOW  # noqa: E402
from personalize.data.poses import FPS  # noqa: E402
from personalize.evaluation import evaluation_windows, score_windows  # noqa: E402
from personalize.synthetic.body import _bump_weights  # noqa: E402
from personalize.synthetic.gestures import context_bins, plan_strokes  # noqa: E402
from personalize.synthetic.styles import NUM_CONTEXT_BINS  # noqa: E402


def clip_features(
    speaker: synthetic.SpeakerData, split: str, read: dict[tuple[int, int], int] | None = None
) -> list[dict[str, np.ndarray]]:
    """Per clip of ``split``: ``(T, 12)`` bin weights, ``(T, S)`` stroke weights, poses, and,
    with ``read`` (the bin a probe reads for ``(clip, syllable)``), ``(T, 12)`` weights of the
    bins as read (a fired syllable the probe has no reading of is left out)."""
    style = speaker.style
    out = []
    for i in range(len(speaker.specs(split))):
        clip = speaker.synthesize(split, i, features=False)
        plan = plan_strokes(style, clip.events)
        t = np.arange(len(clip.poses)) / FPS
        w = _bump_weights(t, plan)  # (T, strokes fired)
        bins = context_bins(clip.events)[plan.syllable]
        by_bin = np.zeros((len(t), NUM_CONTEXT_BINS))
        by_read = np.zeros((len(t), NUM_CONTEXT_BINS))
        by_stroke = np.zeros((len(t), len(style.strokes)))
        for k in range(w.shape[1]):
            by_bin[:, bins[k]] += w[:, k]
            by_stroke[:, plan.stroke[k]] += w[:, k]
            if read is not None and (i, int(plan.syllable[k])) in read:
                by_read[:, read[i, int(plan.syllable[k])]] += w[:, k]
        out.append({"bins": by_bin, "read": by_read, "strokes": by_stroke, "poses": clip.poses})
    return out


def probe_readings(agent: Agent, speaker: synthetic.SpeakerData) -> tuple[dict, dict, float]:
    """The context bin a U-Net-feature probe (``bench_probe.py``, fitted on the whole train
    split) reads for every stressed syllable of the train and test clips, and its held-out
    accuracy."""
    from bench_probe import fit_probe, syllable_rows

    train, test = syllable_rows(agent, speaker, "train"), syllable_rows(agent, speaker, "test")
    probe = fit_probe(train, "unet", "bin")

    def read(rows: dict) -> dict[tuple[int, int], int]:
        bins = probe.predict(rows["unet"])
        keys = zip(rows["clip"], rows["syllable"], bins, strict=True)
        return {(int(c), int(k)): int(b) for c, k, b in keys}

    return read(train), read(test), float(probe.score(test["unet"], test["bin"]))


def windows_of(clips: list[dict], starts: list[tuple[int, int]], key: str):
    x = np.stack([clips[c][key][s : s + WINDOW] for c, s in starts])
    y = np.stack([clips[c]["poses"][s : s + WINDOW] for c, s in starts])
    return x, y


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent (stats)")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--targets", default="oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--alpha", type=float, default=1.0, help="ridge penalty")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    agent = Agent.load(args.source, device="cpu")
    stats = agent.stats
    corpus = synthetic.make_corpus(seed=0)
    rows = []
    for name in args.targets.split(","):
        speaker = corpus.speaker(name)
        read_train, read_test, accuracy = probe_readings(agent, speaker)
        train_clips = clip_features(speaker, "train", read_train)
        test_clips = clip_features(speaker, "test", read_test)
        # The regenerated clips are the experience's clips, in order.
        assert np.allclose(train_clips[0]["poses"], speaker.train.clips[0].poses, atol=1e-5)
        assert np.allclose(test_clips[-1]["poses"], speaker.test.clips[-1].poses, atol=1e-5)
        test_exp = evaluation_windows(speaker.test)
        test_starts = [
            (c, s)
            for c, clip in enumerate(test_clips)
            for s in range(0, len(clip["poses"]) - WINDOW + 1, WINDOW)
        ]
        assert len(test_starts) == len(test_exp.poses)
        for seed in [int(s) for s in args.seeds.split(",")]:
            subset = speaker.train.subset(minutes=2, seed=seed)
            # The subset's chunks (the ridge is per frame, so their frames are its whole
            # training set).
            two_min = speaker.train.subset_chunks(minutes=2, seed=seed)
            whole = [(c, 0, len(clip["poses"])) for c, clip in enumerate(train_clips)]
            median = median_baseline(subset, speaker.test)
            row = {
                "speaker": name,
                "seed": seed,
                "median": score_windows(median, test_exp, stats)["pck"],
                "probe-accuracy": accuracy,
            }
            for key in ("bins", "read", "strokes"):
                for label, spans in (
                    ("2min", [(c, s, s + WINDOW) for c, s in two_min]),
                    ("all", whole),
                ):
                    x = np.concatenate([train_clips[c][key][a:b] for c, a, b in spans])
                    y = np.concatenate([train_clips[c]["poses"][a:b] for c, a, b in spans])
                    fit = Ridge(alpha=args.alpha).fit(x, stats.encode(y[None])[0])
                    xt, _ = windows_of(test_clips, test_starts, key)
                    pred = fit.predict(xt.reshape(-1, xt.shape[-1])).astype(np.float32)
                    poses = stats.decode(pred.reshape(len(test_starts), WINDOW, 96))
                    scores = score_windows(poses, test_exp, stats)
                    row[f"{key}-{label}"] = scores["pck"]
                    row[f"{key}-{label}-div"] = scores["diversity"]
            rows.append(row)
            print(
                json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
                flush=True,
            )
    keys = [k for k in rows[0] if k not in ("speaker", "seed")]
    print(f"\n{'speaker':>10} " + " ".join(f"{k:>15}" for k in keys))
    for name in args.targets.split(","):
        mine = [r for r in rows if r["speaker"] == name]
        print(
            f"{name:>10} " + " ".join(f"{statistics.mean(r[k] for r in mine):>15.3f}" for k in keys)
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
