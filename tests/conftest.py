"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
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
