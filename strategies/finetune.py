"""``finetune`` — the "TGAN" baseline (SPEC 5).

All generator parameters are trained on the new speaker alone with
L_rec + L_adv + L_mix + λ_id L_id. Nothing of old speakers is kept, so it forgets them.
"""

from __future__ import annotations

from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register


class FinetuneConfig(StrategyConfig):
    """Settings of ``finetune``: the shared ones only."""


@register
class Finetune(Strategy):
    name = "finetune"
    keeps = "nothing"
    Config = FinetuneConfig
    summary = "Fine-tune the whole generator on the new speaker (TGAN baseline)."

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        bank = ctx.new_bank()
        loop = self.run_loop(ctx, lambda loop: bank.sample(self.config.batch_size, loop.sampler))
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
