"""Training progress as a loop plugin: a rich bar on a terminal, plain lines elsewhere.

The loop itself knows nothing of terminals: a caller that wants progress passes
``ProgressBar(label)`` among the plugins (or ``progress=`` to :func:`personalize.training.pretrain`,
``Agent.pretrain`` and ``Agent.learn_speaker``, which add it). On a terminal it is a transient
bar; when stderr is a file or a CI log (where a live bar prints nothing at all), it writes one
plain line every ``interval`` seconds: iteration, elapsed time, estimated time left, the latest
L_rec (a run shorter than one interval stays quiet). This is the only training module that
imports rich.
"""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from personalize.training import GanLoop, LoopPlugin


class ProgressBar(LoopPlugin):
    """A transient bar over one :meth:`GanLoop.train` call, showing the latest G step's L_rec.

    Shown by rank 0 only under ``torchrun``. The bar closes after training, or when training
    raises.

    Args:
        label: the text before the bar.
        interval: seconds between plain lines when stderr is not a terminal.
        plain: force plain lines (True) or the bar (False); default: by stderr.
    """

    def __init__(self, label: str = "training", interval: float = 30.0, plain: bool | None = None):
        self.label = label
        self.interval = float(interval)
        self.plain = plain
        self._bar: Progress | None = None
        self._task = None
        self._lines = self._said = False
        self._done = 0
        self._start = self._last = 0.0

    def before_training(self, loop: GanLoop) -> None:
        if loop.dist.rank != 0:
            return
        plain = self.plain if self.plain is not None else not _stderr_is_terminal()
        if plain:  # quiet for runs shorter than one interval; then a line per interval
            self._lines, self._done, self._said = True, 0, False
            self._start = self._last = time.monotonic()
            return
        self._bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total}"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            transient=True,
        )
        self._bar.__enter__()
        self._task = self._bar.add_task(self.label, total=loop.total, info="")

    def after_iteration(self, loop: GanLoop) -> None:
        if self._lines:
            self._done += 1
            now = time.monotonic()
            if now - self._last >= self.interval:
                self._last, self._said = now, True
                self._say(self._status(loop, now))
            return
        if self._bar is None:
            return
        if "rec" in loop.losses:
            self._bar.update(self._task, advance=1, info=f"L_rec {loop.losses['rec']:.3f}")
        else:
            self._bar.update(self._task, advance=1)

    def after_training(self, loop: GanLoop) -> None:
        if self._lines:
            self._lines = False
            elapsed = time.monotonic() - self._start
            if self._said:
                self._say(f"{self.label}: done, {self._done} iterations in {_clock(elapsed)}")
        self._close()

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        self._lines = False
        self._close(error)

    def _status(self, loop: GanLoop, now: float) -> str:
        done, total = self._done, loop.total
        elapsed = now - self._start
        left = elapsed / done * (total - done) if done else float("nan")
        line = f"{self.label}: iteration {done}/{total}, {_clock(elapsed)} elapsed"
        line += f", about {_clock(left)} left" if done else ""
        if "rec" in loop.losses:
            line += f", L_rec {loop.losses['rec']:.3f}"
        return line

    @staticmethod
    def _say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    def _close(self, error: BaseException | None = None) -> None:
        if self._bar is None:
            return
        bar, self._bar = self._bar, None
        if error is None:
            bar.__exit__(None, None, None)
        else:
            bar.__exit__(type(error), error, error.__traceback__)


def _stderr_is_terminal() -> bool:
    """Whether a live bar can be shown (stderr is an interactive terminal)."""
    return Console(stderr=True).is_terminal


def _clock(seconds: float) -> str:
    """``75.2`` → ``1m15s``; ``3725`` → ``1h02m``."""
    seconds = max(0, int(round(seconds)))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
