"""``personalize demo``: the main job on the embedded synthetic corpus (SPEC 9).

1. Generate the seeded synthetic corpus (a source speaker and 4 target speakers).
2. Pretrain the source model, keeping 2 minutes of the source speaker's inputs (the product
   default of :meth:`Agent.pretrain`, so that ``cdiffgan`` does not forget it), or load it
   from the cache (``$PERSONALIZE_CACHE``, default ``~/.cache/personalize``, one folder per
   preset/seed/iterations written by :meth:`Agent.save` on the first run; the cache records
   the corpus, the iterations and the minutes kept, and a different setting pretrains anew).
3. Learn the targets one after another, each from a 2-minute subset, with the best available
   strategy (``cdiffgan``, else ``replay``, else ``finetune``); after each step score every
   speaker learned so far on its held-out test data, next to its ``median`` and ``retrieval``
   baselines (:mod:`personalize.baselines`, from the speaker's 2-minute subset).
4. Write to the output folder: the agent, ``scores.json`` (the R matrices, continual
   metrics and baselines), an animation of the last speaker next to the truth, a still frame
   of it, hand heat maps (generated vs truth) and the forgetting curves.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from personalize.errors import ConfigError, DataError, PersonalizeError

PREFERRED_STRATEGIES = ("cdiffgan", "replay", "finetune")
"""The demo's strategy when none is given: the first of these that is registered."""

PRETRAIN_ITERATIONS = 1000
"""Default source pretraining iterations of the demo (the ``cpu`` preset's schedule)."""


DEMO_CORPUS: dict[str, float] = {"source_minutes": 20.0, "test_minutes": 2.5}
"""Sizes of the demo corpus (target training minutes follow ``--minutes``)."""

ANIMATION_SECONDS = 8.0
"""Length of the rendered animation."""

METRICS = ("pck", "fid", "l1", "w1_speed")
"""Metrics kept in the R matrices of ``scores.json``."""


