"""Do two benchmark runs agree? Compares the records of every cell of two run folders.

    python bench/bench_equivalence.py RUN_A RUN_B [--tolerance 1e-6]

Per cell (strategy × seed) it compares the R matrices of ``cells/<strategy>/seed<k>.json``,
the per-step records of ``cells/<strategy>/seed<k>/steps.json`` (R rows, losses, iterations,
memory) and the generated held-out poses ``poses_exp<i>.npz``; per seed the baselines of
``baselines/seed<k>.json``. Wall times are not compared. Prints the largest absolute
difference per record and overall; exits 1 when it is above the tolerance or when the two
runs do not hold the same records (a NaN against a number, a missing cell or key counts as
an infinite difference).

Made for issue 14: a refactor must leave the benchmark's records as they were (same seeds,
same numbers), e.g. the small configuration ``personalize benchmark --seeds 1 --iterations 8
--pretrain-iterations 20 --targets oliver,maher --workers 1`` run before and after.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

IGNORED = {"seconds"}
"""Keys that differ between two runs of the same computation (wall time)."""


def largest_difference(a, b, ignored: frozenset[str] | set[str] = frozenset()) -> float:
    """The largest absolute difference between two JSON values of the same shape.

    Numbers compare by absolute difference (NaN equals NaN); strings, booleans and None must
    be equal; dicts and lists must have the same keys and lengths. Any mismatch is ``inf``.
    """
    if isinstance(a, dict) and isinstance(b, dict):
        keys = (set(a) | set(b)) - set(ignored)
        if set(a) - set(ignored) != set(b) - set(ignored):
            return math.inf
        return max((largest_difference(a[k], b[k], ignored) for k in keys), default=0.0)
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return math.inf
        pairs = zip(a, b, strict=True)
        return max((largest_difference(x, y, ignored) for x, y in pairs), default=0.0)
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        if isinstance(b, bool):
            return math.inf
        if math.isnan(a) or math.isnan(b):
            return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
        return abs(float(a) - float(b))
    return 0.0 if a == b else math.inf


def _json(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def _poses_difference(a: Path, b: Path) -> float:
    """Largest difference of the generated poses of one cell folder (``inf``: files differ)."""
    names_a = sorted(p.name for p in a.glob("poses_exp*.npz"))
    names_b = sorted(p.name for p in b.glob("poses_exp*.npz"))
    if names_a != names_b:
        return math.inf
    worst = 0.0
    for name in names_a:
        with np.load(a / name) as za, np.load(b / name) as zb:
            if sorted(za.files) != sorted(zb.files):
                return math.inf
            for key in za.files:
                x, y = za[key], zb[key]
                if x.shape != y.shape:
                    return math.inf
                worst = max(worst, float(np.max(np.abs(x.astype(np.float64) - y))))
    return worst


def compare(a: Path, b: Path, strategies: set[str] | None = None) -> dict[str, dict[str, float]]:
    """``{record: {part: largest difference}}`` of every cell and baseline record of ``a``
    and ``b`` (a record only one run holds is ``inf``), or of the cells of ``strategies``."""
    out: dict[str, dict[str, float]] = {}
    cells = sorted(
        {p.relative_to(root / "cells") for root in (a, b) for p in root.glob("cells/*/seed*.json")}
    )
    if strategies is not None:
        cells = [rel for rel in cells if rel.parts[0] in strategies]
    for rel in cells:
        name = str(rel.with_suffix(""))
        ca, cb = _json(a / "cells" / rel), _json(b / "cells" / rel)
        if ca is None or cb is None:
            out[name] = {"cell": math.inf}
            continue
        da, db = a / "cells" / rel.with_suffix(""), b / "cells" / rel.with_suffix("")
        sa, sb = _json(da / "steps.json"), _json(db / "steps.json")
        out[name] = {
            "R": largest_difference(ca.get("R"), cb.get("R")),
            "cell": largest_difference(ca, cb, IGNORED | {"R"}),
            "steps": largest_difference(sa, sb, IGNORED),
            "poses": _poses_difference(da, db),
        }
    seeds = sorted({p.name for root in (a, b) for p in root.glob("baselines/seed*.json")})
    for file in seeds:
        ba, bb = _json(a / "baselines" / file), _json(b / "baselines" / file)
        diff = math.inf if ba is None or bb is None else largest_difference(ba, bb)
        out[f"baselines/{Path(file).stem}"] = {"baselines": diff}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="a benchmark run folder")
    parser.add_argument("b", type=Path, help="another benchmark run folder")
    parser.add_argument("--tolerance", type=float, default=1e-6, help="largest allowed difference")
    parser.add_argument(
        "--strategies", help="compare only these strategies' cells (comma-separated; e.g. when "
        "B ran a subset of A's strategies)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    wanted = set(args.strategies.split(",")) if args.strategies else None
    for root in (args.a, args.b):
        if not (root / "cells").is_dir():
            parser.error(f"{root} is not a benchmark run folder (no cells/)")
    table = compare(args.a, args.b, wanted)
    if not table:
        print("no cell records to compare", file=sys.stderr)
        return 1
    width = max(len(name) for name in table)
    overall = 0.0
    for name, parts in table.items():
        worst = max(parts.values())
        overall = max(overall, worst)
        detail = "  ".join(f"{k} {v:.3g}" for k, v in parts.items())
        print(f"{name:<{width}}  max {worst:.3g}   ({detail})")
    verdict = "agree" if overall <= args.tolerance else "DIFFER"
    print(f"overall largest absolute difference: {overall:.3g} (tolerance {args.tolerance:g}): "
          f"the runs {verdict}")  # fmt: skip
    return 0 if overall <= args.tolerance else 1


if __name__ == "__main__":
    sys.exit(main())
