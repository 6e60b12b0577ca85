"""Avalanche interoperability (install ``personalize[avalanche]``).

Both directions:

- **Our benchmark in Avalanche.** :func:`make_benchmark` turns the speaker experiences into an
  Avalanche ``CLScenario`` (train/test streams, one experience per speaker, the speaker's index
  as task label). :class:`PersonalizeTemplate` is an Avalanche strategy template that runs any of
  our strategies (``cdiffgan``, ``replay``, …) on each experience, and
  :func:`pose_metrics` gives PCK and FID plugin metrics, with their forgetting, that work with
  Avalanche's ``EvaluationPlugin`` and loggers.
- **Avalanche's methods on our benchmark.** :func:`avalanche_baseline` trains the gesture
  generator with Avalanche's own ``Naive`` template and any of its plugins (``EWCPlugin``,
  ``ReplayPlugin``, …) on the same streams, an L1 reconstruction loss standing in for
  classification, so Avalanche's regularization methods become extra baselines.

Importing this module imports avalanche; ``import personalize`` never does.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import torch
from avalanche.benchmarks.scenarios.dataset_scenario import benchmark_from_datasets
from avalanche.benchmarks.scenarios.task_aware import with_task_labels
from avalanche.benchmarks.utils import DataAttribute, make_avalanche_dataset
from avalanche.evaluation.metric_definitions import PluginMetric
from avalanche.evaluation.metric_results import MetricValue
from avalanche.models import MultiTaskModule
from avalanche.training.templates.base import BaseTemplate
from avalanche.training.utils import trigger_plugins
from torch.utils.data import TensorDataset

from personalize import metrics
from personalize.continual import forgetting_measured
from personalize.data.experience import WINDOW, Experience
from personalize.data.poses import PoseStats
from personalize.inference import generate_windows


@dataclass
class SpeakerStreams:
    """Our experiences behind an Avalanche scenario, by experience index."""

    speakers: list[str]
    train: list[Experience]
    test: list[Experience]


def _dataset(windows, stats: PoseStats, task: int):
    audio = torch.from_numpy(np.ascontiguousarray(windows.audio))
    target = torch.from_numpy(stats.encode(windows.poses))
    labels = [task] * len(audio)
    return make_avalanche_dataset(
        TensorDataset(audio, target),
        data_attributes=[DataAttribute(labels, "targets_task_labels", use_in_getitem=True)],
    )


def make_benchmark(
    targets: Sequence[tuple[str, Experience, Experience]],
    stats: PoseStats,
    *,
    minutes: float = 2.0,
    seed: int = 0,
):
    """The speakers as an Avalanche scenario with ``train_stream`` and ``test_stream``.

    Each sample is ``(audio (427, 64), z-normalized poses (64, 96), task label)``; training
    samples are the hop-5 windows of a ``minutes`` subset, test samples the non-overlapping
    windows of the held-out data. The scenario's ``personalize`` attribute holds the
    :class:`SpeakerStreams` (names and our experiences).

    Args:
        targets: ``(name, train, test)`` per speaker, in learning order.
        stats: the agent's pose statistics (the same units for every speaker).
        minutes: minutes of training data per speaker.
        seed: seed of the low-resource subsets.
    """
    names, train, test = [], [], []
    for name, tr, te in targets:
        names.append(name)
        train.append(tr.subset(minutes=minutes, seed=seed))
        test.append(te)
    scenario = with_task_labels(
        benchmark_from_datasets(
            train=[_dataset(e.windows(), stats, i) for i, e in enumerate(train)],
            test=[_dataset(e.windows(WINDOW, WINDOW), stats, i) for i, e in enumerate(test)],
        )
    )
    scenario.personalize = SpeakerStreams(names, train, test)
    return scenario


# -- metrics ------------------------------------------------------------------------------


class _PoseMetric(PluginMetric[float]):
    """Accumulates (generated, real) z-normalized poses of one evaluation experience."""

    metric_name = "pose"
    higher_is_better = True

    def __init__(self, stats: PoseStats, forgetting: bool = False):
        super().__init__()
        self.stats = stats
        self.forgetting = forgetting
        self._pred: list[np.ndarray] = []
        self._true: list[np.ndarray] = []
        self._best: dict[int, float] = {}
        self._value: float | None = None

    def compute(self, pred: np.ndarray, true: np.ndarray) -> float:
        raise NotImplementedError

    def reset(self) -> None:
        self._pred, self._true, self._value = [], [], None

    def result(self) -> float | None:
        return self._value

    def before_eval_exp(self, strategy) -> None:
        self.reset()

    def after_eval_iteration(self, strategy) -> None:
        self._pred.append(strategy.mb_output.detach().cpu().numpy())
        self._true.append(strategy.mb_y.detach().cpu().numpy())

    def after_eval_exp(self, strategy):
        pred = self.stats.decode(np.concatenate(self._pred))
        true = self.stats.decode(np.concatenate(self._true))
        value = self.compute(pred.reshape(-1, 52, 2), true.reshape(-1, 52, 2))
        exp_id = strategy.experience.current_experience
        name = f"{self.metric_name}_Exp/eval_phase/test_stream/Exp{exp_id:03d}"
        if self.forgetting:
            # SPEC 6: forgetting = best value so far minus the current one (sign: positive is
            # forgotten). Avalanche's own forgetting compares with the first value instead.
            best = self._best.get(exp_id, value)
            best = max(best, value) if self.higher_is_better else min(best, value)
            self._best[exp_id] = best
            value = best - value if self.higher_is_better else value - best
            name = f"{self.metric_name}Forgetting_Exp/eval_phase/test_stream/Exp{exp_id:03d}"
        self._value = float(value)
        step = strategy.clock.train_iterations if hasattr(strategy, "clock") else 0
        return [MetricValue(self, name, self._value, step)]

    def __str__(self) -> str:
        return self.metric_name + ("Forgetting" if self.forgetting else "")


class PCKPluginMetric(_PoseMetric):
    """PCK (SPEC 6) of each evaluation experience; with ``forgetting``, its forgetting."""

    metric_name = "PCK"

    def compute(self, pred, true):
        return metrics.pck(pred, true)


class FIDPluginMetric(_PoseMetric):
    """FID on the agent's z-normalized poses (SPEC 6); with ``forgetting``, its forgetting."""

    metric_name = "FID"
    higher_is_better = False

    def compute(self, pred, true):
        return metrics.fid(pred, true, stats=self.stats)


