"""Is the generated motion late or early? PCK of a benchmark cell's poses shifted in time.

Issue 11: the strategies score little above a speaker's median pose. One possible cause is a
timing error: gestures of the right shape made some frames before or after the truth's (a
target speaker's lag differs from the source speaker's by up to a third of a second in the
synthetic corpus). This script reads the generated held-out poses a ``personalize benchmark``
cell saved (``poses_exp<i>.npz``, non-overlapping 64-frame test windows) and scores them
against the true poses moved by ``k`` frames within each window (frame ``f`` of the generated
window against frame ``f - k`` of the truth: ``k > 0`` means the model is late), on the same
true frames for every ``k`` (each window's first and last ``--max-shift`` frames left out). A
model that is on time peaks at ``k = 0``; the fall on either side says how sharply PCK depends
on timing.

Usage::

    python bench/bench_timing.py runs/synthetic-2min/cells/cdiffgan/seed0/poses_exp3.npz \
        [--corpus-seed 0] [--max-shift 8] [--json out.json]

Only for the synthetic corpus (the truth is rebuilt from ``synthetic.make_corpus``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from personalize import synthetic
from personalize.data.experience import WINDOW
from personalize.metrics import pck


def shifted_pck(generated: np.ndarray, truth: np.ndarray, shift: int, margin: int) -> float:
    """PCK of ``(N, 64, 52, 2)`` generated windows against the truth moved by ``shift`` frames
    within each window: true frames ``margin .. 64 - margin`` (the same ones for every shift,
    so that a window's edge frames never enter one shift's score and not another's) against
    generated frames ``shift`` later."""
    if abs(shift) > margin:
        raise ValueError(f"shift {shift} is beyond the margin {margin}")
    true = truth[:, margin : WINDOW - margin]
    return pck(generated[:, margin + shift : WINDOW - margin + shift], true)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cells", nargs="+", type=Path, help="poses_exp<i>.npz files of cells")
    parser.add_argument("--corpus-seed", type=int, default=0)
    parser.add_argument("--max-shift", type=int, default=8, help="frames (15 fps)")
    parser.add_argument("--step", type=int, default=2)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    corpus = synthetic.make_corpus(seed=args.corpus_seed)
    truth = {t.name: t.test.windows(WINDOW, WINDOW).poses for t in corpus.targets}
    shifts = list(range(-args.max_shift, args.max_shift + 1, args.step))
    results = {}
    for path in args.cells:
        with np.load(path, allow_pickle=False) as z:
            generated = {k: z[k].reshape(-1, WINDOW, 52, 2) for k in z.files}
        print(path)
        print(f"  {'speaker':10s} " + " ".join(f"{k:>+6d}" for k in shifts) + "   best")
        for name, poses in generated.items():
            scores = [shifted_pck(poses, truth[name], k, args.max_shift) for k in shifts]
            best = shifts[int(np.argmax(scores))]
            print(f"  {name:10s} " + " ".join(f"{s:6.3f}" for s in scores) + f"   {best:+d}")
            by_shift = dict(zip(map(str, shifts), scores, strict=True))
            results.setdefault(str(path), {})[name] = by_shift
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
