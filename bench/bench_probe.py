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
- ``unet``: the U-Net output (with the source speaker's style row), what the decoder reads.

Features are computed on the non-overlapping 64-frame windows the benchmark scores.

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
from personalize.synthetic.gestures import _PITCH_TERTILE, context_bins

PARTS = ("pitch", "long", "loud", "bin")


@torch.no_grad()
def syllable_rows(agent: Agent, speaker: synthetic.SpeakerData, split: str) -> dict:
    """Features and labels of every stressed syllable of ``split``'s clips."""
    gen = agent.model.generator.eval()
    feats: dict[str, list] = {"mel": [], "encoder": [], "unet": []}
    labels: dict[str, list] = {p: [] for p in (*PARTS, "clip", "syllable")}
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
            labels["pitch"].append(
                int(np.digitize(ev.z_pitch[k], [-_PITCH_TERTILE, _PITCH_TERTILE]))
            )
            labels["long"].append(int(ev.z_length[k] > 0))
            labels["loud"].append(int(ev.z_loud[k] > 0))
            labels["bin"].append(int(bins[k]))
            labels["clip"].append(i)
            labels["syllable"].append(int(k))
    return {k: np.asarray(v) for k, v in {**feats, **labels}.items()}


def fit_probe(train: dict, feat: str, part: str):
    """The logistic-regression probe of ``part`` from ``feat`` features."""
    probe = make_pipeline(StandardScaler(), LogisticRegression(C=0.1, max_iter=2000))
    return probe.fit(train[feat], train[part])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True, help="a saved source agent")
    parser.add_argument("--speakers", default="lec_cosmic,oliver,maher,chemistry,ytch_prof")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))
    agent = Agent.load(args.source, device="cpu")
    corpus = synthetic.make_corpus(seed=0)
    results = []
    print(f"{'speaker':>10} {'features':>8} " + " ".join(f"{p:>13}" for p in PARTS))
    for name in args.speakers.split(","):
        speaker = corpus.speaker(name)
        train, test = syllable_rows(agent, speaker, "train"), syllable_rows(agent, speaker, "test")
        chance = {p: float(np.mean(test[p] == np.bincount(train[p]).argmax())) for p in PARTS}
        print(f"{name:>10} {'majority':>8} " + " ".join(f"{chance[p]:>13.2f}" for p in PARTS))
        for feat in ("mel", "encoder", "unet"):
            row = {
                "speaker": name,
                "features": feat,
                "syllables": [len(train["bin"]), len(test["bin"])],
            }
            for part in PARTS:
                row[part] = float(fit_probe(train, feat, part).score(test[feat], test[part]))
            row["chance"] = chance
            results.append(row)
            print(
                f"{name:>10} {feat:>8} " + " ".join(f"{row[p]:>13.2f}" for p in PARTS), flush=True
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
