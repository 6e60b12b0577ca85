"""``diffgan`` — low-resource adaptation by grounding shift and output domain shift (SPEC 5).

DiffGAN (thesis ch. 5) adapts a pretrained generator to a new speaker from about two minutes of
data by finding *where* the crossmodal grounding of the new speaker differs and updating only
what is needed there. Per G step, for the adapted block l (default ``decoder.3``):

1. with the weights frozen, take the activation z_l of the target input and optimize a copy z*
   (``shift_steps`` SGD steps, learning rate ``shift_lr``) so that G^{l+1:L}(z*) matches the
   target poses Y in L1: z* is where the activation would have to be for this speaker;
2. grounding-shift mask: per time step the channel mean of |z_l − z*|, keeping the top ``k``
   of the 64 time steps;
3. L_diff = mean(mask ⊙ (z* − ẑ_l)²), with ẑ_l recomputed with gradients by block l from its
   detached input;
4. L_shift = L_adv + L_rec on the target data, plus L_mix and L_id (weight 1).

Trainable by default: the decoder, output layer, cluster classifier, style embeddings (and the
style encoder, trained on real poses in D steps); the audio encoder and the U-Net stay frozen.
New speaker only: it forgets old speakers — that is the point of the baseline.

Departure from the definition: the optimization of z* uses plain gradient descent on the
per-frame L1 (summed over pose dimensions, averaged over frames) so that one learning rate
works for both presets; the mask and L_diff are computed on the new speaker's rows only
(``Batch.current``), which matters for C-DiffGAN, whose batches also hold remembered inputs.
"""

from __future__ import annotations

import torch
from personalize.strategies.base import LearningContext, Strategy, StrategyConfig, StrategyOutcome
from personalize.strategies.registry import register
from pydantic import Field

from personalize.batching import Batch
from personalize.model import GestureModel
from personalize.training import GanLoop, GeneratorOutput, LearningRate, LoopPlugin, Weight

DEFAULT_TRAINABLE = ["decoder", "output", "cluster", "style"]


class DiffGANConfig(StrategyConfig):
    """Settings of ``diffgan`` (and the DiffGAN part of ``cdiffgan``)."""

    adapted_block: str = Field("decoder.3", pattern=r"^decoder\.\d{1,3}$")
    """Block l whose activation is shifted ("layer 5" in the paper's ablation numbering); a
    ``decoder.K`` block."""
    k: int = Field(10, ge=1, le=64)
    """Time steps kept by the grounding-shift mask (1 to 64, the window's length)."""
    shift_steps: int = Field(100, ge=1, le=10_000)
    """SGD steps of the z* optimization per G step (1 to 10 000)."""
    shift_lr: LearningRate = 1.0
    """Step size of the z* optimization (finite, > 0)."""
    diff_weight: Weight = 1.0
    trainable: list[str] = Field(default_factory=lambda: list(DEFAULT_TRAINABLE), min_length=1)
    """Generator blocks trained (at least one; the style encoder is always trained on real
    poses)."""
    id_weight: Weight = 1.0


def block_index(model: GestureModel, name: str) -> int:
    """Index of a ``decoder.K`` block (the only blocks DiffGAN can shift)."""
    model.generator.block(name)  # raises a clear error for unknown names
    prefix, _, idx = name.partition(".")
    if prefix != "decoder" or not idx.isdigit():
        raise ValueError(f"adapted_block must be a decoder block like 'decoder.3', got {name!r}")
    return int(idx)


def trainable_parameters(model: GestureModel, blocks: list[str]) -> list[torch.nn.Parameter]:
    """Parameters of the named generator blocks (deduplicated, in model order)."""
    chosen = {id(p) for name in blocks for p in model.generator.block(name).parameters()}
    return [p for p in model.generator.trainable_parameters() if id(p) in chosen]


def optimize_shift(
    model: GestureModel,
    z_l: torch.Tensor,
    mode_logits: torch.Tensor,
    target: torch.Tensor,
    block: int,
    steps: int,
    lr: float,
) -> torch.Tensor:
    """Step 1: z* minimizing ‖G^{l+1:L}(z*) − Y‖₁ with the weights frozen."""
    gen = model.generator
    logits = mode_logits.detach()
    frames = target.shape[0] * target.shape[1]
    if block + 1 == len(gen.decoder):  # the default, decoder.3: only the output head follows
        return _shift_through_head(gen, z_l.detach(), logits, target, steps, lr, frames)
    z_star = z_l.detach().clone().requires_grad_(True)
    for _ in range(steps):
        out = gen.head(gen.run_decoder(z_star, block + 1), logits)
        loss = (out - target).abs().sum() / frames
        (grad,) = torch.autograd.grad(loss, z_star)
        with torch.no_grad():
            z_star -= lr * grad
    return z_star.detach()


