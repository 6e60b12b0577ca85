"""The shared GAN training loop and source-model pretraining (SPEC 3, 5, 8).

Every strategy and the pretraining run the same loop, drawn here as Avalanche draws its
templates::

    train(iterations)
    ├── before_training
    └── for each iteration
        ├── before_iteration
        ├── batch = batch_fn(loop)                 # strategies decide what a batch holds
        ├── batch = plugin.transform_batch(batch)  # e.g. audio masking (personalize.augment)
        ├── with probability d_prob: d_step(batch)
        │   ├── before_d_step
        │   ├── noise = plugin.transform_noise(draw_noise())   # e.g. MineGAN's miner
        │   ├── L_D = L1(D(real), 1) + L1(D(fake), 0) + CE(P(real), speaker)
        │   │        (adversarial="wgan-gp": D(fake) − D(real) + λ_GP GP instead of the L1s)
        │   └── after_d_step
        ├── else: g_step(batch)
        │   ├── before_g_step
        │   ├── noise = plugin.transform_noise(draw_noise())
        │   ├── L_G = w_rec L_rec + w_adv L_adv + w_mix L_mix + w_id L_id + Σ plugin.g_losses
        │   └── after_g_step
        └── after_iteration                    # e.g. the progress bar (personalize.progress)
    after_training                             # (on an exception: on_exception instead)

Losses follow the published code: L_rec is an L1 on z-normalized poses; the adversarial loss is
an L1 between the velocity discriminator's scores and 0/1 targets, its weight ramped up over the
first part of training; gradients are clipped to norm 1. ``LoopConfig.adversarial="wgan-gp"``
switches the adversarial pair to WGAN-GP (Gulrajani et al. 2017), which MineGAN uses. Under
``torchrun`` the generator and the critics are wrapped in DistributedDataParallel; every rank
draws the same global batch and trains on its share, so results match one process with the same
global batch.

Plugins are checked when they are defined and when the loop is built: a public method named like
a hook (``before_*``/``after_*``, or close to a hook's name) that is not one is refused, so a
misspelt hook cannot silently never fire. Training leaves torch's global random state as the
caller had it (:func:`seeded_rng`).
"""

from __future__ import annotations

import difflib
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator
from torch import nn
from torch.nn import functional as F

from personalize.batching import Batch, SizeWeightedMix, WindowBank
from personalize.data.experience import Experience, concat_windows
from personalize.data.poses import PoseStats
from personalize.errors import ConfigError, DataError, DivergenceError
from personalize.model import GestureModel, default_device, fit_modes, preset_config

# ---------------------------------------------------------------------------------------------
# Loss terms: the one place each is defined.


def rec_loss(
    pred: torch.Tensor, target: torch.Tensor, kind: str = "l1", scale: float = 0.5
) -> torch.Tensor:
    """L_rec between generated and target z-normalized poses: the mean L1 (the published
    loss, ``kind="l1"``), or the mean Cauchy loss ``c · log(1 + (r / c)²)`` of every residual
    ``r`` at scale ``c`` (``kind="cauchy"``, an option of issue 11, not a SPEC definition).

    The L1's minimizer is the conditional median of each coordinate: where a speaker either
    rests or strokes, it lands between. The Cauchy loss is quadratic below ``c`` and grows only
    logarithmically above it (its gradient ``2rc / (c² + r²)`` peaks at 1 at ``r = c``, the L1's
    constant slope, and falls off beyond), so a residual far larger than ``c`` pulls little and
    its minimizer leans to the conditional mode, the pose that is within ``c`` most often: what
    PCK rewards. ``scale`` is ``c`` in z-units (standard deviations of each coordinate).
    """
    if kind == "l1":
        return F.l1_loss(pred, target)
    if kind == "cauchy":
        return scale * torch.log1p(((pred - target) / scale).square()).mean()
    raise ValueError(f"unknown reconstruction loss {kind!r}; expected 'l1' or 'cauchy'")


def adv_generator_loss(scores_fake: torch.Tensor) -> torch.Tensor:
    """L_adv for G: L1 between D's scores on generated poses and the 'real' target 1."""
    return (scores_fake - 1).abs().mean()


def adv_discriminator_loss(scores_real: torch.Tensor, scores_fake: torch.Tensor) -> torch.Tensor:
    """D's loss: L1 to 1 on real and to 0 on generated poses."""
    return 0.5 * ((scores_real - 1).abs().mean() + scores_fake.abs().mean())


def wgan_generator_loss(scores_fake: torch.Tensor) -> torch.Tensor:
    """WGAN L_adv for G: −E[D(fake)] (D's scores averaged over windows and positions)."""
    return -scores_fake.mean()


def wgan_critic_loss(scores_real: torch.Tensor, scores_fake: torch.Tensor) -> torch.Tensor:
    """WGAN critic loss: E[D(fake)] − E[D(real)] (without the gradient penalty)."""
    return scores_fake.mean() - scores_real.mean()


