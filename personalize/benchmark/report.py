"""The benchmark's report: the SPEC 7 table, report.json/report.md and the plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from personalize import metrics
from personalize.benchmark.protocol import PUBLISHED
from personalize.continual import (  # noqa: F401 - LOWER_IS_BETTER: its old import path
    LOWER_IS_BETTER,
    higher_is_better,
    plot_forgetting,
)

BASELINE_ROWS = ("median", "retrieval", "source", "source_matched", "truth")
"""Baseline rows of the tables (``truth``: the motion scores of the real poses;
``source_matched``: only in runs scored after motion matching)."""

PER_SPEAKER = (
    ("pck", "PCK ↑", ".3f"),
    ("bc", "BC", ".3f"),
    ("diversity", "diversity ratio", ".2f"),
    ("grounding_pck", "grounding gap PCK ↑", ".3f"),
)
"""Metrics given per target speaker (the issue-11 targets are per speaker)."""


def cell_scores(cell: dict) -> dict[str, float]:
    """Average Final and Average Forgetting of every metric of one cell."""
    out: dict[str, float] = {}
    for key, rows in cell["R"].items():
        r = np.array(rows, dtype=np.float64)
        out[f"final_{key}"] = metrics.average_final(r)
        out[f"forget_{key}"] = metrics.average_forgetting(r, higher_is_better=higher_is_better(key))
    out["seconds"] = float(np.sum(cell["seconds"]))
    out["memory_bytes"] = float(cell["memory_bytes"])
    return out


def _mean_std(values: list[dict[str, float]]) -> tuple[dict, dict]:
    """Mean and std over the dicts that have each key (keys missing from older records are
    averaged over the records that have them; a key no record has is absent)."""
    keys = list(dict.fromkeys(k for v in values for k in v))
    mean, std = {}, {}
    for k in keys:
        xs = np.array([v[k] for v in values if k in v and v[k] is not None], dtype=np.float64)
        mean[k] = float(np.mean(xs)) if xs.size else float("nan")
        std[k] = float(np.std(xs)) if xs.size else float("nan")
    return mean, std


def summarize(result: dict) -> dict[str, dict]:
    """Mean and std over seeds of every cell score, per strategy (in run order)."""
    by_strategy: dict[str, list[dict]] = {}
    for cell in result["cells"]:
        by_strategy.setdefault(cell["strategy"], []).append(cell)
    summary = {}
    for name, cells in by_strategy.items():
        mean, std = _mean_std([cell_scores(c) for c in cells])
        summary[name] = {
            "seeds": [c["seed"] for c in cells],
            "keeps": cells[0]["keeps"],
            "mean": mean,
            "std": std,
        }
    return summary


def summarize_baselines(result: dict) -> dict[str, dict]:
    """Mean and std over seeds of each baseline's score averaged over the target speakers.

    The average over targets is what Average Final is for a strategy (the mean over speakers
    of the last R row), so the rows compare. Runs saved before the baselines existed have none
    (an empty dict).
    """
    records = result.get("baselines") or []
    out: dict[str, dict] = {}
    for which in BASELINE_ROWS:
        per_seed, seeds = [], []
        for record in records:
            rows = [s[which] for s in record["scores"].values() if which in s]
            if rows:
                mean, _ = _mean_std(rows)
                per_seed.append({f"final_{k}": v for k, v in mean.items()})
                seeds.append(record["seed"])
        if per_seed:
            mean, std = _mean_std(per_seed)
            out[which] = {"seeds": seeds, "keeps": "—", "mean": mean, "std": std}
    return out


def per_speaker(result: dict, key: str) -> dict[str, dict[str, tuple[float, float, int]]]:
    """``{row: {speaker: (mean, std, seeds)}}`` of the final ``key`` per target speaker.

    Rows are the strategies (R[M-1][j] over seeds) then the baselines (over seeds).
    """
    table: dict[str, dict[str, list[float]]] = {}
    for cell in result["cells"]:
        rows = cell["R"].get(key)
        if rows is None:
            continue
        final = rows[-1]
        entry = table.setdefault(cell["strategy"], {})
        for name, value in zip(cell["speakers"], final, strict=True):
            entry.setdefault(name, []).append(np.nan if value is None else float(value))
    for record in result.get("baselines") or []:
        for name, scores in record["scores"].items():
            for which in BASELINE_ROWS:
                value = scores.get(which, {}).get(key)
                if value is not None:
                    table.setdefault(which, {}).setdefault(name, []).append(float(value))
    return {
        row: {
            n: (float(np.nanmean(v)), float(np.nanstd(v)), int(np.count_nonzero(~np.isnan(v))))
            for n, v in by.items()
            if not np.all(np.isnan(v))
        }
        for row, by in table.items()
    }


def _format_spread(mean: float, std: float, seeds: int, fmt: str) -> str:
    """``mean ± std``; the mean alone from one seed, whose spread is unknown, not 0."""
    return f"{mean:{fmt}} ± {std:{fmt}}" if seeds > 1 else f"{mean:{fmt}}"


def _pm(entry: dict, key: str, fmt: str) -> str:
    """``mean ± std`` of a summary entry ('' when the key is missing or NaN: older runs)."""
    mean, std = entry["mean"].get(key), entry["std"].get(key)
    if mean is None or not np.isfinite(mean):
        return ""
    return _format_spread(mean, std, len(entry["seeds"]), fmt)


def markdown_table(
    summary: dict[str, dict], minutes: float, baselines: dict[str, dict] | None = None
) -> str:
    """The SPEC 7 table, measured, with the published figures and the baselines beside it.

    Motion columns: BC (compare with the ``truth`` row), diversity ratio (1 is the truth's
    spread), its forgetting (the same average as PCK's: a strategy can keep a speaker's poses
    and lose their motion, issue 11) and the grounding gaps (PCK and BC with the window's own
    speech minus with another window's; 0 for a method that ignores speech).
    """
    lines = [
        "| strategy | seeds | keeps | memory (bytes) | final FID ↓ | final PCK ↑ "
        "| forgetting FID ↓ | forgetting PCK ↓ | final BC | final diversity "
        "| forgetting diversity ↓ | grounding PCK ↑ | grounding BC ↑ | wall time (s) "
        f"| published FID / PCK \\| forgetting ({minutes:g} min, PATS) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    motion = ("final_bc", "final_diversity", "forget_diversity", "final_grounding_pck",
              "final_grounding_bc")  # fmt: skip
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
            + " | ".join(_pm(e, k, ".3f") for k in motion)
            + f" | {_pm(e, 'seconds', '.0f')} | {pub_txt} |"
        )
    for name, e in (baselines or {}).items():
        lines.append(
            f"| *{name}* (baseline) | {len(e['seeds'])} | — | — | "
            f"{_pm(e, 'final_fid', '.1f')} | {_pm(e, 'final_pck', '.3f')} | — | — | "
            + " | ".join("—" if k.startswith("forget") else _pm(e, k, ".3f") for k in motion)
            + " | — | — |"
        )
    return "\n".join(lines)


def per_speaker_table(result: dict, key: str, label: str, fmt: str) -> str:
    """Markdown: the final ``key`` of every strategy and baseline per target speaker."""
    table = per_speaker(result, key)
    speakers = list(dict.fromkeys(n for c in result["cells"] for n in c["speakers"]))
    lines = [
        f"| {label} | " + " | ".join(speakers) + " |",
        "|---" * (len(speakers) + 1) + "|",
    ]
    for row, by in table.items():
        name = f"*{row}* (baseline)" if row in BASELINE_ROWS else row
        cells = [_format_spread(*by[n], fmt) if n in by else "" for n in speakers]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(result: dict, out: str | Path, data=None) -> Path:
    """Write report.json, report.md and (when matplotlib is installed) the plots."""
    out = Path(out)
    summary = summarize(result)
    baselines = summarize_baselines(result)
    minutes = result["config"]["minutes"]
    report = {"config": result["config"], "summary": summary, "cells": result["cells"],
              "seconds": result.get("seconds"), "baseline_summary": baselines,
              "baselines": result.get("baselines") or []}  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True))
    seeds = result["config"]["seeds"]
    segment = result["config"].get("match_motion")
    weight = result["config"].get("match_audio_weight") or 0.0  # runs before it: poses only
    speech = f"speech weight {weight:g}" if weight else "poses only"
    matching = (
        f" Every speaker is scored after motion matching ({segment}-frame segments against its "
        f"own training subset, {speech}, `personalize.matching`): not the published protocol. "
        "Every scored pose then comes from the speaker's own recordings, so matching hides "
        "forgetting (a strategy that forgot a speaker is still snapped to that speaker's "
        "motion); compare with *source_matched*, the unadapted source matched the same way."
        if segment
        else ""
    )
    md = [
        "# Continual personalization benchmark",
        "",
        f"{len(result['cells'])} cells: strategies {', '.join(summary)} × seeds {seeds}, "
        f"{minutes:g} min per new speaker, preset `{result['config']['preset']}`, data "
        f"`{result['config']['data'] or 'synthetic'}`. Mean ± std over seeds (the mean alone "
        "where one seed finished). Forgetting is "
        "positive when a speaker got worse than its best (SPEC 6). Baselines, per target "
        "speaker from each seed's training subset and averaged over the targets: *median* "
        "(its median training pose in every frame), *retrieval* (the poses of the training "
        "window nearest in speech), *source* (the pretrained model, unadapted), *truth* (the "
        "real poses' BC and grounding gaps). Blank cells: not recorded by the run." + matching,
        "",
        markdown_table(summary, minutes, baselines),
        "",
    ]
    if any(cell["R"].get("pck") for cell in result["cells"]):
        md += ["## Per target speaker (after the last experience)", ""]
        for key, label, fmt in PER_SPEAKER:
            if per_speaker(result, key):
                md += [per_speaker_table(result, key, label, fmt), ""]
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
        made.append(
            plot_forgetting(
                np.array(cell["R"]["pck"], dtype=np.float64), speakers,
                plot_dir / f"forgetting_{name}.png",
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