def pose_metrics(stats: PoseStats, *, forgetting: bool = True) -> list[PluginMetric]:
    """PCK and FID per experience (and their forgetting) for an ``EvaluationPlugin``."""
    out: list[PluginMetric] = [PCKPluginMetric(stats), FIDPluginMetric(stats)]
    if forgetting:
        out += [PCKPluginMetric(stats, forgetting=True), FIDPluginMetric(stats, forgetting=True)]
    return out


# -- our strategies as an Avalanche template ----------------------------------------------


class PersonalizeTemplate(BaseTemplate):
    """An Avalanche strategy template that learns each experience with one of our strategies.

    ``train(experience)`` calls ``agent.learn_speaker`` with the experience's speaker data;
    ``eval(stream)`` generates every test window and fires Avalanche's evaluation callbacks
    (``before/after_eval_iteration`` with ``mb_output``/``mb_y`` set), so metric plugins and
    loggers work as with Avalanche's own templates.

    Args:
        agent: the agent to teach (changed in place).
        scenario: a scenario from :func:`make_benchmark`.
        strategy: one of our registered strategy names.
        plugins: Avalanche plugins, typically an ``EvaluationPlugin``.
        eval_batch: windows per evaluation iteration.
        settings: the strategy's settings (e.g. ``{"iterations": 300}``).
    """

    def __init__(
        self,
        *,
        agent,
        scenario,
        strategy: str = "cdiffgan",
        plugins: Sequence = (),
        eval_batch: int = 64,
        settings: dict | None = None,
    ):
        self.agent = agent
        self.streams: SpeakerStreams = scenario.personalize
        self.strategy_name = strategy
        self.settings = dict(settings or {})
        self.eval_batch = eval_batch
        self.clock = SimpleNamespace(train_iterations=0, train_exp_counter=0)
        """Counts like Avalanche's Clock plugin (x positions of the metric values)."""
        plugins = list(plugins)
        evaluators = [p for p in plugins if type(p).__name__ == "EvaluationPlugin"]
        self.evaluator = evaluators[0] if evaluators else None
        super().__init__(model=agent.model, device=agent.model.device, plugins=plugins)
        self.reports = []
        """The :class:`LearningReport` of every trained experience."""
        self.mbatch = None
        self.mb_output: torch.Tensor | None = None

    @property
    def mb_x(self):
        return self.mbatch[0]

    @property
    def mb_y(self):
        return self.mbatch[1]

    @property
    def mb_task_id(self):
        return self.mbatch[-1]

    def _train_exp(self, experience, eval_streams=None, **kwargs):
        i = experience.current_experience
        with forgetting_measured():  # the evaluation streams measure it
            report = self.agent.learn_speaker(
                self.streams.speakers[i], self.streams.train[i], strategy=self.strategy_name,
                **self.settings,
            )  # fmt: skip
        self.reports.append(report)
        self.model = self.agent.model
        self.clock.train_iterations += report.iterations
        self.clock.train_exp_counter += 1

    @torch.no_grad()
    def _eval_exp(self, **kwargs):
        i = self.experience.current_experience
        name = self.streams.speakers[i]
        if name not in self.agent.registry:
            return  # not learned yet: nothing to score
        row = self.agent.registry.get(name).row
        generator = self.agent.generator_for(name)  # an adapter speaker's own view
        windows = self.streams.test[i].windows(WINDOW, WINDOW)
        z_true = self.agent.stats.encode(windows.poses)
        for s in range(0, len(windows), self.eval_batch):
            audio = windows.audio[s : s + self.eval_batch]
            text = None if windows.text is None else windows.text[s : s + self.eval_batch]
            self.mbatch = (
                torch.from_numpy(audio),
                torch.from_numpy(z_true[s : s + self.eval_batch]),
                torch.full((len(audio),), i),
            )
            trigger_plugins(self, "before_eval_iteration", **kwargs)
            self.mb_output = torch.from_numpy(
                generate_windows(self.agent.model, audio, row, text, generator)
            )
            trigger_plugins(self, "after_eval_iteration", **kwargs)

    def _before_eval_exp(self, **kwargs):
        trigger_plugins(self, "before_eval_exp", **kwargs)

    def _after_eval_exp(self, **kwargs):
        i = self.experience.current_experience
        if self.streams.speakers[i] in self.agent.registry:
            trigger_plugins(self, "after_eval_exp", **kwargs)


