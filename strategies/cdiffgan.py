"""``cdiffgan`` — DiffGAN + reminiscences + crossmodal alignment (SPEC 5, thesis ch. 6).

C-DiffGAN learns speaker j after speakers 1..j-1 without keeping any of their poses:

- Reminiscences: the agent keeps the *input* windows (audio, and text if any) of every old
  speaker's experience — never poses. Each batch of 32 takes 32 // j windows of the new speaker
  and fills the rest with old speakers' input windows, whose targets are pseudo poses
  G_{j-1}(X_old, e) of the frozen previous generator.
- L_ccf = ‖G_j(X_old, e) − G_{j-1}(X_old, e)‖₁ on those windows (crossmodal alignment).
- D and L_adv see only the new speaker's real samples (the only ``Batch.adversarial`` rows);
  L_rec covers all samples, L_ccf the remembered ones (the rows that are not
  ``Batch.current``), L_diff the new speaker's (``Batch.current``).
- Total: L_gen (L_rec + L_adv + L_mix + L_id) + L_diffgan (L_diff + L_shift) + L_ccf.

Notes on the implementation:
- j counts the speakers with reminiscences plus the new one; old speakers learned by a
  strategy that kept no inputs (and source speakers, unless the agent was pretrained with
  ``keep_inputs_minutes``) have no reminiscences and are not rehearsed.
- Pseudo poses come from G_{j-1} with zero noise, its deterministic output — the poses users
  get from it. With the L1 reconstruction loss, L_rec on a remembered row equals L_ccf, so the
  two terms (both in the definition) give remembered rows twice the weight of L_ccf alone.
- The new speaker's share is ``batch_size // j`` (``new_speaker_rows(..., rule="floor")``),
  with no minimum of one row: with more speakers in play than rows, batches hold no
  new-speaker row. Old speakers' windows are drawn uniformly from all remembered windows
  (``SizeWeightedMix``).
- Pseudo poses are computed once per remembered window when learning starts (G_{j-1} is frozen
  and deterministic, so they are the values a per-draw computation gives), and the frozen audio
  encoder's features of every window are computed once too. Neither changes what is learned;
  both remove per-step forward passes (``docs/performance.md``).
- ``cross_reminiscences`` (0 by default, which is the definition) is an addition, not part of
  C-DiffGAN: that share of the remembered rows pairs an old speaker's style row with another
  speaker's inputs (the new speaker's windows, or another old speaker's remembered ones),
  targeted by G_{j-1} in the same way, as Learning without Forgetting distils the old model on
  new inputs. It anchors each old speaker on more speech than its own 2 minutes (issue 11:
  an old speaker's motion shrinks on held-out speech while its PCK holds). Measured, it does not
  keep that motion (docs/results.md, "Where cdiffgan's speakers lose their motion").
"""

from __future__ import annotations

import torch
from personalize.strategies.base import LearningContext, StrategyOutcome
from personalize.strategies.diffgan import DiffGAN, DiffGANConfig
from personalize.strategies.registry import register
from pydantic import Field

from personalize.batching import (
    Batch,
    Rehearsal,
    SizeWeightedMix,
    WindowBank,
    merge_batches,
    new_speaker_rows,
    pseudo_targets,
)
from personalize.training import GanLoop, GeneratorOutput, LoopPlugin, Weight


class CDiffGANConfig(DiffGANConfig):
    """Settings of ``cdiffgan``: DiffGAN's, plus the alignment weight."""

    ccf_weight: Weight = 1.0
    """Weight of L_ccf."""
    cross_reminiscences: float = Field(0.0, ge=0.0, le=1.0, allow_inf_nan=False)
    """Share of the remembered rows that pair an old speaker with another speaker's inputs
    (an addition to C-DiffGAN; 0 keeps the definition). Needs two speakers' inputs in play."""


def ccf_loss(current: torch.Tensor, previous: torch.Tensor) -> torch.Tensor:
    """L_ccf = ‖G_j(X_old, e) − G_{j-1}(X_old, e)‖₁ (mean over elements)."""
    return (current - previous).abs().mean()


