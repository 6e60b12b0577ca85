"""``mergan-jtr`` — MeRGAN joint training with replay (SPEC 5).

MeRGAN (Wu et al., NeurIPS 2018) keeps no data of earlier tasks: the frozen previous generator
G_{j-1} replays them. For speaker j:

- **pseudo pairs**: windows of the *new* speaker's inputs X (audio, and text when present) are
  paired with random old speaker ids e (uniform over ``ctx.old_rows``, source speakers
  included), and G_{j-1}(X, e) — the frozen previous generator, generating deterministically as
  the SDK does (noise 0 plus the speaker's latent row) — gives their target poses;
- **joint training**: each batch mixes the new speaker's real windows with pseudo pairs, and the
  pseudo pairs are treated as real data by both D and G (``Batch.adversarial`` is True for
  them, so L_rec, L_adv, L_mix, L_id and the D/P steps cover them, with their old speaker ids;
  ``Batch.current`` is False: they are not the new speaker's rows). Mode labels of pseudo
  poses are assigned with the same k-means centers as real poses.
- **batch composition**: 1/j of the rows are the new speaker's with j = 1 + number of old
  speakers (``new_speaker_rows``, rule ``"share"``: ``int(batch_size / j)``, at least 1), the
  rest pseudo pairs (C-DiffGAN's 1/j rule); ``new_fraction`` overrides the share.

All generator parameters are trained (old speakers' style rows included). Nothing of old
speakers is stored. The pseudo pairs' targets are computed once per (window, old speaker) when
learning starts (:class:`PseudoPairs`; G_{j-1} is frozen, so the values are the same).
Departure: the pseudo inputs are the new speaker's own audio, as the SPEC defines (MeRGAN
samples fresh noise and class labels; here the condition is speech).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch
from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register
from pydantic import Field

from personalize.batching import (
    Batch,
    Rehearsal,
    WindowBank,
    merge_batches,
    new_speaker_rows,
    pseudo_targets,
)
from personalize.model import GestureModel
from personalize.training import GanLoop


class MerganJTRConfig(StrategyConfig):
    """Settings of ``mergan-jtr``."""

    new_fraction: float | None = Field(None, gt=0.0, le=1.0)
    """Share of each batch from the new speaker's real data (None: 1/j)."""


@torch.no_grad()
def pseudo_batch(
    previous: GestureModel,
    inputs: Batch,
    rows: torch.Tensor,
    centers: np.ndarray | None,
    chunk: int = 64,
) -> Batch:
    """Pseudo pairs: ``inputs``' audio/text with old speaker ``rows`` and G_{j-1}'s poses.

    Args:
        previous: the frozen previous model G_{j-1}.
        inputs: windows whose inputs are replayed (their targets are ignored).
        rows: ``(B,)`` old speakers' style rows.
        centers: k-means mode centers for the mode labels (None: no labels).
        chunk: rows per generator pass.

    Returns:
        A batch treated as real (``adversarial``: D and G see pseudo pairs as real data) that
        is not the new speaker's (``current`` False).
    """
    device = inputs.audio.device
    rows = rows.to(device)
    queries = replace(inputs, speaker=rows, audio_features=None)
    poses, modes = pseudo_targets(previous.generator, queries, centers, chunk)
    return Batch(
        audio=inputs.audio,
        target=poses,
        speaker=rows,
        modes=modes,
        adversarial=torch.ones(len(rows), dtype=torch.bool, device=poses.device),
        current=torch.zeros(len(rows), dtype=torch.bool, device=poses.device),
        text=inputs.text,
    )


class PseudoPairs:
    """G_{j-1}(X, e) for every new-speaker window X and old speaker row e, computed once.

    G_{j-1} is frozen and deterministic, so a pseudo pair's target depends only on (X, e):
    computing the table when learning starts gives the values a per-draw computation gives
    (to float rounding) with one forward pass per pair instead of one per draw. Draws use the
    sampler exactly as drawing inputs then :func:`random_rows` would.
    """

    def __init__(
        self,
        previous: GestureModel,
        bank: WindowBank,
        old_rows: list[int],
        centers: np.ndarray | None,
        chunk: int = 64,
    ):
        self.bank = bank
        self.table = torch.tensor(old_rows, dtype=torch.long)
        every = bank.all()
        self.pairs: list[Batch] = []
        for row in old_rows:
            rows = torch.full((len(every),), row, dtype=torch.long)
            self.pairs.append(pseudo_batch(previous, every, rows, centers, chunk))

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` pseudo pairs: random new-speaker windows, each with a random old speaker."""
        index = torch.randint(len(self.bank), (n,), generator=generator)
        which = torch.randint(len(self.table), (n,), generator=generator)
        parts = [
            self.pairs[k].select(index[which == k].to(self.pairs[k].audio.device))
            for k in range(len(self.table))
            if bool((which == k).any())
        ]
        return merge_batches(parts)


def random_rows(old_rows: list[int], n: int, generator: torch.Generator) -> torch.Tensor:
    """``n`` speaker rows drawn uniformly from ``old_rows`` (seeded)."""
    table = torch.tensor(old_rows, dtype=torch.long)
    return table[torch.randint(len(table), (n,), generator=generator)]


@register
class MerganJTR(Strategy):
    name = "mergan-jtr"
    keeps = "nothing"
    Config = MerganJTRConfig
    summary = "MeRGAN joint training with replay: G_{j-1}'s pseudo pairs for old ids as real."
    trains_old_rows = True

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        return set(ctx.old_rows)  # G_{j-1} replays every old speaker id

    def batches(self, ctx: LearningContext, bank: WindowBank) -> Callable[[GanLoop], Batch]:
        """The batch function: new-speaker real rows, then pseudo pairs of old speakers."""
        size = self.config.batch_size
        n_new = new_speaker_rows(size, 1 + len(ctx.old_rows), self.config.new_fraction)
        centers = ctx.model.mode_centers.cpu().numpy()
        pairs = PseudoPairs(ctx.previous, bank, ctx.old_rows, centers) if n_new < size else None
        return Rehearsal(bank, pairs, size, n_new)

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        loop = self.run_loop(ctx, self.batches(ctx, ctx.new_bank()))
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
