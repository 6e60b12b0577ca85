"""How lively the synthetic corpus is, next to real PATS speakers (issue 11, item 1).

Prints, per speaker, the motion statistics that decide whether a benchmark on the corpus can
tell a model that gestures from one that holds a pose, for the synthetic speakers of
``make_corpus(seed)`` and for the real PATS speakers of ``../shared/reference/pats-stats``
(statistics published with AISLe, computed over each speaker's whole training split):

- ``wrist sd`` / ``elbow sd``: standard deviation over frames of the neck-relative wrist
  (elbow) coordinates, mean over x and y of both arms, pose units (shoulder 167);
- ``mode dist``: mean distance between a speaker's 8 k-means pose modes, over the elbow and wrist
  joints (the modes are clustered on the masked 96-d pose, as PATS/AISLe do; the real modes are
  rescaled per mode to shoulder 167, since the published centres are in another scale);
- ``rest spread`` (one number per corpus): the standard deviation between speakers of the mean
  elbow and wrist positions, mean over the 4 joints and x, y: how different the rest poses are.

Nothing here is tuned to a number: it reads the corpus as generated. Usage::

    .venv/bin/python bench/bench_corpus_stats.py [--seed 0] [--stats PATH] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans

from personalize import synthetic
from personalize.data.poses import MASKED_JOINTS, NUM_JOINTS

ARM_JOINTS = (2, 3, 5, 6)
"""Elbows and wrists: RElbow, RWrist, LElbow, LWrist."""

DEFAULT_STATS = Path(__file__).resolve().parents[1] / ".." / "shared" / "reference"
DEFAULT_STATS = DEFAULT_STATS / "pats-stats" / "pats_speaker_stats.npz"


def _kept() -> list[int]:
    return [j for j in range(NUM_JOINTS) if j not in MASKED_JOINTS]


def _mode_distance(modes: np.ndarray) -> float:
    """Mean pairwise distance of ``(M, 48, 2)`` mode centres over the elbow and wrist joints."""
    kept = _kept()
    idx = [kept.index(j) for j in ARM_JOINTS]
    arms = modes[:, idx]
    m = len(arms)
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    return float(np.mean([np.linalg.norm(arms[i] - arms[j], axis=-1).mean() for i, j in pairs]))


def synthetic_stats(poses: np.ndarray, seed: int = 0) -> dict[str, float | list[float]]:
    """The statistics of one speaker's ``(T, 52, 2)`` normalized poses."""
    p = np.asarray(poses, dtype=np.float64)
    rel = p - p[:, :1]
    sd = rel.std(axis=0)
    kept = _kept()
    flat = np.concatenate([rel[:, kept, 0], rel[:, kept, 1]], axis=1)  # x then y, as PATS
    km = KMeans(n_clusters=8, n_init=4, random_state=seed).fit(flat)
    modes = km.cluster_centers_.reshape(8, 2, len(kept)).transpose(0, 2, 1)
    return {
        "wrist_sd": float(sd[[3, 6]].mean()),
        "elbow_sd": float(sd[[2, 5]].mean()),
        "mode_dist": _mode_distance(modes),
        "rest": rel[:, list(ARM_JOINTS)].mean(axis=0).ravel().tolist(),
    }


def real_stats(path: Path) -> dict[str, dict]:
    """The same statistics for every real speaker in the PATS statistics file."""
    data = np.load(path)
    names = sorted({k.split("/")[0] for k in data.files})
    out = {}
    for name in names:
        mean, var = data[f"{name}/pose_mean"], data[f"{name}/pose_var"]
        sd = np.sqrt(var)
        sd_j = 0.5 * (sd[:NUM_JOINTS] + sd[NUM_JOINTS:])
        rest = np.stack([mean[list(ARM_JOINTS)], mean[[NUM_JOINTS + j for j in ARM_JOINTS]]], -1)
        entry = {
            "wrist_sd": float(sd_j[[3, 6]].mean()),
            "elbow_sd": float(sd_j[[2, 5]].mean()),
            "mode_dist": float("nan"),
            "rest": rest.ravel().tolist(),
        }
        key = f"{name}/pose_modes_8"
        if key in data.files:
            modes = data[key].reshape(8, 2, 48).transpose(0, 2, 1)
            shoulder = np.linalg.norm(modes[:, 0], axis=-1)  # RShoulder, first kept joint
            entry["mode_dist"] = _mode_distance(modes * (167.0 / shoulder)[:, None, None])
        out[name] = entry
    return out


def rest_spread(entries: dict[str, dict]) -> float:
    """Standard deviation between speakers of the mean elbow/wrist positions (mean over 8)."""
    rests = np.array([e["rest"] for e in entries.values()])
    return float(rests.std(axis=0).mean())


def _summary(entries: dict[str, dict], key: str) -> str:
    vals = np.array([e[key] for e in entries.values()], dtype=np.float64)
    vals = vals[np.isfinite(vals)]
    return f"{vals.min():.0f}-{vals.max():.0f} (median {np.median(vals):.0f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stats", type=Path, default=DEFAULT_STATS)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    corpus = synthetic.make_corpus(seed=args.seed)
    synth = {}
    for spk in corpus.speakers:
        poses = np.concatenate([c.poses for c in spk.train.clips], axis=0)
        synth[spk.name] = synthetic_stats(poses, seed=args.seed)
    real = real_stats(args.stats) if args.stats.is_file() else {}

    where = args.stats if real else "not found"
    version = synthetic.GENERATOR_VERSION
    print(f"synthetic corpus: make_corpus(seed={args.seed}), generator version {version}")
    print(f"real PATS statistics: {where}")
    print(f"{'speaker':16s} {'wrist sd':>9s} {'elbow sd':>9s} {'mode dist':>10s}")
    for title, group in (("synthetic", synth), ("real PATS", real)):
        print(f"-- {title}")
        for name, e in group.items():
            print(f"{name:16s} {e['wrist_sd']:9.1f} {e['elbow_sd']:9.1f} {e['mode_dist']:10.1f}")
    print()
    print(f"{'':16s} {'synthetic':>24s} {'real PATS':>24s}")
    for key in ("wrist_sd", "elbow_sd", "mode_dist"):
        print(f"{key:16s} {_summary(synth, key):>24s} {_summary(real, key) if real else '':>24s}")
    real_rest = f"{rest_spread(real):.0f}" if real else ""
    print(f"{'rest spread':16s} {rest_spread(synth):>24.0f} {real_rest:>24s}")
    if args.json:
        spread = {"synthetic": rest_spread(synth), "real": rest_spread(real) if real else None}
        record = {"synthetic": synth, "real": real, "rest_spread": spread}
        args.json.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
