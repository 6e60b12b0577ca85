"""Progress without a terminal: plain lines at a steady interval (issue 17)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from personalize.errors import ConfigError
from personalize.progress import (
    DEFAULT_INTERVAL,
    INTERVAL_ENV,
    PlainProgress,
    ProgressBar,
    duration,
    progress_interval,
)


class FakeClock:
    """A monotonic clock that moves only when told (no sleeping, no flakiness)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _loop(total: int):
    return SimpleNamespace(dist=SimpleNamespace(rank=0), total=total, losses={"rec": 0.5},
                           iteration=0)  # fmt: skip


def test_plain_lines_report_iteration_elapsed_eta_and_loss(capsys):
    loop = _loop(4)
    bar = ProgressBar("learning maher", interval=0.0, plain=True)
    bar.before_training(loop)
    for _ in range(4):
        bar.after_iteration(loop)
    bar.after_training(loop)
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0].startswith("learning maher: iteration 1/4, ") and "left" in lines[0]
    assert "L_rec 0.500" in lines[0]
    assert lines[-1].startswith("learning maher: done, 4 iterations in ")
    assert len(lines) == 5


def test_plain_lines_are_throttled(capsys):
    loop = _loop(100)
    bar = ProgressBar("x", interval=3600.0, plain=True)
    bar.before_training(loop)
    for _ in range(100):
        bar.after_iteration(loop)
    bar.after_training(loop)
    assert capsys.readouterr().err == ""  # shorter than one interval: quiet


def test_other_ranks_print_nothing(capsys):
    loop = _loop(3)
    loop.dist.rank = 1
    bar = ProgressBar("x", interval=0.0, plain=True)
    bar.before_training(loop)
    bar.after_iteration(loop)
    bar.after_training(loop)
    assert capsys.readouterr().err == ""


def test_duration():
    assert (duration(5), duration(75.2), duration(3725)) == ("5s", "1m15s", "1h02m")


def test_plain_progress_writes_one_line_per_interval_with_eta():
    clock, lines = FakeClock(), []
    progress = PlainProgress("extracting talk.mp4", 400, interval=30, unit="frame",
                             clock=clock, write=lines.append)  # fmt: skip
    for done in range(1, 401):
        clock.now += 0.25  # 4 frames a second (exact in binary): 100 s in all
        progress.update(done)
    assert progress.finish() == "extracting talk.mp4: done, 400 frames in 1m40s"
    assert lines == [
        "extracting talk.mp4: frame 120/400, 30s elapsed, about 1m10s left",
        "extracting talk.mp4: frame 240/400, 1m00s elapsed, about 40s left",
        "extracting talk.mp4: frame 360/400, 1m30s elapsed, about 10s left",
        "extracting talk.mp4: done, 400 frames in 1m40s",
    ]


def test_plain_progress_revised_or_unknown_total_and_info():
    clock, lines = FakeClock(), []
    progress = PlainProgress("x", None, interval=10, clock=clock, write=lines.append)
    clock.now += 10
    assert progress.update(5) == "x: iteration 5/?, 10s elapsed"  # no ETA without a total
    clock.now += 10
    assert progress.update(10, total=40, info="L_rec 0.250") == (
        "x: iteration 10/40, 20s elapsed, about 1m00s left, L_rec 0.250"
    )
    clock.now += 5
    assert progress.update(11) is None  # within the interval: nothing
    assert len(lines) == 2


def test_plain_progress_quiet_when_shorter_than_one_interval():
    clock, lines = FakeClock(), []
    progress = PlainProgress("quick", 3, interval=30, clock=clock, write=lines.append)
    for done in (1, 2, 3):
        clock.now += 1
        progress.update(done)
    assert progress.finish() is None and lines == []


def test_progress_interval_from_the_environment(monkeypatch):
    monkeypatch.delenv(INTERVAL_ENV, raising=False)
    assert progress_interval() == DEFAULT_INTERVAL == 30.0
    assert ProgressBar("x").interval == 30.0
    monkeypatch.setenv(INTERVAL_ENV, "0.5")
    assert progress_interval() == 0.5 and PlainProgress("x").interval == 0.5
    for bad in ("soon", "-1", "inf"):
        monkeypatch.setenv(INTERVAL_ENV, bad)
        with pytest.raises(ConfigError, match=INTERVAL_ENV):
            progress_interval()


def test_benchmark_cells_say_when_they_start_and_finish():
    from personalize.benchmark.protocol import cell_lines

    clock, lines = FakeClock(), []
    with cell_lines("cdiffgan", 1, (2, 6), clock=clock, write=lines.append):
        clock.now += 192.4
    assert lines == [
        "benchmark: cell cdiffgan seed 1 (2/6) started",
        "benchmark: cell cdiffgan seed 1 (2/6) finished in 3m12s",
    ]
    with pytest.raises(RuntimeError), cell_lines("x", 0, (1, 1), write=lines.append):
        raise RuntimeError("a failed cell")
    assert lines[-1] == "benchmark: cell x seed 0 (1/1) started"  # its error says the rest
