"""One continual run: learn speakers one after another and score every learned one (SPEC 6).

After experience ``i`` (learning speaker ``i``), every speaker learned so far is scored on its
held-out test data; the scores fill row ``i`` of one R matrix per metric (``R[i][j]``, NaN
for ``j > i``, speakers not learned yet). Average Final and Average Forgetting are computed
from these matrices (:mod:`personalize.metrics`).

The benchmark's cells (:func:`personalize.benchmark.protocol.run_cell`) and ``personalize
demo`` are both a :func:`continual_run`; what they add is around it: the benchmark records
each step to disk and resumes, the demo prints a table after each step.

    tasks = [Task(t.name, t.train.subset(minutes=2, seed=0), t.test) for t in corpus.targets]
    run = continual_run(agent, tasks, "cdiffgan", {"seed": 0})
    run.R["pck"]                                        # (M, M), NaN above the diagonal
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from personalize.data.experience import Experience
from personalize.errors import ForgettingWarning

if TYPE_CHECKING:  # pragma: no cover
    from personalize.agent import Agent, LearningReport

R_METRICS = ("pck", "fid", "l1", "w1_speed", "bc", "diversity", "grounding_pck", "grounding_bc")
"""Metrics of the R matrices (scores of :func:`personalize.evaluation.score_windows`).

