"""Files and folders of an agent get the modes the umask allows, so a group or a service
account can read what an operator wrote (issue 15.6)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from personalize.storage import atomic_directory, atomic_write, current_umask


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture(params=[0o022, 0o002, 0o077])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_current_umask_reads_without_changing_it(umask):
    assert current_umask() == umask
    assert current_umask() == umask


def test_atomic_write_follows_the_umask(tmp_path, umask):
    atomic_write(tmp_path / "sub" / "f.bin", b"data")
    assert _mode(tmp_path / "sub" / "f.bin") == 0o666 & ~umask
    assert _mode(tmp_path / "sub") == 0o777 & ~umask


def test_atomic_directory_follows_the_umask(tmp_path, umask):
    with atomic_directory(tmp_path / "out") as tmp:
        (tmp / "a.txt").write_text("x")
    assert _mode(tmp_path / "out") == 0o777 & ~umask


def test_a_saved_agent_follows_the_umask(tiny_agent, tmp_path, umask):
    root = tiny_agent.save(tmp_path / "agent")
    for path in [root, *root.rglob("*")]:
        want = (0o777 if path.is_dir() else 0o666) & ~umask
        assert _mode(path) == want, f"{path.relative_to(tmp_path)}: {oct(_mode(path))}"
