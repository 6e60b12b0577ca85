"""Shared set-up of the bench scripts: the default corpus and a cached default source agent."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from personalize import Agent, synthetic
from personalize.evaluation import evaluate_model
from personalize.source_cache import SourceKey, cache_root, cached_source
from personalize.training import LoopPlugin


def default_source(seed: int = 0, iterations: int | None = None, verbose: bool = True) -> Agent:
    """The default source model (cpu preset, default schedule) on ``make_corpus(seed)``'s source.

    Pretrained once and cached (:mod:`personalize.source_cache`) under
    ``$PERSONALIZE_CACHE/bench-source-v<G>-seed<N>-it<N>``, ``G`` the corpus generator version
    (a new corpus never meets an old cached source). Returns a private copy.
    """
    tag = "default" if iterations is None else str(iterations)
    path = cache_root() / f"bench-source-v{synthetic.GENERATOR_VERSION}-seed{seed}-it{tag}"
    key = SourceKey(
        corpus={"seed": seed},
        generator_version=synthetic.GENERATOR_VERSION,
        iterations=iterations,
        seed=seed,
        keep_inputs_minutes=0,  # the benchmark's protocol
    )

    return cached_pretrained(
        path, key, lambda: synthetic.make_corpus(seed=seed), "the source model", verbose
    )


def cached_pretrained(
    path: Path, key: SourceKey, make_corpus, label: str, verbose: bool = True
) -> Agent:
    """A private copy of the source agent cached at ``path`` for ``key``, pretrained on
    ``make_corpus()``'s source (cpu, the key's iterations, seed and kept inputs) when absent.

    A folder without a key file is pretrained again: one cached before the key was recorded
    can hold a model of older defaults (found in issue 11's session: a soft-mixture source from
    before the presets' hard mixture, loaded by bench_collapse.py), and its name alone does not
    say which.
    """

    def pretrain() -> Agent:
        corpus = make_corpus()
        start = time.perf_counter()
        agent = Agent.pretrain(
            corpus.source.train,
            iterations=key.iterations,
            seed=key.seed,
            validation=corpus.source.test,
            device="cpu",
            keep_inputs_minutes=key.keep_inputs_minutes,
        )
        if verbose:
            print(f"pretrained {label} in {time.perf_counter() - start:.0f} s", flush=True)
        return agent

    agent, _ = cached_source(path, key, pretrain, device="cpu")
    return _detached(agent)


def add_source_option(parser) -> None:
    """``--source``: a saved source agent to learn from instead of the cached default source."""
    parser.add_argument(
        "--source",
        type=Path,
        default=None,
        help="a saved source agent (e.g. a benchmark run's source/), copied and never changed; "
        "default: the cached default source",
    )


def source_agent(path: Path | None, verbose: bool = False) -> Agent:
    """A private copy of the source agent saved at ``path``, or of the cached default source
    (seed 0) when ``path`` is None: what ``--source`` (:func:`add_source_option`) selects."""
    return default_source(seed=0, verbose=verbose) if path is None else saved_source(path)


def saved_source(path: Path) -> Agent:
    """A private copy of the source agent saved at ``path`` (e.g. a benchmark run's
    ``source/``), so that numbers compare with that run's cells."""
    return _detached(Agent.load(path, device="cpu"))


def _detached(agent: Agent) -> Agent:
    """A private copy of the cached agent: what a bench teaches it never reaches the cache."""
    import shutil
    import tempfile

    copy = Path(tempfile.mkdtemp(prefix="bench-source-")) / "agent"
    shutil.copytree(agent.path, copy)
    return Agent.load(copy, device="cpu")


class Checkpoints(LoopPlugin):
    """Scores the generator being trained on held-out data at given iterations (eval mode).

    Evaluation time is not counted in the reported seconds. With a constant learning rate and
    no adversarial ramp (the strategies' loops), the score at iteration n is the score of an
    n-iteration run with the same seed.
    """

    def __init__(self, at, test, stats, row):
        self.at, self.test, self.stats, self.row = set(at), test, stats, row
        self.points: list[dict] = []
        self.start = time.perf_counter()

    def after_iteration(self, loop) -> None:
        n = loop.iteration + 1
        if n not in self.at:
            return
        paused = time.perf_counter()
        loop.generator.eval()
        with torch.no_grad():
            scores = evaluate_model(loop.model, self.stats, self.test, self.row, loop.generator)
        loop.generator.train()
        self.points.append({"iterations": n, "seconds": paused - self.start, **scores})
        print(json.dumps(self.points[-1]), flush=True)
        self.start += time.perf_counter() - paused
