"""Issue 11's targets, read from a benchmark run: per target speaker and strategy, met or not.

Reads the run's ``report.json`` (``personalize benchmark --out DIR`` writes it; add
``--finished-only`` to report a run that is still going) and prints, for each strategy asked
for and each target speaker, the mean ± std over seeds of

- the PCK margin over the better of the ``median`` and ``retrieval`` baselines, paired by seed
  (each seed's cell against the baselines of the same seed's training subset); target ≥ 0.03;
- the diversity ratio (target ≥ 0.85);
- BC relative to the truth's, in percent (target within ±10 %);
- the grounding gap in PCK (target ≥ 0.05);

and the strategy's Average Forgetting of PCK (target ≤ 0.01 for ``cdiffgan``). Nothing is
trained or scored here: the numbers are the run's own.

    python bench/bench_targets.py runs/synthetic-2min [--strategies cdiffgan,adapter] \\
        [--json targets.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from personalize.metrics import average_forgetting

MARGIN, DIVERSITY, BC_TOLERANCE, GROUNDING, FORGETTING = 0.03, 0.85, 0.10, 0.05, 0.01


def _final(cell: dict, key: str) -> dict[str, float]:
    """The cell's score of every target speaker after the last experience."""
    return dict(zip(cell["speakers"], cell["R"][key][-1], strict=True))


def per_seed(report: dict, strategy: str) -> dict[str, dict[str, list[float]]]:
    """``{speaker: {measure: [one value per seed]}}`` for one strategy of the run."""
    baselines = {record["seed"]: record["scores"] for record in report.get("baselines") or []}
    out: dict[str, dict[str, list[float]]] = {}
    for cell in sorted(report["cells"], key=lambda c: c["seed"]):
        if cell["strategy"] != strategy or cell["seed"] not in baselines:
            continue
        scores = baselines[cell["seed"]]
        pck, div = _final(cell, "pck"), _final(cell, "diversity")
        bc, gap = _final(cell, "bc"), _final(cell, "grounding_pck")
        for name in cell["speakers"]:
            base = scores[name]
            best = max(base["median"]["pck"], base["retrieval"]["pck"])
            entry = out.setdefault(name, {})
            entry.setdefault("pck", []).append(pck[name])
            entry.setdefault("margin", []).append(pck[name] - best)
            entry.setdefault("diversity", []).append(div[name])
            entry.setdefault("bc_vs_truth", []).append(bc[name] / base["truth"]["bc"] - 1.0)
            entry.setdefault("grounding_pck", []).append(gap[name])
    return out


def targets(report: dict, strategy: str) -> dict:
    """Means, stds and whether each target is met, per speaker, for one strategy."""
    seeds = sorted({c["seed"] for c in report["cells"] if c["strategy"] == strategy})
    forget = [
        average_forgetting(np.array(c["R"]["pck"], dtype=np.float64), higher_is_better=True)
        for c in report["cells"]
        if c["strategy"] == strategy
    ]
    speakers = {}
    for name, measures in per_seed(report, strategy).items():
        mean = {k: float(np.mean(v)) for k, v in measures.items()}
        std = {k: float(np.std(v)) for k, v in measures.items()}
        met = {
            "margin": mean["margin"] >= MARGIN,
            "diversity": mean["diversity"] >= DIVERSITY,
            "bc_vs_truth": abs(mean["bc_vs_truth"]) <= BC_TOLERANCE,
            "grounding_pck": mean["grounding_pck"] >= GROUNDING,
        }
        speakers[name] = {"mean": mean, "std": std, "met": met, "seeds": len(measures["pck"])}
    return {
        "seeds": seeds,
        "forget_pck": (float(np.mean(forget)), float(np.std(forget))) if forget else None,
        "speakers": speakers,
    }


CHECKS = (
    ("margin", "PCK margin >= 0.03"),
    ("diversity", "diversity >= 0.85"),
    ("bc_vs_truth", "BC within 10 %"),
    ("grounding_pck", "grounding gap >= 0.05"),
)
COLUMNS = (  # measure, format, scale, the target it is checked against
    ("pck", ".3f", 1.0, None),
    ("margin", "+.3f", 1.0, "margin"),
    ("diversity", ".3f", 1.0, "diversity"),
    ("bc_vs_truth", "+.1f", 100.0, "bc_vs_truth"),
    ("grounding_pck", ".3f", 1.0, "grounding_pck"),
)


def _cell(speaker: dict, key: str, fmt: str, scale: float, check: str | None) -> str:
    mean, std = speaker["mean"][key] * scale, speaker["std"][key] * scale
    text = f"{mean:{fmt}} ± {std:{fmt.lstrip('+')}}"
    return text if check is None else f"{text} {'ok' if speaker['met'][check] else 'no'}"


def _print(strategy: str, result: dict) -> None:
    print(f"\n{strategy}, seeds {result['seeds']}")
    header = ("speaker", "PCK", "margin", "diversity", "BC vs truth %", "grounding gap")
    print("  " + "  ".join(f"{h:>17}" for h in header))
    for name, speaker in result["speakers"].items():
        row = [name] + [_cell(speaker, *column) for column in COLUMNS]
        print("  " + "  ".join(f"{c:>17}" for c in row))
    for key, label in CHECKS:
        hits = sum(s["met"][key] for s in result["speakers"].values())
        print(f"  {label}: {hits} of {len(result['speakers'])} targets")
    if result["forget_pck"] is not None:
        mean, std = result["forget_pck"]
        print(f"  PCK forgetting: {mean:+.3f} ± {std:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a benchmark --out folder (or its report.json)")
    parser.add_argument("--strategies", default="cdiffgan,adapter")
    parser.add_argument("--json", type=Path, help="also write the numbers here")
    args = parser.parse_args()
    path = args.run / "report.json" if args.run.is_dir() else args.run
    report = json.loads(path.read_text())
    results = {s: targets(report, s) for s in args.strategies.split(",")}
    for strategy, result in results.items():
        _print(strategy, result)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
