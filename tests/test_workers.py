"""Spawned workers end with the process that started them (personalize.workers)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from personalize.workers import process_pool

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and getppid")

PARENT = textwrap.dedent(
    """
    import os, sys, time
    from personalize.workers import process_pool

    if __name__ == "__main__":
        with process_pool(1, parent_check_seconds=0.1) as pool:
            print(pool.submit(os.getpid).result(), flush=True)
            pool.submit(time.sleep, 120)
            time.sleep(120)
    """
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it has exited, which is what matters here.
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def test_initializer_runs_in_every_worker(tmp_path) -> None:
    with process_pool(2, os.chdir, (str(tmp_path),)) as pool:
        folders = [pool.submit(os.getcwd) for _ in range(4)]
        assert [f.result() for f in folders] == [str(tmp_path)] * 4


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_worker_ends_when_its_parent_is_killed(tmp_path, sig) -> None:
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        assert _alive(worker)  # busy with the two-minute job
        parent.send_signal(sig)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker), "the worker outlived its killed parent"
    finally:
        parent.kill()
        parent.wait()
