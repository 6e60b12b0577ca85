"""A rich progress bar for the training loop, as a loop plugin.

The loop itself knows nothing of terminals: a caller that wants a bar passes
``ProgressBar(label)`` among the plugins (or ``progress=`` to :func:`personalize.training.pretrain`,
``Agent.pretrain`` and ``Agent.learn_speaker``, which add it). This is the only training module
that imports rich.
"""

from __future__ import annotations

from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from personalize.training import GanLoop, LoopPlugin


class ProgressBar(LoopPlugin):
    """A transient bar over one :meth:`GanLoop.train` call, showing the latest G step's L_rec.

    Shown by rank 0 only under ``torchrun``. The bar closes after training, or when training
    raises.

    Args:
        label: the text before the bar.
    """

    def __init__(self, label: str = "training"):
        self.label = label
        self._bar: Progress | None = None
        self._task = None

    def before_training(self, loop: GanLoop) -> None:
        if loop.dist.rank != 0:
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
        if self._bar is None:
            return
        if "rec" in loop.losses:
            self._bar.update(self._task, advance=1, info=f"L_rec {loop.losses['rec']:.3f}")
        else:
            self._bar.update(self._task, advance=1)

    def after_training(self, loop: GanLoop) -> None:
        self._close()

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        self._close(error)

    def _close(self, error: BaseException | None = None) -> None:
        if self._bar is None:
            return
        bar, self._bar = self._bar, None
        if error is None:
            bar.__exit__(None, None, None)
        else:
            bar.__exit__(type(error), error, error.__traceback__)
