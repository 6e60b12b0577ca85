"""``mergan-ra`` — MeRGAN replay alignment (SPEC 5).

MeRGAN's second variant (Wu et al., NeurIPS 2018) keeps no data: it aligns the new generator
with the frozen previous one on old conditions. For speaker j, on every G step:

    L_RA = ‖G_j(X, e) − G_{j-1}(X, e)‖²   (mean squared error)

with X the current batch's inputs (the new speaker's audio, and text when present), e random
old speaker ids (uniform over ``ctx.old_rows``, source speakers included) and the same training
noise fed to both generators. ``ra_weight`` × L_RA is added to the new speaker's losses
(L_rec + L_adv + L_mix + λ_id L_id) as a loop plugin's ``g_losses`` term. D and P see only the
new speaker's real data. All generator parameters are trained; old speakers' style rows get
gradients through L_RA, so they may change.

Departure: none; the conditions X are the new speaker's speech as the SPEC defines (MeRGAN
samples noise and class labels).
"""

from __future__ import annotations

import torch
from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.mergan_jtr import random_rows
from personalize.strategies.registry import register
from torch.nn import functional as F

from personalize.batching import Batch
from personalize.model import Generator
from personalize.training import GanLoop, GeneratorOutput, LoopPlugin, Weight


class MerganRAConfig(StrategyConfig):
    """Settings of ``mergan-ra``."""

    ra_weight: Weight = 1.0
    """Weight of L_RA."""


def replay_alignment_loss(
    current: Generator,
    previous: Generator,
    audio: torch.Tensor,
    speaker: torch.Tensor,
    text: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    frames: int | None = None,
) -> torch.Tensor:
    """L_RA = mean((G_j(X, e) − G_{j-1}(X, e))²), gradients only into ``current``.

    Args:
        current: G_j (being trained).
        previous: G_{j-1} (frozen).
        audio: ``(B, T_a, 64)`` inputs X.
        speaker: ``(B,)`` old speaker rows e.
        text: optional ``(B, T, D)`` text features.
        noise: optional ``(B, noise_dim)`` noise, fed to both generators.
        frames: pose frames the inputs cover (None: the model's window).
    """
    with torch.no_grad():
        target = previous(audio, speaker, text, noise, frames)[0]
    return F.mse_loss(current(audio, speaker, text, noise, frames)[0], target)


class ReplayAlignment(LoopPlugin):
    """Adds ``weight`` × L_RA on the batch's inputs with random old speaker ids."""

    def __init__(self, previous: Generator, old_rows: list[int], weight: float = 1.0):
        self.previous, self.old_rows, self.weight = previous, list(old_rows), weight

    def g_losses(
        self, loop: GanLoop, batch: Batch, output: GeneratorOutput
    ) -> dict[str, torch.Tensor]:
        if not self.old_rows or self.weight <= 0:
            return {}
        rows = random_rows(self.old_rows, len(batch), loop.sampler).to(batch.audio.device)
        loss = replay_alignment_loss(
            loop.generator, self.previous, batch.audio, rows, batch.text, output.noise,
            batch.frames,
        )  # fmt: skip
        return {"ra": self.weight * loss}


@register
class MerganRA(Strategy):
    name = "mergan-ra"
    keeps = "nothing"
    Config = MerganRAConfig
    summary = "MeRGAN replay alignment: keep G_j close to G_{j-1} on old speaker ids."
    trains_old_rows = True

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        return set(ctx.old_rows)  # G_{j-1} replays every old speaker id

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        bank = ctx.new_bank()
        plugin = ReplayAlignment(ctx.previous.generator, ctx.old_rows, self.config.ra_weight)
        loop = self.run_loop(
            ctx, lambda loop: bank.sample(self.config.batch_size, loop.sampler), plugins=[plugin]
        )
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