def gradient_penalty(scores: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
    """WGAN-GP penalty E[(‖∇_x D(x)‖₂ − 1)²] at interpolated windows ``inputs``.

    Args:
        scores: ``(B, S)`` D's scores of ``inputs``; a window's critic value is their mean.
        inputs: ``(B, T, D)`` interpolates of real and generated poses, with ``requires_grad``.
    """
    (grads,) = torch.autograd.grad(scores.mean(dim=1).sum(), inputs, create_graph=True)
    return ((grads.flatten(1).norm(dim=1) - 1) ** 2).mean()


def mix_loss(mode_logits: torch.Tensor, modes: torch.Tensor) -> torch.Tensor:
    """L_mix: cross-entropy of the cluster classifier against k-means mode labels."""
    return F.cross_entropy(mode_logits, modes)


def id_loss(style_logits: torch.Tensor, speaker: torch.Tensor) -> torch.Tensor:
    """L_id: cross-entropy of the style encoder's speaker logits against the speaker id."""
    return F.cross_entropy(style_logits, speaker)


# ---------------------------------------------------------------------------------------------
# Configuration: bounded settings, checked before any data is touched.

MAX_ITERATIONS = 10_000_000
"""Most loop iterations a run may ask for (far beyond any schedule; a typo guard)."""
MAX_BATCH_SIZE = 4096
"""Largest batch (windows of 64 frames) a run may ask for."""
MAX_LR = 1e6
"""Largest learning rate accepted. Rates far above the defaults (1e-3) are accepted but
diverge; the loop's health check then stops the run (:class:`DivergenceError`)."""
MAX_WEIGHT = 1e6
"""Largest loss weight accepted."""
MAX_SEED = 2**32 - 1
"""Largest seed of a strategy or of pretraining: scikit-learn's k-means and the seed of a
second stage (``seed + 1``) must still accept it (torch takes up to 2**64 - 1, numpy any
non-negative integer)."""

Iterations = Annotated[int, Field(ge=1, le=MAX_ITERATIONS)]
"""Loop iterations of a learning run: at least 1 (0 would commit an untrained speaker)."""
BatchSize = Annotated[int, Field(ge=1, le=MAX_BATCH_SIZE)]
LearningRate = Annotated[float, Field(gt=0, le=MAX_LR, allow_inf_nan=False)]
Weight = Annotated[float, Field(ge=0, le=MAX_WEIGHT, allow_inf_nan=False)]
"""A loss weight: finite, >= 0 (0 drops the term)."""
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Beta = Annotated[float, Field(ge=0, lt=1)]
"""One of Adam's two moment decay rates."""
RecLoss = Literal["l1", "cauchy"]
"""L_rec's form (:func:`rec_loss`): the published L1, or the mode-seeking Cauchy loss."""
RecScale = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]
"""The Cauchy loss's scale in z-units (``rec_loss="cauchy"`` only)."""


class Settings(BaseModel):
    """Base of the SDK's training settings: unknown keys refused, booleans refused as numbers.

    pydantic would read ``True`` as 1 for an ``int`` or ``float`` field; a boolean given for a
    number is almost always a misplaced flag, so it is refused.
    """

    model_config = ConfigDict(extra="forbid")

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        if isinstance(value, bool) and cls.model_fields[info.field_name].annotation is not bool:
            raise ValueError("expected a number, got a boolean")
        return value


def settings_error(error: ValidationError, owner: str, valid: Iterable[str]) -> ConfigError:
    """One readable :class:`ConfigError` for a pydantic error: each bad setting, its value and
    the rule it breaks; the valid names too when a key is unknown."""
    problems, unknown = [], False
    for item in error.errors():
        name = ".".join(str(part) for part in item["loc"]) or "settings"
        if item["type"] == "extra_forbidden":
            unknown = True
            problems.append(f"unknown setting {name!r}")
            continue
        message = item["msg"].removeprefix("Value error, ")
        if message.startswith("Input should be"):  # "lr=0: must be greater than 0"
            message = "must be" + message.removeprefix("Input should be")
        value = repr(item.get("input"))
        value = value if len(value) <= 60 else value[:57] + "..."
        problems.append(f"{name}={value}: {message[:1].lower()}{message[1:]}")
    text = f"invalid settings for {owner}: " + "; ".join(problems)
    if unknown:
        text += f"\nvalid settings: {', '.join(sorted(valid))}"
    return ConfigError(text)


class LoopConfig(Settings):
    """Settings of the GAN loop shared by pretraining and every strategy (bounded)."""

    iterations: Annotated[int, Field(ge=0, le=MAX_ITERATIONS)] = 1000
    """Iterations of :meth:`GanLoop.train` (0 runs none: pretraining's initialized model)."""
    batch_size: BatchSize = 32
    lr: LearningRate = 1e-4
    betas: tuple[Beta, Beta] = (0.5, 0.999)
    grad_clip: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    d_prob: Annotated[float, Field(ge=0, le=1)] = 0.5
    """Probability that an iteration is a D step (else a G step)."""
    adv_weight: Weight = 1.0
    adv_ramp: Annotated[float, Field(ge=0, le=1)] = 0.3
    """Fraction of the iterations over which the adversarial weight ramps from 0 to full."""
    adversarial: Literal["l1", "wgan-gp"] = "l1"
    """Adversarial loss pair: ``l1`` (the published code: L1 of D's scores to 0/1 targets) or
    ``wgan-gp`` (Wasserstein critic with gradient penalty, as MineGAN)."""
    gp_weight: Weight = 10.0
    """λ_GP of the gradient penalty (``adversarial="wgan-gp"`` only)."""
    rec_weight: Weight = 1.0
    """Weight of L_rec in L_G (0 drops the paired reconstruction term, as MineGAN)."""
    rec_loss: RecLoss = "l1"
    rec_scale: RecScale = 0.5
    mix_weight: Weight = 1.0
    id_weight: Weight = 0.1
    noise_std: Annotated[float, Field(ge=0, le=MAX_WEIGHT, allow_inf_nan=False)] = 1.0
    """Std of the per-window noise drawn while training (0 disables it)."""
    mixture: Literal["labels", "predicted"] = "labels"
    """What mixes the M sub-generators while training: the k-means ``labels`` of the target
    frames of real rows (Mix-StAGE: each sub-generator learns its own cluster, the classifier
    H learns to pick it through L_mix) or H's ``predicted`` probabilities. Generation always
    uses H; rows that are not real (pseudo targets of remembered inputs) and batches without
    labels use H's probabilities either way."""
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    """Seeds the batch sampler (torch) and the D/G coin (numpy, ``seed + 1``). Wider than
    :data:`MAX_SEED` because strategies derive stage seeds from theirs (MineGAN's
    ``seed + 1``)."""


@dataclass
class GeneratorOutput:
    """What one generator forward pass produced, for losses and plugins."""

    poses: torch.Tensor
    mode_logits: torch.Tensor
    activations: list[torch.Tensor]
    noise: torch.Tensor | None


