"""Which part of the speech the source model reads: linear probes of its features (issue 11).

``bench/bench_oracle.py`` shows that, given the true speech events, 2 minutes teach a linear
readout almost all of a synthetic speaker's gestures. This script asks how much of those events
the source model's own features carry. For every stressed syllable of a speaker's clips it
takes features at the syllable's nucleus (the frame a stroke is aligned to) and fits a
logistic-regression probe, on the train clips, for each part of the acoustic context bin that
picks the stroke (``personalize/synthetic/gestures.py``): the pitch tertile (3 classes), long
and loud (2 each), and the bin itself (12); then scores it on the held-out clips, beside the
majority class. Features:

- ``mel``: the log-mel input itself (mean of the 64 bands over ±2 pose frames around the
  nucleus, and their deviation from the clip's mean): what is there to be read;
- ``encoder``: the source model's audio-encoder output at the nucleus frame;
- ``unet``: the U-Net output (with the source speaker's style row), what the decoder reads;
- ``mel±6`` and ``unet±6``: the same two over ±6 pose frames (0.4 s) around the nucleus,
  averaged into 9 time slices and concatenated, so that a linear probe can compare a
  syllable with its neighbourhood (its length, and its pitch and level against the frames
  around it). The U-Net's slices stay inside the syllable's 64-frame window (its edge frame
  repeats where the context passes the window's edge).

Features are computed on the non-overlapping 64-frame windows the benchmark scores.

Besides those four parts, ``stroke`` is the speaker's own stroke for the bin (its grounding
table, 4–6 classes), and ``fires`` whether the syllable fires a stroke at all (the speaker's
refractory time, ``plan_strokes``): the *when* beside the *which*. After each row, the bin
probe's errors are split by whether the guessed bin and the true one fire the same stroke of
the *source* speaker: a source that learned only what its own grounding table needs would
merge the bins that table maps to one stroke, and its errors would fall inside those classes
far more often than chance.

Usage::

    python bench/bench_probe.py --source runs/ablation/synth-bench/source
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from personalize import Agent, synthetic
from personalize.data.audio import AUDIO_FPS
from personalize.data.experience import WINDOW, audio_span
from personalize.data.poses import FPS
from personalize.synthetic.gestures import _PITCH_TERTILE, context_bins, plan_strokes

PARTS = ("pitch", "long", "loud", "bin", "stroke", "fires")
FEATURES = ("mel", "encoder", "unet", "mel±6", "unet±6")
CONTEXT = 6  # pose frames either side of the nucleus for the ``±6`` features
SLICES = 9  # time slices the context is averaged into
MEL_REACH = round(CONTEXT * AUDIO_FPS / FPS)  # the same context in audio frames


def _slices(frames: np.ndarray) -> np.ndarray:
    """``(T, C)`` frames averaged into :data:`SLICES` consecutive slices, concatenated."""
    return np.concatenate([part.mean(axis=0) for part in np.array_split(frames, SLICES)])


@torch.no_grad()
def syllable_rows(agent: Agent, speaker: synthetic.SpeakerData, split: str) -> dict:
    """Features and labels of every stressed syllable of ``split``'s clips."""
    gen = agent.model.generator.eval()
    feats: dict[str, list] = {f: [] for f in FEATURES}
    labels: dict[str, list] = {p: [] for p in (*PARTS, "clip", "syllable")}
    grounding = np.asarray(speaker.style.grounding)
    for i in range(len(speaker.specs(split))):
        clip = speaker.synthesize(split, i)
        ev = clip.events
        frames = len(clip.poses)
        starts = list(range(0, frames - WINDOW + 1, WINDOW))
        audio = np.stack([audio_span(clip.features, s, WINDOW) for s in starts])
        a = torch.from_numpy(audio)
        enc = gen.encode_audio(a).numpy()  # (W, hidden, 64)
        ctx = gen.encode(a, torch.zeros(len(a), dtype=torch.long)).features.numpy()
        mel_mean = clip.features.mean(axis=0)
        bins = context_bins(ev)
        fired = set(plan_strokes(speaker.style, ev).syllable.tolist())
        for k in np.flatnonzero(ev.stressed):
            f = int(round(ev.nucleus_center[k] * FPS))
            w, t = divmod(f, WINDOW)
            if w >= len(starts):
                continue
            a0 = round(f * AUDIO_FPS / FPS)
            half = round(2 * AUDIO_FPS / FPS)  # ±2 pose frames
            mel = clip.features[max(0, a0 - half) : a0 + half + 1].mean(axis=0)
            feats["mel"].append(np.concatenate([mel, mel - mel_mean]))
            feats["encoder"].append(enc[w, :, t])
            feats["unet"].append(ctx[w, :, t])
            near = np.clip(np.arange(a0 - MEL_REACH, a0 + MEL_REACH + 1), 0, len(clip.features) - 1)
            feats["mel±6"].append(_slices(clip.features[near] - mel_mean))
            near = np.clip(
                np.arange(t - CONTEXT, t + CONTEXT + 1), 0, WINDOW - 1
            )  # edge frames repeat
            feats["unet±6"].append(_slices(ctx[w][:, near].T))
            labels["pitch"].append(
                int(np.digitize(ev.z_pitch[k], [-_PITCH_TERTILE, _PITCH_TERTILE]))
            )
            labels["long"].append(int(ev.z_length[k] > 0))
            labels["loud"].append(int(ev.z_loud[k] > 0))
            labels["bin"].append(int(bins[k]))
            labels["stroke"].append(int(grounding[bins[k]]))
            labels["fires"].append(int(k in fired))
            labels["clip"].append(i)
            labels["syllable"].append(int(k))
    return {k: np.asarray(v) for k, v in {**feats, **labels}.items()}


