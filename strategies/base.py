"""What a learning strategy is: a registered name, a pydantic config and one method.

A strategy consumes one experience (plus whatever memory its definition allows, SPEC 5) and
moves the agent's model from G_{j-1} to G_j in place. The agent handles everything else:
copies, versions, the registry, storage and evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field, ValidationError

from personalize.batching import WindowBank
from personalize.data.experience import Experience
from personalize.data.poses import PoseStats
from personalize.importance import AdversarialImportanceSampling
from personalize.memory import Keeps, SpeakerMemory
from personalize.model import GestureModel, align_modes, fit_modes
from personalize.training import (
    MAX_ITERATIONS,
    BatchSize,
    DecayToStart,
    GanLoop,
    Iterations,
    LearningRate,
    LoopConfig,
    LoopPlugin,
    RecLoss,
    RecScale,
    Seed,
    Settings,
    Weight,
    WeightAverage,
    needs_raw_audio,
    progress_plugins,
    settings_error,
)

__all__ = [
    "Keeps",
    "LearningContext",
    "SpeakerMemory",  # lives in personalize.memory (the agent's saved state); re-exported
    "Strategy",
    "StrategyConfig",
    "StrategyOutcome",
]


class StrategyConfig(Settings):
    """Settings every strategy has (SPEC 5 defaults, CPU-sized iteration count).

    Every setting is bounded (``docs/strategies.md``, "Settings and their bounds"): unknown
    keys, booleans given for numbers, NaN or infinite values and values out of range are
    refused when the config is built, before any data is touched. A subclass that overrides
    a default keeps the bound by reusing the type (``iterations: Iterations = 300``).
    """

    iterations: Iterations = 600
    """Loop iterations (each a D or a G step), 1 to 10**7. The published setting is 4000 at
    lr 1e-4."""
    batch_size: BatchSize = 32
    """Windows per batch, 1 to 4096."""
    lr: LearningRate = 1e-3
    """Adam step size, > 0 and at most 1e6. Departure from SPEC 5 (1e-4): the CPU schedule is
    600 iterations, not 4000, and at 1e-4 a 2-minute speaker is far from learned after 600
    (finetune held-out PCK 0.38 vs 0.76 at 1e-3; ``docs/performance.md``)."""
    seed: Seed = 0
    """Seeds the holdout split, sampling and initialization: 0 to 2**32 - 1."""
    adv_weight: Weight = 0.1
    """Weight of L_adv. Departure from SPEC 5 (1): against the reused source discriminator a
    weight of 1 stalls learning (finetune PCK 0.30 after 600 iterations, below the source
    model's 0.32), as in pretraining (``personalize.training.PRETRAIN_ADV_WEIGHT``)."""
    mix_weight: Weight = 1.0
    id_weight: Weight = 0.1
    mixture: Literal["labels", "predicted"] = "labels"
    """What mixes the sub-generators in training (``LoopConfig.mixture``): the target's
    k-means labels, as Mix-StAGE trains, or the classifier's predictions (the behaviour
    before issue 11, which averages the modes into a collapsed mean pose)."""
    pose_modes: Literal["source", "speaker", "aligned"] = "source"
    """Which k-means table labels the new speaker's frames for the mixture: the model's own
    (fitted to the source speakers in pretraining, the published recipe) or ``"speaker"``, a
    table of ``num_modes`` centers fitted to the new speaker's training frames alone, so that
    every sub-generator serves one of this speaker's own gesture clusters (issue 11, item 4).
    The speaker's table labels only the new speaker's windows while it is learned; it is not
    kept, so later replay of that speaker labels with the model's table. ``"aligned"`` is the
    speaker's table with its rows matched one to one to the model's modes (least total
    distance, :func:`personalize.model.modes.align_modes`), so that sub-generator m learns the
    speaker's cluster nearest to what it already makes. The default keeps the source's table:
    measured in ``bench/bench_collapse.py`` and the benchmark (docs/results.md)."""
    importance_sampling: bool = False
    """Draw the new speaker's windows by AISLe's adversarial importance weights (thesis
    ch. 3.3.1, :mod:`personalize.importance`) instead of uniformly. Off by default: measured
    in ``bench/bench_collapse.py`` (docs/results.md, issue 11)."""
    importance_every: int = Field(50, ge=1, le=MAX_ITERATIONS)
    """Iterations between two estimates of the importance weights."""
    rec_loss: RecLoss = "l1"
    """L_rec's form (``LoopConfig.rec_loss``): the published L1 (the default), or the Cauchy
    loss, whose minimizer leans to the conditional mode instead of the median (issue 11; a
    departure from SPEC 3 when chosen, docs/strategies.md)."""
    rec_scale: RecScale = 0.5
    """The Cauchy loss's scale in z-units (``rec_loss="cauchy"`` only)."""
    weight_average: float = Field(0.0, ge=0.0, lt=1.0, allow_inf_nan=False)
    """Decay of an exponential moving average of the trained weights per G step
    (:class:`personalize.training.WeightAverage`), which replaces the last iterate at the end
    of every loop; 0 (the default) keeps the last iterate. Not part of any SPEC definition."""
    weight_decay: Weight = 0.0
    """Decoupled decay of the trained weights towards where each loop starts, per unit of step
    size (:class:`personalize.training.DecayToStart`, L2-SP): for an adapter a pull back to the
    source. 0 (the default) is off. Not part of any SPEC definition (issue 11's twenty-sixth
    session, ``docs/strategies.md``)."""

    def loop_config(self, **overrides) -> LoopConfig:
        """The shared loop's settings for this strategy."""
        base = dict(
            iterations=self.iterations,
            batch_size=self.batch_size,
            lr=self.lr,
            seed=self.seed,
            adv_weight=self.adv_weight,
            mix_weight=self.mix_weight,
            id_weight=self.id_weight,
            mixture=self.mixture,
            rec_loss=self.rec_loss,
            rec_scale=self.rec_scale,
            adv_ramp=0.0,  # the pretrained discriminator is reused: no ramp needed
        )
        return LoopConfig(**{**base, **overrides})


@dataclass
class LearningContext:
    """Everything a strategy may use to learn one speaker.

    Attributes:
        model: the model to train in place (the agent's working copy of G_{j-1}).
        previous: a frozen copy of G_{j-1} (same weights as ``model`` at the start).
        stats: the agent's pose statistics.
        experience: the new speaker's training data.
        speaker: the new speaker's name.
        row: the new speaker's style-table row (already added).
        old_rows: style rows of every speaker known before this one (source speakers too).
        memory: what the agent kept of earlier speakers, by name.
        device: the training device.
        progress: show a progress bar (a string labels it): :meth:`Strategy.run_loop` adds a
            :class:`personalize.progress.ProgressBar` to every loop it runs.
        plugins: extra loop plugins of the caller (logging, checkpoint scores), run by every
            loop the strategy runs.
        adapters: the adapters of the known adapter speakers, by name (read-only: a strategy
            may start from one, e.g. ``adapter(warm_start=True)``, never change one).
    """

    model: GestureModel
    previous: GestureModel
    stats: PoseStats
    experience: Experience
    speaker: str
    row: int
    old_rows: list[int]
    memory: dict[str, SpeakerMemory]
    device: torch.device
    progress: bool | str = False
    plugins: list[LoopPlugin] = field(default_factory=list)
    adapters: dict[str, Any] = field(default_factory=dict)
    pose_modes: Literal["source", "speaker", "aligned"] = "source"
    """Which table labels the new speaker's windows in :meth:`new_bank`
    (``StrategyConfig.pose_modes``)."""
    seed: int = 0
    """The strategy's seed (the k-means seed of a speaker's own table)."""
    speaker_modes: np.ndarray | None = None
    """``(M, F)`` the speaker's own table once :meth:`new_bank` has fitted it (``pose_modes``
    ``"speaker"`` or ``"aligned"``); None while the model's table labels the windows."""

    def new_bank(self) -> WindowBank:
        """The new speaker's training windows, z-normalized and mode-labelled (also kept as
        :attr:`current_bank`, the bank importance sampling re-weights)."""
        windows = self.experience.windows()
        centers = self.model.mode_centers.cpu().numpy()
        if self.pose_modes != "source":
            own = fit_modes(self.stats.encode(windows.poses), len(centers), seed=self.seed)
            self.speaker_modes = align_modes(own, centers) if self.pose_modes == "aligned" else own
            centers = self.speaker_modes
        self.current_bank = WindowBank(windows, self.stats, self.row, centers, device=self.device)
        return self.current_bank

    def kept(self, tensor: str, kind: Keeps | None = None) -> list[SpeakerMemory]:
        """The memories of earlier speakers that hold ``tensor`` windows (``"audio"`` or
        ``"poses"``), of ``kind`` when given: what a rehearsing strategy can draw on."""
        return [
            m
            for m in self.memory.values()
            if m.row in self.old_rows
            and len(m.tensors.get(tensor, ()))
            and (kind is None or m.kind == kind)
        ]

    def memory_bank(self, memory: SpeakerMemory) -> WindowBank:
        """An old speaker's kept real windows as a bank (real data, not the current speaker)."""
        centers = self.model.mode_centers.cpu().numpy()
        return WindowBank(
            memory.windows(), self.stats, memory.row, centers, current=False, device=self.device
        )


@dataclass
class StrategyOutcome:
    """What a strategy reports back to the agent."""

    iterations: int
    history: list[dict[str, float]] = field(default_factory=list)
    memory: dict[str, SpeakerMemory] = field(default_factory=dict)
    """The memory the agent should keep afterwards for every speaker (replaces the old)."""
    adapter: torch.nn.Module | None = None
    """A private per-speaker adapter (``adapter`` strategy) instead of changed shared weights."""
    current_bank: WindowBank | None = None
    """The new speaker's bank, once :meth:`new_bank` has built it."""


class Strategy:
    """Base class: subclasses set ``name``, ``keeps``, ``Config`` and implement ``learn``."""

    name: ClassVar[str] = ""
    keeps: ClassVar[Keeps] = "nothing"
    """What the strategy keeps of old speakers (SPEC 5 table)."""
    Config: ClassVar[type[StrategyConfig]] = StrategyConfig
    summary: ClassVar[str] = ""
    trains_old_rows: ClassVar[bool] = False
    """Whether the definition trains earlier speakers' style rows (replayed or aligned old
    speaker ids); False promises that their rows stay bit-identical."""
    trains_shared_weights: ClassVar[bool] = True
    """Whether learning changes the generator weights every speaker shares (``adapter``
    trains a private adapter instead)."""

    def __init__(self, config: StrategyConfig | None = None, **settings):
        if config is not None and settings:
            raise TypeError("pass either a config or keyword settings, not both")
        if config is None:
            config = self.validate_settings(**settings)
        self.config = config

    @classmethod
    def validate_settings(cls, **settings) -> StrategyConfig:
        """This strategy's config from keyword settings, every bound checked.

        Raises:
            ConfigError: naming each bad setting and its bound (and the valid names when a
                key is unknown).
        """
        try:
            return cls.Config(**settings)
        except ValidationError as error:
            owner = f"strategy {cls.name!r}" if cls.name else cls.__name__
            raise settings_error(error, owner, cls.Config.model_fields) from None

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        raise NotImplementedError

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        """Style rows of the earlier speakers this strategy's definition rehearses while it
        changes the shared weights (from kept memory or from G_{j-1}). The empty set by
        default: fine-tuning rehearses nobody. The agent warns, before training, about every other
        known speaker (:class:`~personalize.errors.ForgettingWarning`)."""
        return set()

    # -- helpers shared by the strategies -------------------------------------------------
    def trainable(self, model: GestureModel) -> list[torch.nn.Parameter]:
        """Parameters trained by default: the whole generator."""
        return model.generator.trainable_parameters()

    def run_loop(
        self,
        ctx: LearningContext,
        batch_fn,
        *,
        trainable: list[torch.nn.Parameter] | None = None,
        plugins: list[LoopPlugin] = (),
        train_critics: bool = True,
        generator: torch.nn.Module | None = None,
        progress: bool | str | None = None,
        **loop_overrides,
    ) -> GanLoop:
        """Run the shared GAN loop on ``ctx.model`` with this strategy's settings.

        The loop runs ``plugins``, then the caller's ``ctx.plugins``, then a progress bar when
        ``progress`` (default ``ctx.progress``) asks for one.
        """
        progress = ctx.progress if progress is None else progress
        if self.config.importance_sampling and ctx.current_bank is not None:
            plugins = [
                AdversarialImportanceSampling(ctx.current_bank, self.config.importance_every),
                *plugins,
            ]
        if self.config.weight_average > 0:
            plugins = [*plugins, WeightAverage(self.config.weight_average)]
        if self.config.weight_decay > 0:
            plugins = [DecayToStart(self.config.weight_decay), *plugins]
        trainable = self.trainable(ctx.model) if trainable is None else trainable
        before = {p: p.requires_grad for p in ctx.model.generator.parameters()}
        for p in ctx.model.generator.parameters():
            p.requires_grad_(False)
        for p in trainable:
            p.requires_grad_(True)
        try:
            loop = GanLoop(
                ctx.model,
                self.config.loop_config(**loop_overrides),
                batch_fn,
                trainable=trainable,
                train_critics=train_critics,
                plugins=[*plugins, *ctx.plugins, *progress_plugins(progress)],
                generator=generator,
            )
            loop.train()
        finally:
            for p, flag in before.items():
                p.requires_grad_(flag)
        return loop

    def cache_encoder_features(self, ctx: LearningContext, *banks: WindowBank) -> bool:
        """Precompute the audio encoder's features of ``banks`` if this strategy freezes it.

        An optimization, not part of any definition: with the encoder frozen its output for a
        window never changes, so computing it once per window gives the loop the same values
        (to float rounding) without an encoder pass per step, which is a third to a half of a
        step's cost on CPU. Returns whether the features were cached.
        """
        encoder = {id(p) for p in ctx.model.generator.encoder.parameters()}
        if any(id(p) in encoder for p in self.trainable(ctx.model)) or needs_raw_audio(ctx.plugins):
            return False
        for bank in banks:
            bank.cache_audio_features(ctx.model.generator)
        return True

    def new_memory(self, ctx: LearningContext) -> dict[str, SpeakerMemory]:
        """Keep what ``keeps`` allows of the new speaker, and everything already kept."""
        memory = dict(ctx.memory)
        if self.keeps == "nothing":
            return memory
        memory[ctx.speaker] = SpeakerMemory.of_experience(
            ctx.speaker, ctx.row, self.keeps, ctx.experience
        )
        return memory
