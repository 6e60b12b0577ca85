"""``adapter`` — a private low-rank adapter per speaker on a frozen shared generator.

The speaker is always known at generation time (``generate(audio, speaker=...)``), so a speaker
need not live inside shared weights at all. This strategy freezes the whole shared generator and
gives the new speaker LoRA-style deltas ΔW = (α/r)·B A on the weights of every block after the
audio encoder (``blocks``, ``rank``), per-channel shift deltas on those blocks' biases and
GroupNorm scales (``shifts``, a FiLM-style modulation), plus its own style row (issue 16).
The agent applies the requested speaker's adapter when it generates. Nothing shared changes,
so earlier speakers are bit-for-bit unaffected (zero forgetting by construction), and no old
data is kept.

Training uses the DiffGAN output-domain-shift losses of SPEC 5 (L_shift = L_adv + L_rec, plus
L_mix and L_id). Departures: L_diff (the grounding-shift term) is not used — it needs the
adapted blocks' activations outside the functional call that applies the adapter; and the
discriminator and style encoder are trained on a private copy that is thrown away afterwards,
so learning a speaker changes nothing of the agent but its registry and the new adapter (which
also makes parallel learning of many speakers give exactly the sequential result).
"""

from __future__ import annotations

import copy
import logging
import math
from typing import Literal

import torch
from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register
from pydantic import Field

from personalize.model.adapters import (
    DEFAULT_BLOCKS,
    DEFAULT_SHIFTS,
    AdaptedGenerator,
    SpeakerAdapter,
)
from personalize.training import (
    MAX_WEIGHT,
    GanLoop,
    Iterations,
    LearningRate,
    LoopPlugin,
    Weight,
    needs_raw_audio,
)

log = logging.getLogger(__name__)


class AdapterConfig(StrategyConfig):
    """Settings of ``adapter`` (defaults chosen by bench/bench_adapter.py)."""

    rank: int = Field(2, ge=1, le=256)
    """Rank r of every low-rank delta (1 to 256). 2 since issue 16 (4 before): with deltas on
    every block after the encoder, rank 2 and 4 score alike (held-out PCK 0.613 / 0.534 and
    0.617 / 0.530 on oliver / maher, seed 0, ``docs/strategies.md``) and rank 2 keeps a pack
    under 100 KB (74 KB, against 123 KB)."""
    blocks: list[str] = Field(default_factory=lambda: list(DEFAULT_BLOCKS), min_length=1)
    """Generator blocks that get low-rank deltas (at least one): by default every block after
    the audio encoder (issue 16; the decoder, output and cluster blocks before)."""
    alpha: float = Field(1.0, gt=0, le=MAX_WEIGHT, allow_inf_nan=False)
    """Scale of the deltas, ΔW = α / r · B A (finite, > 0)."""
    iterations: Iterations = 300
    lr: LearningRate = 6e-3
    """Adapters start at zero and are small: a larger step than full fine-tuning. 6e-3 since
    issue 16 (3e-3 before): at 300 iterations the adapter had not finished moving; over three
    seeds of the check corpus FID 83.2 against 97.4 and PCK 0.414 against 0.403, the synthetic
    corpus alike (``docs/strategies.md``); 1e-2 is no better."""
    id_weight: Weight = 1.0
    shifts: list[str] = Field(default_factory=lambda: list(DEFAULT_SHIFTS))
    """Generator blocks whose biases and GroupNorm scales/offsets get full shift deltas (a
    FiLM-style per-channel scale and shift of their features): by default the same blocks as
    ``blocks``; empty gives a LoRA-only adapter (every adapter before issue 16). Shifting the
    ``encoder`` is allowed but costs its cached features (about 3 times slower to learn)."""
    warm_start: bool = False
    """Start from the adapter of the known speaker that already fits the new data best (lowest
    L1 of its poses on the new speaker's training windows, the plain base counted as a
    candidate; only adapters of the same layout qualify) instead of from zero. Off by default:
    with it, what a speaker learns depends on the speakers learned before, so learning several
    in parallel no longer gives the sequential result. Measured in ``docs/strategies.md``."""
    pose_modes: Literal["source", "speaker", "aligned"] = "speaker"
    """``"speaker"`` since issue 11 (the model's table before): the speaker's frames are
    labelled with k-means modes of its own training minutes, so each sub-generator's delta
    learns one of this speaker's gesture clusters instead of a few source modes averaging
    all of them. Over the default benchmark's 3 seeds: mean final PCK 0.548 against 0.537,
    diversity ratio 0.80 against 0.70, grounding gap 0.076 against 0.061 (docs/results.md,
    "Per-speaker pose modes"). An adapter is private to its speaker, so the table, used only to
    label while the speaker is learned, never meets another speaker's frames."""
    schedule: Literal["constant", "cosine"] = "constant"
    """Learning rate over the run: constant, or cosine decay from ``lr`` to 0 (the adapter's
    generator steps only; the throw-away critics keep ``lr``)."""