class CrossmodalAlignment(LoopPlugin):
    """Adds L_ccf on the remembered rows of each G step: every row not of the current speaker.

    Those rows' targets are G_{j-1}'s pseudo poses (:class:`Reminiscences`), so the term is
    ‖G_j(X_old, e) − G_{j-1}(X_old, e)‖₁.
    """

    def __init__(self, weight: float):
        self.weight = weight

    def g_losses(
        self, loop: GanLoop, batch: Batch, output: GeneratorOutput
    ) -> dict[str, torch.Tensor]:
        old = ~batch.current
        if not bool(old.any()) or self.weight == 0:
            return {}
        return {"ccf": self.weight * ccf_loss(output.poses[old], batch.target[old])}


class Reminiscences:
    """Old speakers' input windows, relabelled once by the frozen previous generator.

    G_{j-1} is frozen and generates deterministically, so each remembered window's pseudo
    target is computed once when learning starts rather than every time it is drawn (the same
    values to float rounding). The targets live only for this learning run; the agent keeps
    the inputs alone.

    With ``cross > 0`` that share of every draw comes from crossed pairs instead: each old
    speaker's style row with the inputs of every other speaker in play (the new speaker and
    the other remembered speakers), targeted by G_{j-1} in the same way.
    """

    def __init__(self, ctx: LearningContext, chunk: int = 64, cross: float = 0.0):
        self.previous = ctx.previous
        self.cross = cross
        centers = ctx.model.mode_centers.cpu().numpy()
        inputs = [(m.row, m.windows()) for m in ctx.kept("audio")]

        def bank(windows, row: int) -> WindowBank:
            return WindowBank(windows, ctx.stats, row, keep_poses=False, adversarial=False,
                              current=False, device=ctx.device)  # fmt: skip

        self.banks = [bank(windows, row) for row, windows in inputs]
        self.cross_banks: list[WindowBank] = []
        if cross > 0 and inputs:
            pool = [*inputs, (ctx.row, ctx.experience.windows())]
            self.cross_banks = [
                bank(windows, row) for row, _ in inputs for owner, windows in pool if owner != row
            ]
        for each in self.all_banks:
            each.set_targets(*pseudo_targets(self.previous.generator, each.all(), centers, chunk))
        self.mix = SizeWeightedMix(self.banks) if self.banks else None
        self.cross_mix = SizeWeightedMix(self.cross_banks) if self.cross_banks else None

    @property
    def all_banks(self) -> list[WindowBank]:
        """The own-input banks, then the crossed ones."""
        return [*self.banks, *self.cross_banks]

    def __len__(self) -> int:
        return len(self.banks)

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` remembered windows with their pseudo targets G_{j-1}(X, e): ``round(n ·
        cross)`` crossed pairs after the speakers' own inputs."""
        n_cross = round(n * self.cross) if self.cross_mix is not None else 0
        parts = []
        if n - n_cross:
            parts.append(self.mix.sample(n - n_cross, generator))
        if n_cross:
            parts.append(self.cross_mix.sample(n_cross, generator))
        return merge_batches(parts)


@register
class CDiffGAN(DiffGAN):
    name = "cdiffgan"
    keeps = "inputs"
    trains_old_rows = True  # remembered rows carry old speaker ids and the style table trains
    Config = CDiffGANConfig
    summary = "DiffGAN + reminiscences of old speakers' inputs + crossmodal alignment."

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        return {m.row for m in ctx.kept("audio")}  # the reminiscences' speakers

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        bank = ctx.new_bank()
        memories = Reminiscences(ctx, cross=self.config.cross_reminiscences)
        self.cache_encoder_features(ctx, bank, *memories.all_banks)  # frozen by default
        batch_size = self.config.batch_size
        n_new = new_speaker_rows(batch_size, len(memories) + 1, rule="floor")
        draw = Rehearsal(bank, memories if len(memories) else None, batch_size, n_new)
        plugins = [*self.plugins(ctx), CrossmodalAlignment(self.config.ccf_weight)]
        loop = self.run_loop(ctx, draw, plugins=plugins)
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
