"""``joint`` — joint training on every speaker's real data so far (SPEC 5).

The upper-bound reference, not a continual method: it keeps everything. For speaker j the
model G_{j-1} is trained on the real (audio, pose) windows of the new speaker and of every old
speaker whose memory holds real poses (speakers learned with ``joint`` or ``replay``), with all
losses (L_rec + L_adv + L_mix + λ_id L_id, D and P) on every row and all generator parameters
trained. Each batch draws its rows' speakers uniformly over the speakers in play (so every
speaker weighs the same, whatever its number of windows), then a window of that speaker
uniformly. Afterwards the new speaker's real windows (non-overlapping 64-frame windows) are
kept too, as ``SpeakerMemory(kind="real data")``.

Departures: the source speaker's data is not kept by the agent (only its pretrained weights
are), so "all data" means every *learned* speaker's data: the source speaker is represented
only by the model it starts from. Old speakers learned by strategies that keep less (nothing,
or inputs only) cannot be replayed and are left out. Joint training starts from G_{j-1}
rather than from the source model, with the same iteration budget as the other strategies.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register

from personalize.batching import Batch, SpeakerBalancedMix, WindowBank
from personalize.training import GanLoop


class JointConfig(StrategyConfig):
    """Settings of ``joint``: the shared ones only."""


def per_speaker_mix(banks: Sequence[WindowBank], batch_size: int) -> Callable[[GanLoop], Batch]:
    """A batch function giving every bank (speaker) the same chance per row."""
    mix = SpeakerBalancedMix(banks)
    return lambda loop: mix.sample(batch_size, loop.sampler)


@register
class Joint(Strategy):
    name = "joint"
    keeps = "real data"
    Config = JointConfig
    summary = "Joint training on all kept real data (upper-bound reference, not continual)."
    trains_old_rows = True

    def banks(self, ctx: LearningContext) -> list[WindowBank]:
        """The new speaker's bank, then one per old speaker whose memory holds real poses."""
        return [ctx.new_bank(), *(ctx.memory_bank(m) for m in ctx.kept("poses", "real data"))]

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        return {m.row for m in ctx.kept("poses", "real data")}

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        loop = self.run_loop(ctx, per_speaker_mix(self.banks(ctx), self.config.batch_size))
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