def cache_root() -> Path:
    """Where pretrained demo source models are cached (``$PERSONALIZE_CACHE`` wins)."""
    env = os.environ.get("PERSONALIZE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "personalize"


def cache_dir(preset: str, seed: int, iterations: int) -> Path:
    """The cache folder of one source model."""
    return cache_root() / f"source-{preset}-seed{seed}-it{iterations}"


def choose_strategy(requested: str | None) -> tuple[str, str]:
    """The strategy to use and a sentence saying why.

    Raises:
        UnknownStrategyError: if ``requested`` is not registered.
    """
    import strategies

    if requested is not None:
        strategies.get_strategy(requested)
        return requested, f"strategy: {requested} (requested)"
    known = strategies.available()
    for name in PREFERRED_STRATEGIES:
        if name in known:
            skipped = PREFERRED_STRATEGIES[: PREFERRED_STRATEGIES.index(name)]
            why = f" ({', '.join(skipped)} not available)" if skipped else ""
            return name, f"strategy: {name}{why}"
    raise ConfigError(
        f"none of the demo strategies {', '.join(PREFERRED_STRATEGIES)} is registered; "
        f"available: {', '.join(sorted(known)) or 'none'} (pass --strategy)"
    )


def _cache_meta(
    corpus_sizes: dict[str, Any], preset: str, seed: int, iterations: int, keep_inputs: float
) -> dict:
    from personalize import synthetic

    return {
        "kind": "personalize-demo-source",
        "preset": preset,
        "seed": seed,
        "iterations": iterations,
        "keep_inputs_minutes": keep_inputs,
        "corpus": corpus_sizes,
        "generator_version": synthetic.GENERATOR_VERSION,
    }


def _load_cached(path: Path, meta: dict) -> Any | None:
    """The cached source agent, or None when absent, stale or unreadable."""
    from personalize.agent import Agent

    try:
        if json.loads((path / "demo-cache.json").read_text()) != meta:
            return None
        return Agent.load(path)
    except (OSError, ValueError, PersonalizeError):
        return None


def _store_cache(agent_dir: Path, path: Path, meta: dict) -> bool:
    """Copy a freshly saved source agent into the cache (atomically; best effort)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        try:
            shutil.copytree(
                agent_dir, tmp, dirs_exist_ok=True, ignore=shutil.ignore_patterns(".lock")
            )
            (tmp / "demo-cache.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
            if path.exists():
                shutil.rmtree(path)
            os.replace(tmp, path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return True
    except OSError:
        return False


def _matrix(rows: list[list[float]]) -> list[list[float | None]]:
    return [[None if (v is None or math.isnan(v)) else float(v) for v in row] for row in rows]


def _step_table(
    step: int,
    names: list[str],
    r: dict[str, np.ndarray],
    source: str,
    source_scores: dict,
    baselines: dict[str, dict],
) -> Table:
    """Per-speaker PCK/FID after an experience, each beside its median/retrieval baselines."""
    from rich import box

    table = Table(
        title=f"after experience {step + 1}/{len(names)} ({names[step]})",
        title_justify="left",
        caption="median, retrieval: PCK of the speaker's baselines (personalize.baselines)",
        caption_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        show_edge=False,
    )
    table.add_column("speaker", no_wrap=True)
    for label in ("learned", "PCK ↑", "ΔPCK", "median", "retrieval", "FID ↓", "ΔFID"):
        table.add_column(label, justify="right", no_wrap=True)

    def base(name: str, which: str) -> str:
        value = baselines.get(name, {}).get(which, {}).get("pck")
        return "—" if value is None else f"{value:.3f}"

    for j in range(step + 1):
        pck, fid = r["pck"][step, j], r["fid"][step, j]
        dp, df = pck - r["pck"][j, j], fid - r["fid"][j, j]
        table.add_row(
            names[j],
            f"exp {j + 1}",
            f"{pck:.3f}",
            "" if j == step else f"{dp:+.3f}",
            base(names[j], "median"),
            base(names[j], "retrieval"),
            f"{fid:.1f}",
            "" if j == step else f"{df:+.1f}",
        )
    table.add_row(
        f"[dim]{source}[/dim]",
        "source",
        f"[dim]{source_scores['pck']:.3f}[/dim]",
        "",
        f"[dim]{base(source, 'median')}[/dim]",
        f"[dim]{base(source, 'retrieval')}[/dim]",
        f"[dim]{source_scores['fid']:.1f}[/dim]",
        "",
    )
    return table


def _generated_poses(agent: Any, exp: Any, speaker: str) -> tuple[np.ndarray, np.ndarray]:
    """Generated and true frames of every clip of ``exp``, pooled: ``(N, 52, 2)`` each."""
    gen, real = [], []
    for clip in exp.clips:
        poses = agent.generate(features=clip.audio, speaker=speaker)
        n = min(len(poses), len(clip.poses))
        gen.append(poses[:n])
        real.append(clip.poses[:n])
    return np.concatenate(gen), np.concatenate(real)


def _pictures(agent: Any, corpus: Any, out: Path) -> dict[str, str]:
    """Animation of the last speaker, a still frame, heat maps and forgetting curves."""
    from personalize import render
    from personalize.data.poses import FPS

    files: dict[str, str] = {}
    last = corpus.targets[-1]
    clip = last.test.clips[0]
    frames = min(len(clip.poses), int(ANIMATION_SECONDS * FPS))
    features = clip.crop(0, frames).audio
    poses = agent.generate(features=features, speaker=last.name)[:frames]
    truth = clip.poses[: len(poses)]
    gif = out / f"animation_{last.name}.gif"
    render.render_animation(poses, gif, truth=truth, title=f"{last.name}: held-out test clip")
    files["animation"] = gif.name
    try:
        import imageio.v3 as iio

        still = iio.imread(gif, index=min(len(poses) - 1, int(2.5 * FPS)))
        png = out / f"animation_{last.name}_frame.png"
        iio.imwrite(png, np.asarray(still)[..., :3])
        files["animation_frame"] = png.name
    except (ImportError, OSError, ValueError, IndexError):
        pass

    generated, real = {}, {}
    for spk in corpus.targets:
        generated[spk.name], real[spk.name] = _generated_poses(agent, spk.test, spk.name)
        path = out / f"heatmap_{spk.name}.png"
        render.hand_heatmap(
            {spk.name: generated[spk.name]}, path, truth_by_name={spk.name: real[spk.name]}
        )
        files[f"heatmap_{spk.name}"] = path.name
    path = render.hand_heatmap(
        generated,
        out / "heatmaps.png",
        truth_by_name=real,
        title="where the wrists go on held-out data: generated (top) vs truth (bottom)",
    )
    files["heatmaps"] = path.name
    return files


def run_demo(
    out: str | Path,
    *,
    iterations: int | None = None,
    pretrain_iterations: int = PRETRAIN_ITERATIONS,
    strategy: str | None = None,
    minutes: float = 2.0,
    seed: int = 0,
    preset: str = "cpu",
    cache: bool = True,
    overwrite: bool = False,
    console: Console | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the demo and write its results to ``out``.

    Args:
        out: output folder (created); must not hold an earlier demo unless ``overwrite``.
        iterations: training iterations per target speaker (default: the strategy's).
        pretrain_iterations: iterations of source pretraining (when not cached).
        strategy: a registered strategy; default the first of :data:`PREFERRED_STRATEGIES`.
        minutes: minutes of data per target speaker (default 2).
        seed: seed of the corpus, the subsets and training.
        preset: model size preset.
        cache: reuse / fill the source-model cache of :func:`cache_dir`.
        overwrite: replace an earlier demo in ``out``.
        console: where to print (default: a new rich console on stdout).
        progress: show progress bars.

    Returns:
        The content of ``scores.json``.

    Raises:
        ConfigError: bad settings or an ``out`` that holds an earlier demo.
        UnknownStrategyError: an unknown ``strategy``.
    """
    from personalize import metrics, synthetic
    from personalize.agent import SOURCE_KEEP_INPUTS_MINUTES, Agent
    from personalize.baselines import baseline_scores

    console = console or Console(highlight=False)
    start = time.perf_counter()
    out = Path(out)
    agent_dir = out / "agent"
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise ConfigError(f"minutes must be positive, got {minutes!r}")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file; choose a folder")
    if agent_dir.exists() or (out / "scores.json").exists():
        if not overwrite:
            raise ConfigError(
                f"{str(out)!r} already holds a demo; pass --overwrite or choose another --out"
            )
        shutil.rmtree(agent_dir, ignore_errors=True)
        (out / "scores.json").unlink(missing_ok=True)
    name, why = choose_strategy(strategy)
    import strategies

    settings = {"seed": seed} if iterations is None else {"seed": seed, "iterations": iterations}
    iterations = strategies.make_strategy(name, **settings).config.iterations

    def say(text: str) -> None:
        console.print(text, markup=False, highlight=False, soft_wrap=True)

    sizes = dict(DEMO_CORPUS, target_minutes=max(3.0, float(math.ceil(minutes)) + 1.0))
    with console.status("synthesizing the corpus", spinner="dots"):
        corpus = synthetic.make_corpus(seed, **sizes)
    src = corpus.source
    say(
        f"corpus: seed {seed}, source {src.name} ({src.train.duration / 60:.0f} min), targets "
        f"{', '.join(t.name for t in corpus.targets)} ({minutes:g} min each)"
    )
    say(f"{why}, {iterations} iterations per speaker")

    out.mkdir(parents=True, exist_ok=True)
    keep = SOURCE_KEEP_INPUTS_MINUTES  # the product default: the source is not forgotten
    meta = _cache_meta({**sizes, "seed": seed}, preset, seed, pretrain_iterations, keep)
    cached_at = cache_dir(preset, seed, pretrain_iterations)
    agent = _load_cached(cached_at, meta) if cache else None
    if agent is not None:
        say(f"source model: loaded from the cache {cached_at}")
        agent.save(agent_dir)
    else:
        t0 = time.perf_counter()
        agent = Agent.pretrain(
            src.train,
            preset=preset,
            iterations=pretrain_iterations,
            seed=seed,
            validation=src.test,
            progress=f"pretraining the source model ({src.name})" if progress else False,
            license="synthetic data generated by personalize.synthetic",
            keep_inputs_minutes=keep,
        )
        agent.save(agent_dir)
        note = ""
        if cache:
            stored = _store_cache(agent_dir, cached_at, meta)
            note = f"; cached in {cached_at}" if stored else "; could not write the cache"
        say(
            f"source model: pretrained {pretrain_iterations} iterations in "
            f"{time.perf_counter() - t0:.0f} s{note}"
        )
    base = agent.evaluate(src.test, speaker=src.name)
    with console.status("scoring the baselines", spinner="dots"):
        baselines = {src.name: baseline_scores(src.train, src.test, agent.stats)}
    say(
        f"source model on held-out {src.name}: PCK {base['pck']:.3f}, FID {base['fid']:.1f} "
        f"(its median pose: PCK {baselines[src.name]['median']['pck']:.3f})"
    )

    names = [t.name for t in corpus.targets]
    m = len(names)
    r = {k: np.full((m, m), np.nan) for k in METRICS}
    source_rows: list[dict[str, float]] = []
    reports = []
    for i, target in enumerate(corpus.targets):
        try:
            exp = target.train.subset(minutes=minutes, seed=seed + i)
        except DataError as error:
            raise DataError(f"{error}; use a smaller --minutes") from None
        report = agent.learn_speaker(
            target.name,
            exp,
            name,
            iterations=iterations,
            seed=seed,
            progress=f"[{i + 1}/{m}] learning {target.name} ({name})" if progress else False,
            license="synthetic data generated by personalize.synthetic",
        )
        reports.append({k: v for k, v in report.to_dict().items() if k != "config"})
        with console.status("scoring held-out data", spinner="dots"):
            baselines[target.name] = baseline_scores(exp, target.test, agent.stats, source=agent)
            for j in range(i + 1):
                scores = agent.evaluate(corpus.targets[j].test, speaker=names[j])
                for k in METRICS:
                    r[k][i, j] = scores[k]
            source_rows.append(agent.evaluate(src.test, speaker=src.name))
        say(
            f"learned {target.name} from {exp.duration:.0f} s in {report.seconds:.0f} s "
            f"(version {report.version})"
        )
        console.print(_step_table(i, names, r, src.name, source_rows[-1], baselines))

    higher = {"pck": True}
    summary = {
        k: {
            "average_final": metrics.average_final(r[k]),
            "average_forgetting": metrics.average_forgetting(r[k], higher.get(k, False)),
        }
        for k in METRICS
    }
    result: dict[str, Any] = {
        "format_version": 1,
        "strategy": name,
        "seed": seed,
        "minutes": minutes,
        "iterations": iterations,
        "pretrain_iterations": pretrain_iterations,
        "preset": preset,
        "speakers": names,
        "source": {"name": src.name, "pretrained": base, "after_each_experience": source_rows},
        "R": {k: _matrix(r[k].tolist()) for k in METRICS},
        "R_help": "R[metric][i][j]: the metric after experience i on the test data of speaker "
        "j (null: not learned yet)",
        "summary": summary,
        "baselines": baselines,
        "baselines_help": "per speaker: median (its median training pose), retrieval (the "
        "training window nearest in speech), source (the pretrained model, for targets), truth "
        "(motion scores of the real poses), on its test data; targets' from their subset",
        "reports": reports,
    }
    try:
        from personalize import render

        with console.status("rendering pictures", spinner="dots"):
            result["pictures"] = _pictures(agent, corpus, out)
            curves = metrics.forgetting_curve(r["pck"], higher_is_better=True)
            render.forgetting_plot(
                {n: curves[:, j] for j, n in enumerate(names)},
                out / "forgetting_pck.png",
                experiences=names,
                title=f"PCK kept per speaker ({name})",
            )
            result["pictures"]["forgetting"] = "forgetting_pck.png"
        say(f"pictures: {', '.join(result['pictures'].values())}")
    except PersonalizeError as error:  # e.g. matplotlib not installed
        say(f"pictures skipped: {error}")
    result["seconds"] = round(time.perf_counter() - start, 1)
    (out / "scores.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")

    final = Table(title=f"continual summary ({name}, {m} speakers)", title_justify="left")
    for col in ("metric", "average final", "average forgetting"):
        final.add_column(col, justify="left" if col == "metric" else "right")
    for k, label in (("pck", "PCK ↑"), ("fid", "FID ↓"), ("l1", "L1 ↓")):
        final.add_row(
            label, _fmt(summary[k]["average_final"]), _fmt(summary[k]["average_forgetting"])
        )
    console.print(final)
    say(f"wrote {out}/ (agent/, scores.json, pictures) in {result['seconds']:.0f} s")
    return result


def _fmt(value: float) -> str:
    return f"{value:.1f}" if abs(value) >= 100 else f"{value:.3f}"