def fit_probe(train: dict, feat: str, part: str):
    """The logistic-regression probe of ``part`` from ``feat`` features."""
    probe = make_pipeline(StandardScaler(), LogisticRegression(C=0.1, max_iter=2000))
    return probe.fit(train[feat], train[part])


def source_class_errors(
    probe, test: dict, feat: str, source_grounding: np.ndarray
) -> tuple[float, float]:
    """Share of the bin probe's held-out errors whose guessed bin fires the same stroke of the
    source speaker as the true bin, and that share if wrong guesses were drawn uniformly from
    the other 11 bins."""
    guess = probe.predict(test[feat])
    wrong = guess != test["bin"]
    if not wrong.any():
        return 0.0, 0.0
    same = source_grounding[guess[wrong]] == source_grounding[test["bin"][wrong]]
    sizes = np.bincount(source_grounding)[source_grounding[test["bin"][wrong]]]
    return float(same.mean()), float(np.mean((sizes - 1) / (len(source_grounding) - 1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--speakers", default="lec_cosmic,oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    agent = Agent.load(args.source, device="cpu")
    corpus = synthetic.make_corpus(seed=0)
    source_grounding = np.asarray(corpus.source.style.grounding)
    results = []
    print(
        f"{'speaker':>10} {'features':>8} "
        + " ".join(f"{p:>7}" for p in PARTS)
        + "  bin errors in a source stroke class (chance)"
    )
    for name in args.speakers.split(","):
        speaker = corpus.speaker(name)
        train, test = syllable_rows(agent, speaker, "train"), syllable_rows(agent, speaker, "test")
        chance = {p: float(np.mean(test[p] == np.bincount(train[p]).argmax())) for p in PARTS}
        print(f"{name:>10} {'majority':>8} " + " ".join(f"{chance[p]:>7.2f}" for p in PARTS))
        for feat in FEATURES:
            row = {
                "speaker": name,
                "features": feat,
                "syllables": [len(train["bin"]), len(test["bin"])],
            }
            for part in PARTS:
                probe = fit_probe(train, feat, part)
                row[part] = float(probe.score(test[feat], test[part]))
                if part == "bin":
                    row["source_class_errors"], row["source_class_chance"] = source_class_errors(
                        probe, test, feat, source_grounding
                    )
            row["chance"] = chance
            results.append(row)
            print(
                f"{name:>10} {feat:>8} "
                + " ".join(f"{row[p]:>7.2f}" for p in PARTS)
                + f"  {row['source_class_errors']:.3f} ({row['source_class_chance']:.3f})",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