Benchmark cells recorded before issue 11 hold only the first four."""

LOWER_IS_BETTER = frozenset({"fid", "l1", "w1_speed", "w1_accel"})
"""Metrics where a smaller value is better (distances); every other metric is higher-better."""


def higher_is_better(metric: str) -> bool:
    """Whether a larger ``metric`` is better (for forgetting: a drop from the best so far)."""
    return metric not in LOWER_IS_BETTER


@dataclass(frozen=True)
class Task:
    """One experience of a continual run: a speaker, what it is learned from, its test data."""

    name: str
    train: Experience
    """What :meth:`Agent.learn_speaker` gets (e.g. a 2-minute subset)."""
    test: Experience
    """Held-out data the speaker is scored on after every later experience."""


@dataclass
class Step:
    """What one experience of a :func:`continual_run` produced."""

    index: int
    task: Task
    report: LearningReport
    row: dict[str, list[float]]
    """Row ``index`` of every R matrix: metric → one score per task (NaN: not learned)."""
    poses: dict[str, np.ndarray]
    """Generated held-out poses of every learned speaker, ``(N, 52, 2)`` each."""
    baselines: dict[str, dict[str, float]] = field(default_factory=dict)
    """The speaker's baseline scores when asked for (:func:`personalize.baselines.
    baseline_scores` from ``task.train`` on ``task.test``)."""


@dataclass
class ContinualResult:
    """The R matrices of a run and the steps it ran (resumed ones are rows only)."""

    speakers: list[str]
    rows: list[dict[str, list[float]]]
    """Every R row in order, the resumed ones first."""
    steps: list[Step]
    """The experiences run by this call."""

    @property
    def R(self) -> dict[str, np.ndarray]:  # noqa: N802 - the name of the published matrices
        """Metric → ``(rows, M)`` float matrix (NaN: not learned yet, or not recorded)."""
        return r_matrices(self.rows, len(self.speakers))


def r_matrices(
    rows: Sequence[Mapping[str, Sequence[float]]], m: int, metrics: Sequence[str] = R_METRICS
) -> dict[str, np.ndarray]:
    """Stack R rows into one ``(len(rows), m)`` matrix per metric.

    A row without a metric (recorded before the metric existed) is all NaN: a blank cell.
    """
    blank = [float("nan")] * m
    return {k: np.array([row.get(k, blank) for row in rows], np.float64) for k in metrics}


def score_learned(
    agent: Agent,
    learned: Sequence[Task],
    m: int,
    metrics: Sequence[str] = R_METRICS,
    motion_segment: int | None = None,
    motion_audio_weight: float | None = None,
) -> tuple[dict[str, list[float]], dict[str, np.ndarray]]:
    """One row of every R matrix (NaN past the learned speakers) and the generated poses.

    Each speaker is scored as :meth:`Agent.evaluate` scores it (its style row, through its
    adapter when it has one), on the non-overlapping windows of its test data; with
    ``motion_segment``, after motion matching with segments of that many frames against the
    speaker's own training data (:mod:`personalize.matching`), with the speech term of weight
    ``motion_audio_weight`` in the cost (None: the library's default).
    """
    from personalize.evaluation import score_windows, scored_poses
    from personalize.matching import DEFAULT_AUDIO_WEIGHT, MotionLibrary

    row = {k: [float("nan")] * m for k in metrics}
    poses = {}
    for j, task in enumerate(learned):
        spk_row = agent.registry.get(task.name).row
        generator = agent.generator_for(task.name)  # adapter speakers: through their adapter
        library = None
        if motion_segment is not None:
            weight = DEFAULT_AUDIO_WEIGHT if motion_audio_weight is None else motion_audio_weight
            library = MotionLibrary.from_experience(task.train, motion_segment, weight)
        windows, pred = scored_poses(agent.model, agent.stats, task.test, spk_row, generator,
                                     library)  # fmt: skip
        scores = score_windows(pred, windows, agent.stats)  # what evaluate_model returns
        for k in metrics:
            row[k][j] = float(scores[k])
        poses[task.name] = pred.reshape(-1, 52, 2)
    return row, poses


@contextlib.contextmanager
def forgetting_measured() -> Iterator[None]:
    """Silence :class:`~personalize.errors.ForgettingWarning` inside a continual protocol: the
    protocol chooses what each strategy rehearses and measures the forgetting (the R matrix)
    rather than warning about it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ForgettingWarning)
        yield


def continual_run(
    agent: Agent,
    tasks: Sequence[Task],
    strategy: str,
    settings: Mapping[str, Any] | None = None,
    *,
    done: Sequence[Mapping[str, list[float]]] = (),
    baselines: bool = False,
    label: Callable[[int, Task], str] | None = None,
    status: Callable[[str], AbstractContextManager] | None = None,
    on_step: Callable[[Step], None] | None = None,
    motion_segment: int | None = None,
    motion_audio_weight: float | None = None,
) -> ContinualResult:
    """Learn ``tasks`` in order and score every learned speaker after each experience.

    Args:
        agent: the agent to teach (it commits every experience where it is saved).
        tasks: the speakers in order, with their training data and test data.
        strategy: a registered strategy name.
        settings: keyword arguments of every :meth:`Agent.learn_speaker` call (``seed``,
            ``iterations``, ``holdout``, the strategy's settings, ``license``...).
        done: R rows of the first ``len(done)`` tasks, already learned by ``agent`` (a resumed
            run); learning starts with the next task.
        baselines: also score each speaker's baselines after learning it (:attr:`Step.
            baselines`).
        label: progress label of experience ``i`` (None: no progress bar).
        status: a context manager factory shown while scoring (e.g. a console spinner).
        on_step: called after every experience (to record or print it).
        motion_segment: score after motion matching with segments of this many frames
            (:func:`score_learned`; None: the generator's own poses, the published protocol).
        motion_audio_weight: the matching cost's speech weight (None: the library's default).

    Returns:
        The R rows (``done`` then the new ones) and the steps run now.
    """
    from personalize.baselines import baseline_scores

    settings = dict(settings or {})
    m = len(tasks)
    rows = [dict(r) for r in done]
    steps: list[Step] = []
    for i in range(len(done), m):
        task = tasks[i]
        with forgetting_measured():
            report = agent.learn_speaker(
                task.name,
                task.train,
                strategy=strategy,
                progress=label(i, task) if label is not None else False,
                **settings,
            )
        with status("scoring held-out data") if status is not None else contextlib.nullcontext():
            row, poses = score_learned(
                agent,
                tasks[: i + 1],
                m,
                motion_segment=motion_segment,
                motion_audio_weight=motion_audio_weight,
            )
            step = Step(i, task, report, row, poses)
            if baselines:
                step.baselines = baseline_scores(task.train, task.test, agent.stats, source=agent)
        rows.append(row)
        steps.append(step)
        if on_step is not None:
            on_step(step)
    return ContinualResult([t.name for t in tasks], rows, steps)


def plot_forgetting(
    r: np.ndarray,
    speakers: Sequence[str],
    path: str | Path,
    *,
    title: str,
    experiences: Sequence[str] | None = None,
    metric: str = "pck",
) -> Path:
    """Plot how much of each speaker's best ``metric`` is kept after every experience.

    Args:
        r: the ``(M, M)`` R matrix of ``metric``.
        speakers: the task names, in order.
        path: the image to write.
        title: the plot title.
        experiences: x-axis labels (default: the speakers).
        metric: which metric ``r`` holds (for its direction).

    Raises:
        PersonalizeError: if matplotlib is not installed.
    """
    from personalize import metrics, render

    curve = metrics.forgetting_curve(r, higher_is_better=higher_is_better(metric))
    return render.forgetting_plot(
        {name: curve[:, j] for j, name in enumerate(speakers)},
        Path(path),
        experiences=list(experiences or speakers),
        title=title,
    )