# -- Avalanche's methods on our benchmark --------------------------------------------------


class GestureRegressor(MultiTaskModule):
    """The generator as an Avalanche multi-task model: task label → the speaker's style row.

    ``forward(audio, task_labels)`` returns ``(N, 64, 96)`` z-normalized poses.
    """

    def __init__(self, model, rows: dict[int, int]):
        super().__init__()
        self.gesture = model
        self.rows = dict(rows)

    def adaptation(self, experience) -> None:
        """Nothing to grow: every task's style row exists from the start (no class heads)."""
        if self.training:
            self.known_train_tasks_labels |= set(experience.task_labels)

    def forward(self, x: torch.Tensor, task_labels: torch.Tensor | int) -> torch.Tensor:
        # One pass for the whole batch: the task label only selects the style row.
        if isinstance(task_labels, int):
            task_labels = torch.full((len(x),), task_labels)
        speaker = torch.tensor([self.rows[int(t)] for t in task_labels], device=x.device)
        return self.gesture.generator(x, speaker)[0]

    def forward_single_task(self, x: torch.Tensor, task_label: int) -> torch.Tensor:
        return self.forward(x, int(task_label))


def avalanche_baseline(
    agent,
    scenario,
    plugins: Sequence = (),
    *,
    epochs: int = 1,
    lr: float = 1e-4,
    batch_size: int = 32,
    evaluator=None,
):
    """Avalanche's ``Naive`` template on our gesture streams, with Avalanche plugins.

    The generator of a copy of ``agent`` gets one new style row per experience; training uses an
    L1 loss on z-normalized poses (L_rec), so EWC's Fisher information and the replay buffer
    work as with classification. Pass ``EWCPlugin(...)`` or ``ReplayPlugin(...)`` in
    ``plugins``.

    Returns:
        The Avalanche strategy (call ``train`` / ``eval`` on the scenario's streams) and the
        task-label → style-row mapping.
    """
    from avalanche.training.supervised import Naive

    model = copy.deepcopy(agent.model)
    rows = {i: model.add_speaker("mean") for i in range(len(scenario.train_stream))}
    regressor = GestureRegressor(model, rows)
    params = model.generator.trainable_parameters()
    strategy = Naive(
        model=regressor,
        optimizer=torch.optim.Adam(params, lr=lr),
        criterion=torch.nn.L1Loss(),
        train_mb_size=batch_size,
        train_epochs=epochs,
        eval_mb_size=64,
        device=model.device,
        plugins=list(plugins),
        evaluator=evaluator,
    )
    return strategy, rows
