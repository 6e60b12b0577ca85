"""Shared set-up of the bench scripts: the default corpus and a cached default source agent."""

from __future__ import annotations

import os
import time
from pathlib import Path

from personalize import Agent, synthetic


def cache_root() -> Path:
    env = os.environ.get("PERSONALIZE_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "personalize"


def default_source(seed: int = 0, iterations: int | None = None, verbose: bool = True) -> Agent:
    """The default source model (cpu preset, default schedule) on ``make_corpus(seed)``'s source.

    Pretrained once and cached under ``$PERSONALIZE_CACHE/bench-source-seed<N>-it<N>``.
    """
    tag = "default" if iterations is None else str(iterations)
    path = cache_root() / f"bench-source-seed{seed}-it{tag}"
    if (path / "manifest.json").is_file():
        return Agent.load(path, device="cpu")
    corpus = synthetic.make_corpus(seed=seed)
    start = time.perf_counter()
    agent = Agent.pretrain(corpus.source.train, iterations=iterations, seed=seed,
                           validation=corpus.source.test, device="cpu")  # fmt: skip
    if verbose:
        print(f"pretrained the source model in {time.perf_counter() - start:.0f} s")
    tmp = path.with_name(path.name + ".partial")
    agent.save(tmp)
    tmp.rename(path)
    return Agent.load(path, device="cpu")