def _touches_encoder(blocks: list[str]) -> bool:
    return any(b == "encoder" or b.startswith("encoder.") for b in blocks)


class CosineLR(LoopPlugin):
    """Sets the generator optimizer's step size to ``lr · (1 + cos(π · i / n)) / 2``."""

    def __init__(self, lr: float):
        self.lr = lr

    def before_iteration(self, loop: GanLoop) -> None:
        frac = loop.iteration / max(1, loop.total)
        for group in loop.g_opt.param_groups:
            group["lr"] = self.lr * 0.5 * (1.0 + math.cos(math.pi * frac))


@torch.no_grad()
def warm_start(
    adapter: SpeakerAdapter, base, bank, known: dict[str, SpeakerAdapter], windows: int = 64
) -> str | None:
    """Copy into ``adapter`` the deltas of the known adapter whose poses are nearest (L1, in
    z-units) to the new speaker's on the first ``windows`` training windows; the new adapter
    keeps its zero deltas when the plain base is nearest. Only adapters of the same blocks,
    shifted parameters, rank and alpha qualify. Returns the chosen speaker (None: the base).
    """
    batch = bank.take(torch.arange(min(windows, len(bank))))
    speaker = torch.full_like(batch.speaker, adapter.row)

    def error(candidate: SpeakerAdapter) -> float:
        poses, _ = AdaptedGenerator(base, candidate)(batch.audio, speaker, batch.text)
        return float((poses - batch.target).abs().mean())

    same = [name for name, other in sorted(known.items()) if not adapter.layout_difference(other)]
    best, best_error = None, error(adapter)
    for name in same:
        other = copy.copy(known[name])  # a view with the new speaker's row, never written
        other.row = adapter.row
        if (e := error(other)) < best_error:
            best, best_error = name, e
    if best is not None:
        adapter.load_state_dict(known[best].state_dict())  # same layout: same keys
    return best


@register
class Adapter(Strategy):
    name = "adapter"
    keeps = "nothing"
    trains_shared_weights = False
    Config = AdapterConfig
    summary = "Private low-rank adapter per speaker on a frozen shared generator: no forgetting."

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        base = ctx.model.generator
        adapter = SpeakerAdapter(
            base,
            ctx.row,
            self.config.rank,
            self.config.blocks,
            self.config.alpha,
            seed=self.config.seed,
            shifts=self.config.shifts,
        ).to(ctx.device)
        critics = copy.deepcopy(
            (ctx.model.discriminator.state_dict(), ctx.model.style_encoder.state_dict())
        )
        bank = ctx.new_bank()
        if self.config.warm_start:
            start = warm_start(adapter, base, bank, ctx.adapters)
            log.info("adapter of %s starts from %s", ctx.speaker, start or "the base (zero)")
        if not (_touches_encoder(self.config.blocks + self.config.shifts)
                or needs_raw_audio(ctx.plugins)):  # fmt: skip
            bank.cache_audio_features(base)  # the shared encoder is frozen and not adapted
        schedule = [CosineLR(self.config.lr)] if self.config.schedule == "cosine" else []
        try:
            loop = self.run_loop(
                ctx,
                lambda loop: bank.sample(self.config.batch_size, loop.sampler),
                trainable=list(adapter.parameters()),
                generator=AdaptedGenerator(base, adapter),
                plugins=schedule,
            )
        finally:
            ctx.model.discriminator.load_state_dict(critics[0])
            ctx.model.style_encoder.load_state_dict(critics[1])
        for p in adapter.parameters():
            p.requires_grad_(False)
        return StrategyOutcome(
            self.config.iterations, loop.history, dict(ctx.memory), adapter=adapter.eval()
        )
