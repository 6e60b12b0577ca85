"""``minegan`` — MineGAN: mine the source generator's latent space, then adapt it (SPEC 5).

MineGAN (Wang et al., CVPR 2020) transfers a pretrained GAN to a small target domain by first
*mining* the region of its latent space whose outputs look like the target, then fine-tuning:

- a **miner** M (Linear → ReLU → Linear) maps the generator's per-window noise input z
  (``ModelConfig.noise_dim``, 16 in the ``cpu`` preset, 100 in ``paper``) to z' = M(z); the
  miner is applied to the noise of every D and G step through the loop's
  :meth:`~personalize.training.LoopPlugin.transform_noise` hook;
- **stage 1** (the first half of the iterations): the generator is frozen; the miner and the
  discriminator are trained adversarially;
- **stage 2** (the second half): the miner and the generator *except its input encoders* are
  trained (with D still trained). The input encoders are the audio ``encoder`` and the text
  projection ``text_proj``; everything after them — ``fuse`` (where style and noise join the
  speech features), ``unet``, ``style``, ``cluster``, ``decoder`` and ``output`` — is trained;
- the adversarial loss is WGAN-GP (λ_GP = 10, ``LoopConfig.adversarial="wgan-gp"``) and there is
  no L1: L_rec is off. L_mix is off too by default (``mix_weight=0``), since it is also a paired
  per-frame target; L_id (style consistency, unpaired) stays. Nothing of old speakers is kept.

Departures from the definition:

- MineGAN samples z at inference. The SDK generates deterministically (noise = 0 plus the
  speaker's ``latent`` row), so after training the new speaker's row of
  ``generator.latent`` is set to M(0): the miner's image of the prior's mean. Training sees
  M(z) + latent[row] with latent[row] = 0, inference sees 0 + M(0).
- The two stages are two runs of the shared loop (stage 2 starts fresh Adam moments and
  reseeds its batch sampler with ``seed + 1``), rather than one loop that changes its
  trainable set.
"""

from __future__ import annotations

import torch
from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register
from pydantic import Field
from torch import nn

from personalize.batching import WindowBank
from personalize.errors import ConfigError
from personalize.model import GestureModel
from personalize.training import GanLoop, LoopPlugin, Weight, seeded_rng

INPUT_ENCODERS = ("encoder.", "text_proj.")
"""Parameter-name prefixes of the generator's input encoders (frozen in both stages)."""


class MineGANConfig(StrategyConfig):
    """Settings of ``minegan``."""

    miner_hidden: int = Field(64, ge=1, le=4096)
    """Width of the miner's hidden layer (1 to 4096)."""
    mining_fraction: float = Field(0.5, gt=0.0, lt=1.0)
    """Fraction of the iterations spent in stage 1 (generator frozen)."""
    gp_weight: Weight = 10.0
    """λ_GP of the WGAN-GP gradient penalty."""
    mix_weight: Weight = 0.0
    """L_mix is a paired per-frame term; MineGAN has no paired loss, so it is off by default."""
    adv_weight: Weight = 1.0
    """The adversarial term is MineGAN's only training signal (no L1), so it keeps weight 1."""


class Miner(nn.Module):
    """The miner M: z → z' (Linear → ReLU → Linear), same size in and out."""

    def __init__(self, noise_dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(noise_dim, hidden), nn.ReLU(), nn.Linear(hidden, noise_dim)
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class MinerPlugin(LoopPlugin):
    """Applies the miner to the loop's training noise (D and G steps)."""

    def __init__(self, miner: Miner):
        self.miner = miner

    def transform_noise(self, loop: GanLoop, noise: torch.Tensor) -> torch.Tensor:
        return self.miner(noise)


def adapted_parameters(model: GestureModel) -> list[nn.Parameter]:
    """Stage-2 generator parameters: everything trainable but the input encoders."""
    return [
        p
        for name, p in model.generator.named_parameters()
        if not name.startswith(("latent.", *INPUT_ENCODERS))
    ]


@register
class MineGAN(Strategy):
    name = "minegan"
    keeps = "nothing"
    Config = MineGANConfig
    summary = "Mine the noise space with a miner network, then adapt G (WGAN-GP, no L1)."
    trains_old_rows = False

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        noise_dim = ctx.model.generator.config.noise_dim
        if not noise_dim:
            raise ConfigError(
                "minegan mines the generator's noise input, but this model has noise_dim=0; "
                "use a model with a noise input (the cpu and paper presets have one)"
            )
        bank = ctx.new_bank()
        with seeded_rng(self.config.seed):  # seeded init; the caller's global RNG left alone
            miner = Miner(noise_dim, self.config.miner_hidden)
        miner = miner.to(ctx.device)
        stage1 = max(1, round(self.config.iterations * self.config.mining_fraction))
        stage2 = max(0, self.config.iterations - stage1)
        history = self.mine(ctx, miner, bank, stage1).history
        if stage2:
            loop = self.adapt(ctx, miner, bank, stage2)
            history += [{**h, "iteration": h["iteration"] + stage1} for h in loop.history]
        with torch.no_grad():
            zero = torch.zeros(1, noise_dim, device=ctx.device)
            ctx.model.generator.latent.weight[ctx.row] = miner(zero)[0]
        return StrategyOutcome(self.config.iterations, history, self.new_memory(ctx))

    def _run(self, ctx, miner, bank, iterations, trainable, seed) -> GanLoop:
        return self.run_loop(
            ctx,
            lambda loop: bank.sample(self.config.batch_size, loop.sampler),
            trainable=trainable,
            plugins=[MinerPlugin(miner)],
            iterations=iterations,
            seed=seed,
            adversarial="wgan-gp",
            gp_weight=self.config.gp_weight,
            rec_weight=0.0,
        )

    def mine(
        self, ctx: LearningContext, miner: Miner, bank: WindowBank, iterations: int
    ) -> GanLoop:
        """Stage 1: the generator frozen, the miner and D trained adversarially."""
        return self._run(ctx, miner, bank, iterations, list(miner.parameters()), self.config.seed)

    def adapt(
        self, ctx: LearningContext, miner: Miner, bank: WindowBank, iterations: int
    ) -> GanLoop:
        """Stage 2: the miner and the generator except its input encoders trained."""
        trainable = list(miner.parameters()) + adapted_parameters(ctx.model)
        return self._run(ctx, miner, bank, iterations, trainable, self.config.seed + 1)