HOOKS = (
    "before_training",
    "after_training",
    "before_iteration",
    "after_iteration",
    "before_d_step",
    "after_d_step",
    "before_g_step",
    "after_g_step",
)
"""The loop-position hooks, each called with the loop (see the module docstring)."""

PLUGIN_METHODS = (*HOOKS, "g_losses", "transform_noise", "transform_batch", "on_exception")
"""Every method of :class:`LoopPlugin` the loop calls."""


def _misnamed_hooks(names: Iterable[str]) -> list[str]:
    """The public names that look like a plugin method but are none (a misspelt hook)."""
    bad = []
    for name in names:
        if name.startswith("_") or name in PLUGIN_METHODS:
            continue
        if name.startswith(("before_", "after_")) or difflib.get_close_matches(
            name, PLUGIN_METHODS, n=1, cutoff=0.85
        ):
            bad.append(name)
    return bad


def _hook_error(owner: str, names: list[str]) -> ConfigError:
    hints = []
    for name in names:
        close = difflib.get_close_matches(name, PLUGIN_METHODS, n=1, cutoff=0.6)
        hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return ConfigError(
        f"{owner} defines {', '.join(hints)}, which the loop never calls; loop plugin "
        f"methods are: {', '.join(PLUGIN_METHODS)} (rename helpers to start with '_')"
    )


