"""How distinguishable are the speakers' inputs? A check behind a reading of docs/results.md.

MeRGAN-JTR/RA replay old speakers through G_{j-1}(X_new, e_old): the *new* speaker's speech with
an old speaker's id. That is a good stand-in for the old speakers' data only if the speakers'
inputs are alike. This script measures how alike they are on the synthetic corpus:

- a speaker classifier (scikit-learn logistic regression) on each 64-frame window's audio
  features pooled over time (mean and std of the 64 mel bands), trained on the speakers'
  train windows and scored on their test windows: chance is 1 / number of speakers;
- the Fréchet distance between two speakers' pooled features, next to the distance between
  the train and test windows of one speaker.

    python bench/bench_speaker_inputs.py            # the default corpus, make_corpus(seed=0)
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from personalize import synthetic
from personalize.data.experience import WINDOW, Experience
from personalize.metrics import frechet_distance


def pooled(experience: Experience) -> np.ndarray:
    """``(N, 128)``: per non-overlapping window, the mean and std over time of each mel band."""
    audio = experience.windows(hop=WINDOW).audio  # (N, T_a, 64)
    return np.concatenate([audio.mean(1), audio.std(1)], axis=1).astype(np.float64)


def fd(a: np.ndarray, b: np.ndarray) -> float:
    return frechet_distance(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus-seed", type=int, default=0)
    args = parser.parse_args()
    corpus = synthetic.make_corpus(seed=args.corpus_seed)
    names = [s.name for s in corpus.speakers]
    train = {s.name: pooled(s.train) for s in corpus.speakers}
    test = {s.name: pooled(s.test) for s in corpus.speakers}
    x = np.concatenate([train[n] for n in names])
    y = np.concatenate([[i] * len(train[n]) for i, n in enumerate(names)])
    xt = np.concatenate([test[n] for n in names])
    yt = np.concatenate([[i] * len(test[n]) for i, n in enumerate(names)])
    classifier = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    classifier.fit(x, y)
    accuracy = float((classifier.predict(xt) == yt).mean())
    within = {n: fd(train[n], test[n]) for n in names}
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]
    between = {f"{a}/{b}": fd(train[a], train[b]) for a, b in pairs}
    print(json.dumps({
        "speakers": names,
        "windows": {n: [len(train[n]), len(test[n])] for n in names},
        "speaker_id_accuracy_test": accuracy,
        "chance": 1 / len(names),
        "frechet_within_speaker_train_vs_test": within,
        "frechet_between_speakers_train": between,
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
