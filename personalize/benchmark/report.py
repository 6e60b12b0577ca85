"""The benchmark's report: the SPEC 7 table, report.json/report.md and the plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from personalize import metrics
from personalize.benchmark.protocol import PUBLISHED

LOWER_IS_BETTER = {"fid", "l1", "w1_speed"}


def cell_scores(cell: dict) -> dict[str, float]:
    """Average Final and Average Forgetting of every metric of one cell."""
    out: dict[str, float] = {}
    for key, rows in cell["R"].items():
        r = np.array(rows, dtype=np.float64)
        higher = key not in LOWER_IS_BETTER
        out[f"final_{key}"] = metrics.average_final(r)
        out[f"forget_{key}"] = metrics.average_forgetting(r, higher_is_better=higher)
    out["seconds"] = float(np.sum(cell["seconds"]))
    out["memory_bytes"] = float(cell["memory_bytes"])
    return out


def summarize(result: dict) -> dict[str, dict]:
    """Mean and std over seeds of every cell score, per strategy (in run order)."""
    by_strategy: dict[str, list[dict]] = {}
    for cell in result["cells"]:
        by_strategy.setdefault(cell["strategy"], []).append(cell)
    summary = {}
    for name, cells in by_strategy.items():
        scores = [cell_scores(c) for c in cells]
        keys = scores[0].keys()
        summary[name] = {
            "seeds": [c["seed"] for c in cells],
            "keeps": cells[0]["keeps"],
            "mean": {k: float(np.mean([s[k] for s in scores])) for k in keys},
            "std": {k: float(np.std([s[k] for s in scores])) for k in keys},
        }
    return summary


def _pm(entry: dict, key: str, fmt: str) -> str:
    return f"{entry['mean'][key]:{fmt}} ± {entry['std'][key]:{fmt}}"


def markdown_table(summary: dict[str, dict], minutes: float) -> str:
    """The SPEC 7 table, measured, with the published figures beside it."""
    lines = [
        "| strategy | seeds | keeps | memory (bytes) | final FID ↓ | final PCK ↑ "
        "| forgetting FID ↓ | forgetting PCK ↓ | wall time (s) "
        f"| published FID / PCK \\| forgetting ({minutes:g} min, PATS) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, e in summary.items():
        pub = PUBLISHED.get(name)
        pub_txt = (
            f"{pub['fid']} / {pub['pck']:.2f} \\| {pub['forget_fid']} / {pub['forget_pck']:.2f}"
            if pub and minutes == 2
            else "—"
        )
        lines.append(
            f"| {name} | {len(e['seeds'])} | {e['keeps']} | {e['mean']['memory_bytes']:,.0f} | "
            f"{_pm(e, 'final_fid', '.1f')} | {_pm(e, 'final_pck', '.3f')} | "
            f"{_pm(e, 'forget_fid', '.1f')} | {_pm(e, 'forget_pck', '.3f')} | "
            f"{_pm(e, 'seconds', '.0f')} | {pub_txt} |"
        )
    return "\n".join(lines)


def write_report(result: dict, out: str | Path, data=None) -> Path:
    """Write report.json, report.md and (when matplotlib is installed) the plots."""
    out = Path(out)
    summary = summarize(result)
    minutes = result["config"]["minutes"]
    report = {"config": result["config"], "summary": summary, "cells": result["cells"],
              "seconds": result.get("seconds")}  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    seeds = result["config"]["seeds"]
    md = [
        "# Continual personalization benchmark",
        "",
        f"{len(result['cells'])} cells: strategies {', '.join(summary)} × seeds {seeds}, "
        f"{minutes:g} min per new speaker, preset `{result['config']['preset']}`, data "
        f"`{result['config']['data'] or 'synthetic'}`. Mean ± std over seeds. Forgetting is "
        "positive when a speaker got worse than its best (SPEC 6).",
        "",
        markdown_table(summary, minutes),
        "",
    ]
    plots = _plots(result, out, data)
    if plots:
        md += ["## Plots", ""] + [f"![{p.stem}](plots/{p.name})" for p in plots]
    (out / "report.md").write_text("\n".join(md) + "\n")
    return out / "report.md"


def _plots(result: dict, out: Path, data) -> list[Path]:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return []
    from personalize import render

    plot_dir = out / "plots"
    plot_dir.mkdir(exist_ok=True)
    made: list[Path] = []
    first_seed = result["config"]["seeds"][0]
    for cell in result["cells"]:
        if cell["seed"] != first_seed:
            continue
        name, speakers = cell["strategy"], cell["speakers"]
        r = np.array(cell["R"]["pck"], dtype=np.float64)
        curve = metrics.forgetting_curve(r, higher_is_better=True)
        curves = {spk: curve[:, j] for j, spk in enumerate(speakers)}
        made.append(
            render.forgetting_plot(
                curves, plot_dir / f"forgetting_{name}.png",
                experiences=[f"after {s}" for s in speakers],
                title=f"{name}: PCK kept, (1 − forgetting) %",
            )
        )  # fmt: skip
        if data is None:
            continue
        truth = {n: test.windows(64, 64).poses.reshape(-1, 52, 2) for n, _, test in data.targets}
        cell_dir = out / "cells" / name / f"seed{cell['seed']}"
        last = len(speakers) - 1
        for i in sorted({0, last}):
            path = cell_dir / f"poses_exp{i}.npz"
            if not path.is_file():
                continue
            with np.load(path, allow_pickle=False) as z:
                generated = {k: z[k] for k in z.files}
            made.append(
                render.hand_heatmap(
                    generated, plot_dir / f"heatmap_{name}_exp{i}.png",
                    truth_by_name={k: truth[k] for k in generated},
                    title=f"{name} after experience {i + 1} ({speakers[i]})",
                )
            )  # fmt: skip
            if i == last:
                made.append(
                    render.speed_histogram(
                        generated, {k: truth[k] for k in generated},
                        plot_dir / f"speed_{name}.png",
                        title=f"{name}: joint speed, generated vs real",
                    )
                )  # fmt: skip
    return made
