"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config: pytest.Config) -> None:
    """With ``-n`` (pytest-xdist), compile numba's caches once, before the workers start.

    Otherwise every worker imports librosa at the same moment on a fresh install, and numba's
    cache written by several processes at once can segfault every later process (numba issue
    10128; it did, in the first parallel CI run).
    """
    if config.getoption("numprocesses", default=None) and "PYTEST_XDIST_WORKER" not in os.environ:
        from personalize.workers import compile_numba_caches

        compile_numba_caches()


SHARED_FIXTURES = REPO_ROOT / ".." / "shared" / "fixtures"


@pytest.fixture
def pats_root() -> Path:
    """The real PATS root of ``../shared/fixtures/pats`` (one interval of speaker "noah").

    PATS (Ahuja et al.) is licensed CC BY-NC 2.0: use it for tests only, never copy it into
    the project. Tests using this fixture are skipped when it is absent.
    """
    root = (SHARED_FIXTURES / "pats").resolve()
    if not (root / "processed").is_dir():
        pytest.skip(f"PATS fixture not found at {root}")
    return root


# -- a small corpus and a small pretrained agent, shared by the model, agent, strategy and
# -- CLI tests (built once per session; tests that change an agent copy it first) ---------

TINY_CORPUS = dict(seed=0, source_minutes=4.0, target_minutes=2.5, test_minutes=1.0)
TINY_PRETRAIN_ITERATIONS = 200
"""Iterations of the shared tiny source (400 until the seventh session, the suite's single
largest cost in CI; the strategy, adapter and agent tests pass with either)."""


@pytest.fixture(scope="session")
def tiny_corpus():
    """A seeded synthetic corpus: a 4-minute source speaker and 4 small targets."""
    from personalize import synthetic

    return synthetic.make_corpus(**TINY_CORPUS)


@pytest.fixture(scope="session")
def tiny_agent_session(tiny_corpus):
    """A source model pretrained briefly on the tiny corpus (do not modify: use tiny_agent).

    It keeps no source inputs (``keep_inputs_minutes=0``, the benchmark's protocol setting),
    so that the tests of strategies see only the speakers they teach; the product default
    (2 minutes kept) is tested in test_feature_cache.py.
    """
    import torch

    from personalize import Agent

    torch.manual_seed(0)
    return Agent.pretrain(
        tiny_corpus.source.train, iterations=TINY_PRETRAIN_ITERATIONS, seed=0, device="cpu",
        keep_inputs_minutes=0,
    )  # fmt: skip


@pytest.fixture
def tiny_agent(tiny_agent_session):
    """A private copy of the tiny pretrained agent, safe to change."""
    import copy

    return copy.deepcopy(tiny_agent_session)


@pytest.fixture(scope="session")
def tiny_agent_dir(tiny_agent_session, tmp_path_factory):
    """The tiny agent saved to a directory (read-only use: copy it with shutil.copytree)."""
    import copy

    path = tmp_path_factory.mktemp("agents") / "tiny"
    copy.deepcopy(tiny_agent_session).save(path)
    return path
