"""Training progress as a loop plugin: a rich bar on a terminal, plain lines elsewhere.

The loop itself knows nothing of terminals: a caller that wants progress passes
``ProgressBar(label)`` among the plugins (or ``progress=`` to :func:`personalize.training.pretrain`,
``Agent.pretrain`` and ``Agent.learn_speaker``, which add it). On a terminal it is a transient
bar; when stderr is a file or a CI log (where a live bar prints nothing at all), it writes one
plain line every ``interval`` seconds: iteration, elapsed time, estimated time left, the latest
L_rec (a run shorter than one interval stays quiet). This is the only training module that
imports rich.

The plain lines themselves come from :class:`PlainProgress`, which knows nothing of training:
``personalize extract`` uses it for frames, and the benchmark for its cells' loops. The
interval defaults to 30 s, or to the environment variable ``PERSONALIZE_PROGRESS_INTERVAL``
(seconds; read by :func:`progress_interval` only), e.g. ``0`` for a line per step in a test.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from personalize.training import GanLoop, LoopPlugin

INTERVAL_ENV = "PERSONALIZE_PROGRESS_INTERVAL"
"""Environment variable: seconds between plain progress lines (default 30)."""

DEFAULT_INTERVAL = 30.0


def progress_interval() -> float:
    """Seconds between plain progress lines: ``$PERSONALIZE_PROGRESS_INTERVAL``, else 30.

    Raises:
        ConfigError: if the variable is set to something other than a number >= 0.
    """
    raw = os.environ.get(INTERVAL_ENV, "").strip()
    if not raw:
        return DEFAULT_INTERVAL
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value >= 0 or math.isinf(value):
        from personalize.errors import ConfigError

        raise ConfigError(f"{INTERVAL_ENV} must be a number of seconds >= 0; got {raw!r}")
    return value


class PlainProgress:
    """Plain progress lines for a log: at most one per ``interval`` seconds, with an ETA.

    A line reads ``LABEL: UNIT DONE/TOTAL, 1m05s elapsed, about 3m10s left[, INFO]`` (no ETA
    while nothing is done or the total is unknown); :meth:`finish` adds ``LABEL: done, N UNITs
    in T`` when a line was written. A run shorter than one interval writes nothing, so quick
    steps do not clutter the log. The clock starts at construction (or :meth:`restart`).

    Args:
        label: the text that starts every line (e.g. ``"extracting talk.mp4"``).
        total: the expected count (None or 0: unknown); :meth:`update` may revise it.
        interval: seconds between lines (default: :func:`progress_interval`).
        unit: what is counted, singular (``"iteration"``, ``"frame"``).
        clock: monotonic seconds (injectable so that tests need no sleeping).
        write: where a line goes (default: a line on stderr, flushed).
    """

    def __init__(
        self,
        label: str,
        total: int | None = None,
        *,
        interval: float | None = None,
        unit: str = "iteration",
        clock: Callable[[], float] = time.monotonic,
        write: Callable[[str], None] | None = None,
    ):
        self.label = label
        self.total = total
        self.interval = progress_interval() if interval is None else float(interval)
        self.unit = unit
        self._clock = clock
        self._write = write or say
        self.restart()

    def restart(self) -> None:
        """Start the clock again, with nothing done and nothing written."""
        self.done = 0
        self.said = False
        self.start = self._last = self._clock()

    def update(self, done: int, total: int | None = None, info: str = "") -> str | None:
        """Record ``done`` units so far; write and return a line if an interval has passed."""
        self.done = done
        if total is not None:
            self.total = total
        now = self._clock()
        if now - self._last < self.interval:
            return None
        self._last, self.said = now, True
        line = self.status(now, info)
        self._write(line)
        return line

    def status(self, now: float, info: str = "") -> str:
        """The progress line at clock time ``now``."""
        done, total = self.done, self.total
        elapsed = now - self.start
        line = f"{self.label}: {self.unit} {done}/{total if total else '?'}"
        line += f", {duration(elapsed)} elapsed"
        if done and total and total >= done:
            line += f", about {duration(elapsed / done * (total - done))} left"
        return f"{line}, {info}" if info else line

    def finish(self) -> str | None:
        """Write and return the closing line, if any line was written before."""
        if not self.said:
            return None
        elapsed = self._clock() - self.start
        units = self.unit if self.done == 1 else f"{self.unit}s"
        line = f"{self.label}: done, {self.done} {units} in {duration(elapsed)}"
        self._write(line)
        return line


class ProgressBar(LoopPlugin):
    """A transient bar over one :meth:`GanLoop.train` call, showing the latest G step's L_rec.

    Shown by rank 0 only under ``torchrun``. The bar closes after training, or when training
    raises.

    Args:
        label: the text before the bar.
        interval: seconds between plain lines when stderr is not a terminal (default:
            :func:`progress_interval`, 30 s).
        plain: force plain lines (True) or the bar (False); default: by stderr.
    """

    def __init__(
        self, label: str = "training", interval: float | None = None, plain: bool | None = None
    ):
        self.label = label
        self.interval = progress_interval() if interval is None else float(interval)
        self.plain = plain
        self._bar: Progress | None = None
        self._task = None
        self._lines: PlainProgress | None = None

    def before_training(self, loop: GanLoop) -> None:
        if loop.dist.rank != 0:
            return
        plain = self.plain if self.plain is not None else not _stderr_is_terminal()
        if plain:  # quiet for runs shorter than one interval; then a line per interval
            self._lines = PlainProgress(self.label, loop.total, interval=self.interval)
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
        if self._lines is not None:
            info = f"L_rec {loop.losses['rec']:.3f}" if "rec" in loop.losses else ""
            self._lines.update(self._lines.done + 1, info=info)
            return
        if self._bar is None:
            return
        if "rec" in loop.losses:
            self._bar.update(self._task, advance=1, info=f"L_rec {loop.losses['rec']:.3f}")
        else:
            self._bar.update(self._task, advance=1)

    def after_training(self, loop: GanLoop) -> None:
        if self._lines is not None:
            lines, self._lines = self._lines, None
            lines.finish()
        self._close()

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        self._lines = None
        self._close(error)

    def _close(self, error: BaseException | None = None) -> None:
        if self._bar is None:
            return
        bar, self._bar = self._bar, None
        if error is None:
            bar.__exit__(None, None, None)
        else:
            bar.__exit__(type(error), error, error.__traceback__)


def say(line: str) -> None:
    """One progress line on stderr, flushed (a log shows it at once)."""
    print(line, file=sys.stderr, flush=True)


def _stderr_is_terminal() -> bool:
    """Whether a live bar can be shown (stderr is an interactive terminal)."""
    return Console(stderr=True).is_terminal


def duration(seconds: float) -> str:
    """``75.2`` → ``1m15s``; ``3725`` → ``1h02m``."""
    seconds = max(0, int(round(seconds)))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