@torch.no_grad()
def _shift_through_head(gen, z_l, logits, target, steps, lr, frames) -> torch.Tensor:
    """``optimize_shift`` when G^{l+1:L} is only the output layer and the mode mixing.

    That map is affine in z: Σ_m p_m (W_m z_m + b_m) = W (p ⊙ z) + Σ_m p_m b_m, with W the M
    sub-generators' output weights side by side and p ⊙ z each mode's channels scaled by its
    mixture weight (``Generator.mixture_weights``: H's softmax, or its one-hot argmax for a
    ``hard`` mixture). The L1 gradient is then p ⊙ Wᵀ sign(out − Y) / frames. These are the same
    steps as autograd through ``head`` (tested to float rounding), on (B, P, T) tensors instead
    of (B, M, P, T) ones: several times faster on CPU, where these 100 steps per G step are
    most of DiffGAN's cost.
    """
    m, pose = gen.config.num_modes, gen.config.pose_dim
    b, channels, t = z_l.shape
    per_mode = channels // m
    # (M·P, C, 1) grouped weights → W of shape (P, M·C): block m holds W_m.
    w = gen.output.weight.view(m, pose, per_mode).permute(1, 0, 2).reshape(pose, channels)
    probs = gen.mixture_weights(logits)  # (B, M, T)
    p = probs.repeat_interleave(per_mode, dim=1)  # (B, M·C, T): each mode's channels
    bias = torch.einsum("mp,bmt->bpt", gen.output.bias.view(m, pose), probs)
    y_true = target.transpose(1, 2)  # (B, P, T)
    w_t = w.t().contiguous()
    z_star = z_l.clone()
    for _ in range(steps):
        out = torch.matmul(w, p * z_star) + bias
        z_star -= (lr / frames) * p * torch.matmul(w_t, torch.sign(out - y_true))
    return z_star


def shift_mask(z_l: torch.Tensor, z_star: torch.Tensor, k: int) -> torch.Tensor:
    """Step 2: ``(B, 1, T)`` mask keeping the ``k`` time steps where |z_l − z*| is largest."""
    score = (z_l.detach() - z_star).abs().mean(dim=1)  # (B, T)
    k = min(k, score.shape[-1])
    top = score.topk(k, dim=-1).indices
    mask = torch.zeros_like(score).scatter_(-1, top, 1.0)
    return mask[:, None, :]


def diff_loss(z_star: torch.Tensor, z_hat: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Step 3: L_diff = mean(mask ⊙ (z* − ẑ_l)²)."""
    return (mask * (z_star - z_hat) ** 2).mean()


class GroundingShift(LoopPlugin):
    """Adds L_diff to every G step, on the rows of the speaker being learned.

    Those are the ``Batch.current`` rows: never replayed or remembered rows of old speakers,
    whatever the discriminator is shown.
    """

    def __init__(self, config: DiffGANConfig, block: int):
        self.config = config
        self.block = block
        self.last_mask: torch.Tensor | None = None
        """The mask of the last G step (for inspection and tests)."""

    def g_losses(
        self, loop: GanLoop, batch: Batch, output: GeneratorOutput
    ) -> dict[str, torch.Tensor]:
        rows = batch.current
        if not bool(rows.any()) or batch.target is None:
            return {}
        gen = loop.model.generator
        z_in = output.activations[self.block][rows].detach()
        z_l = output.activations[self.block + 1][rows]
        logits = output.mode_logits[rows]
        with torch.enable_grad():
            z_star = optimize_shift(
                loop.model, z_l, logits, batch.target[rows], self.block,
                self.config.shift_steps, self.config.shift_lr,
            )  # fmt: skip
        mask = shift_mask(z_l, z_star, self.config.k)
        self.last_mask = mask
        z_hat = gen.decoder[self.block](z_in)
        return {"diff": self.config.diff_weight * diff_loss(z_star, z_hat, mask)}


@register
class DiffGAN(Strategy):
    name = "diffgan"
    keeps = "nothing"
    Config = DiffGANConfig
    summary = "Grounding shift at one decoder block + output domain shift, new speaker only."

    def plugins(self, ctx: LearningContext) -> list[LoopPlugin]:
        """The DiffGAN loop plugins (L_diff); L_shift is the loop's standard terms."""
        return [GroundingShift(self.config, block_index(ctx.model, self.config.adapted_block))]

    def trainable(self, model: GestureModel) -> list[torch.nn.Parameter]:
        return trainable_parameters(model, self.config.trainable)

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        bank = ctx.new_bank()
        self.cache_encoder_features(ctx, bank)  # the encoder is frozen by default
        loop = self.run_loop(
            ctx,
            lambda loop: bank.sample(self.config.batch_size, loop.sampler),
            plugins=self.plugins(ctx),
        )
        return StrategyOutcome(self.config.iterations, loop.history, self.new_memory(ctx))