class LoopPlugin:
    """Base class of loop plugins: override the hooks you need (all receive the loop).

    A subclass that defines a public method named like a hook but not one (``before_*``,
    ``after_*``, or a near miss such as ``after_iteraton`` or ``g_loss``) is refused
    when the class is defined, and :class:`GanLoop` checks its plugins again (instance
    attributes included) when it is built.
    """

    needs_raw_audio: bool = False
    """Whether the plugin reads the batches' raw audio (e.g. to mask it): strategies then do
    not cache the frozen audio encoder's features (:func:`needs_raw_audio`)."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        own = [name for name, value in vars(cls).items() if callable(value) or
               isinstance(value, (staticmethod, classmethod))]  # fmt: skip
        bad = _misnamed_hooks(own)
        if bad:
            raise _hook_error(f"loop plugin class {cls.__qualname__}", bad)

    def before_training(self, loop: GanLoop) -> None: ...
    def after_training(self, loop: GanLoop) -> None: ...
    def before_iteration(self, loop: GanLoop) -> None: ...
    def after_iteration(self, loop: GanLoop) -> None: ...
    def before_d_step(self, loop: GanLoop) -> None: ...
    def after_d_step(self, loop: GanLoop) -> None: ...
    def before_g_step(self, loop: GanLoop) -> None: ...
    def after_g_step(self, loop: GanLoop) -> None: ...

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        """Called instead of ``after_training`` when training raises (then it propagates).

        For releasing what ``before_training`` acquired, e.g. a progress bar's live display.
        """

    def g_losses(
        self, loop: GanLoop, batch: Batch, output: GeneratorOutput
    ) -> dict[str, torch.Tensor]:
        """Extra generator loss terms, added to L_G with weight 1 (already weighted)."""
        return {}

    def transform_noise(self, loop: GanLoop, noise: torch.Tensor) -> torch.Tensor:
        """Map the drawn ``(B, noise_dim)`` training noise before G sees it (D and G steps).

        Plugins are applied in order; the default is the identity. Gradients flow through the
        returned tensor in G steps, so a plugin may train a network here (MineGAN's miner).
        """
        return noise

    def transform_batch(self, loop: GanLoop, batch: Batch) -> Batch:
        """Map the drawn global batch before the step sees it (D and G steps alike).

        Plugins are applied in order, after ``batch_fn``; the default is the identity. For
        input augmentation (:class:`personalize.augment.AudioMasking`); a plugin must return a
        new batch rather than change the drawn one's tensors, which a bank may share.
        """
        return batch


def needs_raw_audio(plugins: Iterable[LoopPlugin]) -> bool:
    """Whether any of ``plugins`` transforms the raw audio, so encoder features must not be
    cached (:attr:`LoopPlugin.needs_raw_audio`)."""
    return any(getattr(plugin, "needs_raw_audio", False) for plugin in plugins)


def check_plugin(plugin: LoopPlugin) -> None:
    """Refuse an object that is not a :class:`LoopPlugin` or holds a misnamed hook.

    Raises:
        ConfigError: naming the offending attribute and the loop's plugin methods.
    """
    if not isinstance(plugin, LoopPlugin):
        raise ConfigError(
            f"loop plugins must subclass personalize.training.LoopPlugin, got "
            f"{type(plugin).__name__}"
        )
    own = [name for name, value in vars(plugin).items() if callable(value)]
    bad = _misnamed_hooks([*own, *dir(type(plugin))])
    if bad:
        raise _hook_error(f"loop plugin {type(plugin).__name__}", sorted(set(bad)))


@contextmanager
def seeded_rng(seed: int, device: torch.device | str | None = None) -> Iterator[None]:
    """Seed torch's global generators for a block, then give the caller back its own state.

    Inside, the CPU generator (and, for a CUDA ``device``, that device's generator) is seeded
    with ``seed`` exactly as ``torch.manual_seed`` seeds it, so the draws are the ones a
    ``torch.manual_seed(seed)`` before the block gives; afterwards the caller's state is
    restored (``torch.random.fork_rng``). Other devices are neither touched nor initialized.
    """
    device = torch.device(device) if device is not None else torch.device("cpu")
    devices = []
    if device.type == "cuda":
        devices = [device.index if device.index is not None else torch.cuda.current_device()]
    with torch.random.fork_rng(devices=devices):
        torch.random.default_generator.manual_seed(seed)
        for index in devices:
            with torch.cuda.device(index):
                torch.cuda.manual_seed(seed)
        yield


@dataclass
class Distributed:
    """This process's place in a ``torch.distributed`` job (rank 0 of 1 when alone)."""

    rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @classmethod
    def from_env(cls) -> Distributed:
        """Join the job ``torchrun`` describes in the environment, if any.

        Uses NCCL on CUDA and gloo on CPU.
        """
        import torch.distributed as dist

        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        if not dist.is_initialized():
            backend = "nccl" if torch.cuda.is_available() else "gloo"
            dist.init_process_group(backend=backend)
        return cls(rank=dist.get_rank(), world_size=dist.get_world_size())


class _Critics(nn.Module):
    """D and P behind one forward, so one DDP wrapper serves the D step."""

    def __init__(self, discriminator: nn.Module, style_encoder: nn.Module):
        super().__init__()
        self.discriminator = discriminator
        self.style_encoder = style_encoder

    def forward(self, d_input: torch.Tensor, p_input: torch.Tensor):
        return self.discriminator(d_input), self.style_encoder(p_input)


class GanLoop:
    """The training loop: one D or G step per iteration, hooks for plugins.

    Args:
        model: the model to train in place.
        config: loop settings.
        batch_fn: returns the next global batch; called once per iteration.
        trainable: generator parameters to train (default: all of the generator).
        train_critics: whether D and the style encoder are trained in D steps.
        plugins: loop plugins, called in order (checked by :func:`check_plugin`); e.g.
            :class:`personalize.progress.ProgressBar` for a progress bar.
        dist: the distributed context (default: one process).
        generator: the module that generates (default ``model.generator``); e.g. the shared
            generator seen through a speaker's adapter.
    """

    def __init__(
        self,
        model: GestureModel,
        config: LoopConfig,
        batch_fn: Callable[[GanLoop], Batch],
        *,
        trainable: Iterable[nn.Parameter] | None = None,
        train_critics: bool = True,
        plugins: Sequence[LoopPlugin] = (),
        dist: Distributed | None = None,
        generator: nn.Module | None = None,
    ):
        self.model = model
        self.config = config
        self.batch_fn = batch_fn
        self.plugins = list(plugins)
        for plugin in self.plugins:
            check_plugin(plugin)
        self.dist = dist or Distributed()
        self.device = model.device
        self.generator = generator if generator is not None else model.generator
        self.critics = _Critics(model.discriminator, model.style_encoder)
        params = list(trainable) if trainable is not None else self.generator.trainable_parameters()
        if not params:
            raise ConfigError("nothing to train: the trainable parameter set is empty")
        self.g_params = params
        self._frozen = [p for p in self.generator.parameters() if all(p is not q for q in params)]
        trained = {id(p) for p in params}
        self._encoder_trains = any(id(p) in trained for p in model.generator.encoder.parameters())
        self.train_critics = train_critics
        self.g_opt = torch.optim.Adam(params, lr=config.lr, betas=config.betas)
        self.d_opt = torch.optim.Adam(self.critics.parameters(), lr=config.lr, betas=config.betas)
        self.sampler = torch.Generator().manual_seed(config.seed)
        """Seeds batch sampling: identical on every rank."""
        self.coin = np.random.default_rng(config.seed + 1)
        self.iteration = 0
        """Index of the current iteration."""
        self.total = 0
        """Iterations the current (or last) :meth:`train` call runs."""
        self.batch: Batch | None = None
        """The current global batch."""
        self.losses: dict[str, float] = {}
        """Loss terms of the last step."""
        self.history: list[dict[str, float]] = []
        """Loss terms of every step, with the iteration and the step kind."""
        self.style_known: set[int] = set()
        """Style rows the style encoder P has been trained on in this loop (D steps on batches
        of several speakers): the rows L_id covers (:meth:`id_rows`)."""
        self.g_module: nn.Module = self.generator
        self.c_module: nn.Module = self.critics
        if self.dist.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            for p in self._frozen:
                p.requires_grad_(False)
            self.g_module = DDP(self.generator)
            self.c_module = DDP(self.critics)

    # -- plugins ---------------------------------------------------------------------------
    def _call(self, hook: str) -> None:
        for plugin in self.plugins:
            getattr(plugin, hook)(self)

    # -- helpers strategies use ----------------------------------------------------------
    @property
    def adv_weight(self) -> float:
        """Adversarial weight at this iteration (linear ramp)."""
        ramp = max(1.0, self.config.adv_ramp * self.config.iterations)
        return self.config.adv_weight * min(1.0, (self.iteration + 1) / ramp)

    def draw_noise(self, n: int) -> torch.Tensor | None:
        """Per-window training noise for ``n`` rows (seeded, identical on every rank).

        Every plugin's :meth:`LoopPlugin.transform_noise` is applied, in order.
        """
        dim = self.generator.config.noise_dim
        if not dim or self.config.noise_std <= 0:
            return None
        noise = (torch.randn(n, dim, generator=self.sampler) * self.config.noise_std).to(
            self.device
        )
        for plugin in self.plugins:
            noise = plugin.transform_noise(self, noise)
        return noise

    def generate(
        self, batch: Batch, noise: torch.Tensor | None, module: nn.Module | None = None
    ) -> GeneratorOutput:
        """Run the generator on a batch, keeping decoder activations."""
        module = module or self.generator
        extra = {}
        if batch.audio_features is not None:
            if self._encoder_trains:
                raise ConfigError(
                    "the batch carries cached audio features but the audio encoder is being "
                    "trained; cache them only for strategies that freeze the encoder"
                )
            extra["audio_features"] = batch.audio_features
        if self.config.mixture == "labels" and batch.modes is not None:
            # Rows treated as real train their labelled sub-generator; remembered inputs with
            # pseudo targets keep H's mixture, the one generation uses, so that L_ccf-style
            # alignment compares like with like.
            extra["modes"] = torch.where(batch.adversarial[:, None], batch.modes, -1)
        poses, logits, acts = module(
            batch.audio, batch.speaker, batch.text, noise, frames=batch.frames,
            with_activations=True, **extra,
        )  # fmt: skip
        return GeneratorOutput(poses, logits, acts, noise)

    def _local(self, batch: Batch, noise: torch.Tensor | None):
        if not self.dist.enabled:
            return batch, noise
        rank, world = self.dist.rank, self.dist.world_size
        local_noise = None if noise is None else noise[rank::world]
        return batch.shard(rank, world), local_noise

    def _clip_and_step(
        self, params: list[nn.Parameter], opt: torch.optim.Optimizer, step: str
    ) -> float:
        norm = float(torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip))
        if not math.isfinite(norm):  # the step would write NaN into every weight it touches
            raise self._diverged(f"the {step} step's gradient norm is {norm}")
        opt.step()
        return norm

    # -- health ------------------------------------------------------------------------------
    def _diverged(self, what: str) -> DivergenceError:
        return DivergenceError(
            f"training diverged at iteration {self.iteration + 1} of {self.total}: {what}; "
            f"lower the learning rate (lr={self.config.lr:g}) or the loss weights"
        )

    def check_losses(self, losses: dict[str, float], step: str) -> None:
        """Refuse a step whose loss terms are not finite (the floats the step already made).

        Raises:
            DivergenceError: naming the iteration and the non-finite terms.
        """
        bad = {k: v for k, v in losses.items() if not math.isfinite(v)}
        if bad:
            terms = ", ".join(f"{k}={v}" for k, v in bad.items())
            raise self._diverged(f"the {step} step's losses are not finite ({terms})")

    def check_weights(self) -> None:
        """Refuse a run that left a trained weight non-finite (one pass over the parameters).

        Raises:
            DivergenceError: naming the first non-finite parameters.
        """
        params = list(self.g_params)
        if self.train_critics:
            params += list(self.critics.parameters())
        bad = nonfinite_parameters(params, self.model, self.generator)
        if bad:
            shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
            raise DivergenceError(
                f"training diverged: after {self.total} iterations {shown} hold NaN or "
                f"infinite values; lower the learning rate (lr={self.config.lr:g}) or the "
                "loss weights"
            )

    # -- steps -----------------------------------------------------------------------------
    def d_step(self, batch: Batch) -> dict[str, float]:
        """Train D on rows treated as real vs generated ones, and P on the real rows."""
        self._call("before_d_step")
        if not self.train_critics:
            self._call("after_d_step")
            return {}
        noise = self.draw_noise(len(batch))
        batch, noise = self._local(batch, noise)
        real = batch.adversarial
        self.d_opt.zero_grad(set_to_none=True)
        if not bool(real.any()):
            self._call("after_d_step")
            return {}
        real_batch = batch.select(real)
        real_noise = None if noise is None else noise[real]
        with torch.no_grad():
            fake = self.generate(real_batch, real_noise).poses
        n = len(real_batch)
        logs: dict[str, float] = {}
        if self.config.adversarial == "wgan-gp":
            # One critic pass over real, fake and their interpolates (one DDP forward).
            eps = torch.rand(n, 1, 1, generator=self.sampler).to(fake.device)
            mixed = (eps * real_batch.target + (1 - eps) * fake).requires_grad_(True)
            scores, style_logits = self.c_module(
                torch.cat([real_batch.target, fake, mixed]), real_batch.target
            )
            gp = gradient_penalty(scores[2 * n :], mixed)
            loss_d = wgan_critic_loss(scores[:n], scores[n : 2 * n]) + self.config.gp_weight * gp
            logs["gp"] = float(gp.detach())
        else:
            scores, style_logits = self.c_module(
                torch.cat([real_batch.target, fake]), real_batch.target
            )
            loss_d = adv_discriminator_loss(scores[:n], scores[n:])
        # P learns to tell speakers apart only from batches that hold several: trained on one
        # speaker's windows alone it would collapse to always naming that speaker. (Weight 0
        # rather than skipping, so every critic parameter stays in the graph under DDP.)
        several = bool((real_batch.speaker != real_batch.speaker[0]).any())
        loss_p = id_loss(style_logits, real_batch.speaker) * (1.0 if several else 0.0)
        if several:
            self.style_known.update(real_batch.speaker.unique().tolist())
        (loss_d + loss_p).backward()
        self._clip_and_step(list(self.critics.parameters()), self.d_opt, "D")
        self._call("after_d_step")
        return {"d": float(loss_d.detach()), "style_encoder": float(loss_p.detach()), **logs}

    def g_step(self, batch: Batch) -> dict[str, float]:
        """Train G on every row: L_rec, L_adv on adversarial rows, L_mix, L_id, plugins."""
        self._call("before_g_step")
        noise = self.draw_noise(len(batch))
        batch, noise = self._local(batch, noise)
        self.g_opt.zero_grad(set_to_none=True)
        for p in self.critics.parameters():
            p.requires_grad_(False)  # D and P are frozen for the generator's terms
        try:
            out = self.generate(batch, noise, self.g_module)
            terms = self.generator_terms(batch, out)
            for plugin in self.plugins:
                terms.update(plugin.g_losses(self, batch, out))
            total = sum(terms.values())
            total.backward()
        finally:
            for p in self.critics.parameters():
                p.requires_grad_(True)
        self._clip_and_step(self.g_params, self.g_opt, "G")
        self._call("after_g_step")
        return {k: float(v.detach()) for k, v in terms.items()}

    def generator_terms(self, batch: Batch, out: GeneratorOutput) -> dict[str, torch.Tensor]:
        """The standard generator terms (SPEC 3): L_rec, L_adv, L_mix, λ_id L_id."""
        terms: dict[str, torch.Tensor] = {}
        if batch.target is not None and self.config.rec_weight > 0:
            terms["rec"] = self.config.rec_weight * rec_loss(
                out.poses, batch.target, self.config.rec_loss, self.config.rec_scale
            )
        real = batch.adversarial
        if bool(real.any()) and self.config.adv_weight > 0:
            scores = self.model.discriminator(out.poses[real])
            adv = (
                wgan_generator_loss(scores)
                if self.config.adversarial == "wgan-gp"
                else adv_generator_loss(scores)
            )
            terms["adv"] = self.adv_weight * adv
        if batch.modes is not None and self.config.mix_weight > 0:
            terms["mix"] = self.config.mix_weight * mix_loss(out.mode_logits, batch.modes)
        # Most strategies' loops never train P on a speaker: no L_id, and no device sync.
        rows = self.id_rows(batch) if self.config.id_weight > 0 and self.style_known else None
        if rows is not None and bool(rows.any()):
            logits = self.model.style_encoder(out.poses[rows])
            terms["id"] = self.config.id_weight * id_loss(logits, batch.speaker[rows])
        return terms

    def id_rows(self, batch: Batch) -> torch.Tensor:
        """Rows L_id covers: those of the speakers P has been trained on in this loop
        (:attr:`style_known`).

        Departure from SPEC 3, which puts L_id on every row. P learns speakers only from
        batches that hold several (:meth:`d_step`). A speaker P never learned has the output
        :meth:`StyleEncoder.add_speaker` gave it, the mean of the other speakers' outputs, and
        L_id would pull its poses towards where none of those speakers is: below the median
        pose from a multi-speaker source (docs/strategies.md, "L_id and the style encoder").
        With one source speaker every output is the same and the term was flat anyway (its
        gradient zero up to floating-point rounding). So the strategies whose batches hold one
        real speaker (finetune, minegan, mergan-ra, diffgan, cdiffgan, adapter) train without
        L_id; pretraining on several speakers, replay, mergan-jtr and joint keep it from their
        first D step on.
        """
        known = torch.tensor(sorted(self.style_known), dtype=batch.speaker.dtype)
        return torch.isin(batch.speaker, known.to(batch.speaker.device))

    # -- the loop --------------------------------------------------------------------------
    def train(self, iterations: int | None = None) -> GanLoop:
        """Run ``iterations`` iterations (default: the config's).

        If an iteration raises, every plugin's ``on_exception`` is called instead of
        ``after_training`` and the exception propagates.

        Training health: each step's loss terms and gradient norm (floats the step computes
        anyway, so no extra device synchronization) must be finite, and so must every trained
        weight at the end of the run; otherwise :class:`DivergenceError` is raised (through
        ``on_exception``), so no caller can keep a diverged model.
        """
        self.total = self.config.iterations if iterations is None else iterations
        self.model.train()
        self._call("before_training")
        try:
            for _ in range(self.total):
                self._call("before_iteration")
                batch = self.batch_fn(self)
                for plugin in self.plugins:
                    batch = plugin.transform_batch(self, batch)
                self.batch = batch
                is_d = self.coin.random() < self.config.d_prob
                losses = self.d_step(self.batch) if is_d else self.g_step(self.batch)
                self.check_losses(losses, "D" if is_d else "G")
                self.losses = losses
                if losses:
                    self.history.append({"iteration": self.iteration, "d_step": is_d, **losses})
                self._call("after_iteration")
                self.iteration += 1
            if self.total:
                self.check_weights()
        except BaseException as error:
            for plugin in self.plugins:
                plugin.on_exception(self, error)
            raise
        self._call("after_training")
        self.model.eval()
        return self


def nonfinite_parameters(tensors: Iterable[torch.Tensor], *modules: nn.Module) -> list[str]:
    """Names (from ``modules``' named parameters and buffers) of the non-finite ``tensors``.

    One device synchronization when everything is finite; unnamed tensors are reported by
    their position.
    """
    tensors = [t for t in tensors if t.is_floating_point()]
    if not tensors:
        return []
    flags = torch.stack([torch.isfinite(t).all() for t in tensors])
    if bool(flags.all()):
        return []
    names: dict[int, str] = {}
    for module in modules:
        for name, t in [*module.named_parameters(), *module.named_buffers()]:
            names.setdefault(id(t), name)
    return [names.get(id(t), f"tensor {i}") for i, t in enumerate(tensors) if not flags[i]]


def check_finite_model(model: nn.Module, what: str, *extra: nn.Module) -> None:
    """Refuse a model (and ``extra`` modules, e.g. an adapter) with a non-finite weight.

    Raises:
        DivergenceError: naming ``what`` and the first non-finite tensors.
    """
    modules = (model, *extra)
    tensors = [t for m in modules for t in (*m.parameters(), *m.buffers())]
    bad = nonfinite_parameters(tensors, *modules)
    if bad:
        shown = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
        raise DivergenceError(f"{what} holds NaN or infinite values in {shown}")


def progress_plugins(progress: bool | str) -> list[LoopPlugin]:
    """The plugins a ``progress=`` convenience argument stands for: a bar, or none.

    ``True`` shows a bar labelled "training", a string labels it, a false value shows none.
    The bar (:class:`personalize.progress.ProgressBar`, which imports rich) is only loaded
    when asked for.
    """
    if not progress:
        return []
    from personalize.progress import ProgressBar

    return [ProgressBar(progress if isinstance(progress, str) else "training")]


class WeightAverage(LoopPlugin):
    """Polyak averaging: the trained weights end as an exponential moving average of their
    values after every G step, ``avg ← decay · avg + (1 − decay) · w``.

    The average starts at the weights the loop starts from and is copied into the trained
    parameters after the last iteration (the optimizer's own state is not touched, so a later
    :meth:`GanLoop.train` call continues from the averaged weights). Averaging the iterates
    of a noisy adversarial run is a standard way to get a generator that sits in the middle
    of where training wandered rather than wherever its last step left it.

    Args:
        decay: weight of the running average per G step, in [0, 1); the average spans about
            ``1 / (1 - decay)`` G steps.
    """

    def __init__(self, decay: float):
        if not 0.0 <= decay < 1.0:
            raise ConfigError(f"weight-average decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.average: list[torch.Tensor] = []

    def before_training(self, loop: GanLoop) -> None:
        self.average = [p.detach().clone() for p in loop.g_params]

    @torch.no_grad()
    def after_g_step(self, loop: GanLoop) -> None:
        for avg, p in zip(self.average, loop.g_params, strict=True):
            avg.lerp_(p.detach(), 1.0 - self.decay)

    @torch.no_grad()
    def after_training(self, loop: GanLoop) -> None:
        for p, avg in zip(loop.g_params, self.average, strict=True):
            p.copy_(avg)
        self.average = []


class DecayToStart(LoopPlugin):
    """Decoupled weight decay towards the weights the run starts from (L2-SP).

    After every G step each trained parameter moves back towards where the run began,
    ``w ← w − lr · rate · (w − w₀)``, with ``lr`` the generator optimizer's current step size:
    AdamW's decoupled decay (Loshchilov & Hutter 2019), anchored at the starting point
    instead of at zero (Li et al. 2018, "L2-SP"), and applied after the Adam step instead of
    before it. For an adapter, whose deltas start at zero (its LoRA ``A`` factors at their
    random initialization), it pulls the adapted generator back towards the source; for a
    strategy that fine-tunes the shared weights, towards the model before the new speaker.
    Issue 11 found every learn memorizing its 2 minutes; this is the classical regularizer of
    fine-tuning from little data. Under Adam, whose steps are about ``lr`` per coordinate
    whatever the gradient's scale, the decay bounds each weight's distance from its start to
    about ``1 / rate``.

    Args:
        rate: decay per unit of step size, ≥ 0 (0 leaves the loop unchanged).
    """

    def __init__(self, rate: float):
        if not (math.isfinite(rate) and rate >= 0.0):
            raise ConfigError(f"decay rate must be finite and >= 0, got {rate}")
        self.rate = rate
        self.params: list[torch.Tensor] = []
        self.start: list[torch.Tensor] = []

    def decayed(self, loop: GanLoop) -> list[torch.Tensor]:
        """The parameters to decay: every trained generator parameter (a subclass may narrow)."""
        return list(loop.g_params)

    def before_training(self, loop: GanLoop) -> None:
        self.params = self.decayed(loop)
        self.start = [p.detach().clone() for p in self.params]

    @torch.no_grad()
    def after_g_step(self, loop: GanLoop) -> None:
        lr = loop.g_opt.param_groups[0]["lr"]
        for p, w0 in zip(self.params, self.start, strict=True):
            p.sub_(p - w0, alpha=lr * self.rate)

    def after_training(self, loop: GanLoop) -> None:
        self.params, self.start = [], []

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        self.params, self.start = [], []


# ---------------------------------------------------------------------------------------------
# Sampling several speakers' banks in one batch.


def uniform_mix(banks: Sequence[WindowBank], batch_size: int) -> Callable[[GanLoop], Batch]:
    """A batch function drawing windows uniformly from the union of ``banks``.

    Raises:
        DataError: when the banks hold no window.
    """
    mix = SizeWeightedMix(banks)
    return lambda loop: mix.sample(batch_size, loop.sampler)


# ---------------------------------------------------------------------------------------------
# Pretraining.


@dataclass
class PretrainResult:
    """What :func:`pretrain` returns."""

    model: GestureModel
    stats: PoseStats
    speakers: list[str]
    """Style-table rows in order: row i belongs to speakers[i]."""
    iterations: int
    seconds: float
    validation: dict[str, float] = field(default_factory=dict)
    baseline: dict[str, float] = field(default_factory=dict)
    """Scores of the mean-pose baseline on the same validation data."""
    history: list[dict[str, float]] = field(default_factory=list)


def _as_list(train: Experience | Sequence[Experience]) -> list[Experience]:
    items = [train] if isinstance(train, Experience) else list(train)
    if not items:
        raise DataError("pretraining needs at least one experience")
    return items


def audio_statistics(experiences: Sequence[Experience]) -> tuple[np.ndarray, np.ndarray]:
    """Per-mel-band mean and std of the audio features (the encoder's input normalization)."""
    feats = np.concatenate([c.audio for e in experiences for c in e.clips])
    return feats.mean(0), np.maximum(feats.std(0), 1e-3)


PRETRAIN_ITERATIONS: dict[str, int] = {"cpu": 1000, "paper": 4000}
"""Default pretraining schedule per preset.

Measured on the default synthetic source speaker (20 min, ``docs/performance.md``): the ``cpu``
model's held-out PCK peaks near 1000 iterations (0.669) and then falls as it memorizes the
training clips (train PCK 0.84 at 1000, 0.93 at 2000; held-out 0.633 at 2000, 0.61 at 3000).
"""

PRETRAIN_ADV_WEIGHT = 0.1
"""Default weight of L_adv in pretraining. Departure from SPEC 3 (weight 1): with weight 1 the
source model's held-out PCK stayed at the mean-pose baseline (0.598 vs 0.593 at 1000
iterations, 0.585 at 3000), with 0.1 it reaches 0.647; FID is similar (14.6 vs 14.0)."""


class _PretrainSeed(Settings):
    """Pretraining's seed also seeds scikit-learn's k-means, which takes 0..2**32 - 1."""

    seed: Seed = 0


def pretrain_config(
    *,
    preset: str = "cpu",
    iterations: int | None = None,
    batch_size: int = 32,
    lr: float = 5e-4,
    seed: int = 0,
    adv_weight: float = PRETRAIN_ADV_WEIGHT,
    mixture: str = "labels",
    min_iterations: int = 0,
) -> LoopConfig:
    """The loop settings of :func:`pretrain`, validated before any data is touched.

    ``iterations=None`` takes the preset's schedule (:data:`PRETRAIN_ITERATIONS`); the seed
    must lie in 0..:data:`MAX_SEED`; ``min_iterations=1`` refuses a run of no iterations (what
    :meth:`personalize.Agent.pretrain` asks: an agent of an untrained model is no agent).

    Raises:
        ConfigError: naming each bad setting.
    """
    preset_config(preset)  # an unknown preset name is refused here, before any data
    if iterations is None:
        iterations = PRETRAIN_ITERATIONS.get(preset, 4000)
    raw = dict(iterations=iterations, batch_size=batch_size, lr=lr, seed=seed,
               adv_weight=adv_weight, mixture=mixture)  # fmt: skip
    try:
        _PretrainSeed(seed=seed)
        config = LoopConfig(**raw)
    except ValidationError as error:
        raise settings_error(error, "pretraining", raw) from None
    if config.iterations < min_iterations:
        raise ConfigError(
            f"invalid settings for pretraining: iterations={iterations!r}: must be at least "
            f"{min_iterations}"
        )
    return config


def pretrain(
    train: Experience | Sequence[Experience],
    *,
    preset: str = "cpu",
    iterations: int | None = None,
    batch_size: int = 32,
    lr: float = 5e-4,
    seed: int = 0,
    validation: Experience | Sequence[Experience] | None = None,
    device: str | torch.device | None = None,
    progress: bool | str = False,
    dist: Distributed | None = None,
    adv_weight: float = PRETRAIN_ADV_WEIGHT,
    mixture: Literal["labels", "predicted"] = "labels",
    plugins: Sequence[LoopPlugin] = (),
    **model_overrides,
) -> PretrainResult:
    """Pretrain a source model on one or more high-resource speakers.

    Fits the pose statistics, the audio normalization and the k-means pose modes on the
    training data, then trains G, D and P with L_rec + L_adv + L_mix + λ_id L_id.

    Args:
        train: one experience per source speaker (row i of the style table is speaker i).
        preset: model size preset (``cpu`` or ``paper``).
        iterations: loop iterations (each a D or G step); default 1000 (``cpu``) or 4000;
            0 returns the initialized model (statistics, normalization and modes fitted).
        batch_size: global batch size (split across ranks under torchrun).
        lr: Adam learning rate.
        seed: seeds initialization, sampling and noise: the same seed gives the same model.
            torch's global random state is left as the caller had it.
        validation: held-out experiences (same speakers) scored at the end with PCK/L1.
        device: training device (default: CUDA when present, else CPU).
        adv_weight: weight of the adversarial term (after its ramp); see
            :data:`PRETRAIN_ADV_WEIGHT`.
        mixture: what mixes the sub-generators in training (:attr:`LoopConfig.mixture`).
        progress: show a progress bar (a string sets its label); a convenience that adds a
            :class:`personalize.progress.ProgressBar` to ``plugins``.
        dist: distributed context (default: read from the torchrun environment).
        plugins: loop plugins (logging, checkpoints) run with the training loop.
        **model_overrides: fields of :class:`ModelConfig` to override.

    Returns:
        A :class:`PretrainResult` with the trained model in eval mode.

    Raises:
        ConfigError: for a setting out of bounds (:func:`pretrain_config`), before any data
            is touched.
        DivergenceError: when training stops being finite; no model is returned.
    """
    from personalize.evaluation import evaluate_model, mean_pose_scores

    loop_config = pretrain_config(
        preset=preset, iterations=iterations, batch_size=batch_size, lr=lr, seed=seed,
        adv_weight=adv_weight, mixture=mixture,
    )  # fmt: skip
    iterations = loop_config.iterations
    experiences = _as_list(train)
    names = [e.speaker for e in experiences]
    if len(set(names)) != len(names):
        raise DataError(f"pretraining experiences must be of distinct speakers, got {names}")
    dist = dist or Distributed.from_env()
    device = torch.device(device) if device else default_device()
    if dist.enabled and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    # Initialization draws from torch's global generator: seeded here, then given back to the
    # caller as it was (the same draws as a torch.manual_seed(seed) before them).
    with seeded_rng(seed, device):
        windows = [e.windows() for e in experiences]
        stats = PoseStats.fit(concat_windows(windows).poses)
        config = preset_config(preset, num_speakers=len(experiences), **model_overrides)
        if experiences[0].has_text and not config.text_dim:
            config = config.model_copy(update={"text_dim": experiences[0].text_dim})
        model = GestureModel(config)
        mean, std = audio_statistics(experiences)
        model.generator.audio_mean.copy_(torch.from_numpy(mean))
        model.generator.audio_std.copy_(torch.from_numpy(std))
        z_all = np.concatenate([stats.encode(w.poses) for w in windows])
        model.mode_centers.copy_(torch.from_numpy(fit_modes(z_all, config.num_modes, seed=seed)))
        model.to(device)
        centers = model.mode_centers.cpu().numpy()
        banks = [WindowBank(w, stats, row, centers, device=device) for row, w in enumerate(windows)]
        start = time.perf_counter()
        loop = GanLoop(
            model, loop_config, uniform_mix(banks, batch_size),
            plugins=[*plugins, *progress_plugins(progress)], dist=dist,
        )  # fmt: skip
        loop.train()
        seconds = time.perf_counter() - start
        check_finite_model(model, "the pretrained model")  # the loop checked what it trained
        result = PretrainResult(
            model=model, stats=stats, speakers=names, iterations=iterations, seconds=seconds,
            history=loop.history,
        )  # fmt: skip
        if validation is not None:
            vals = _as_list(validation)
            scores = [evaluate_model(model, stats, v, names.index(v.speaker)) for v in vals]
            result.validation = _mean_dicts(scores)
            result.baseline = _mean_dicts([mean_pose_scores(stats, v) for v in vals])
        return result


def _mean_dicts(items: list[dict[str, float]]) -> dict[str, float]:
    keys = items[0].keys()
    return {k: float(np.mean([d[k] for d in items])) for k in keys if not math.isnan(items[0][k])}
