"""Progress without a terminal: plain lines at a steady interval (issue 17)."""

from __future__ import annotations

from types import SimpleNamespace

from personalize.progress import ProgressBar, _clock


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


def test_clock():
    assert (_clock(5), _clock(75.2), _clock(3725)) == ("5s", "1m15s", "1h02m")
