"""Adversarial importance-sampled learning (AISLe, thesis ch. 3.3.1) as a loop plugin.

A generator trained on a few minutes of a speaker learns the frequent, small gestures first and
the rare, large ones late or never: L_rec is an average over windows, and the long tail is a
small part of it. AISLe gives every training window a sampling weight

    w(x) = (1 - D(G(x))) / D(G(x)),

the likelihood ratio of "generated" to "real" that the discriminator estimates for the
generator's output on that window: windows whose output D still finds fake are drawn more
often. Following the thesis's Algorithm 2, the weights are standardized and shifted to stay
around 1 (``w <- (w - mean) / std + 1``) and clipped to ``[0.1, 10]``; they start uniform and
are re-estimated every ``every`` iterations (the thesis re-estimates once per epoch).

Departure: the thesis accumulates the weights of the windows each batch happens to draw; this
plugin scores every window of the bank at once (one generator and discriminator pass, no
gradients), which is exact for the current model and costs about ``len(bank) / batch_size``
forward passes per update. D's scores are per time patch; a window's score is their mean,
clamped to ``[eps, 1 - eps]`` so the ratio stays finite. The ratio assumes D's scores estimate
a probability of being real, as the ``l1`` adversarial pair trains them to (targets 0 and 1);
it has no meaning for a Wasserstein critic, which is refused.
"""

from __future__ import annotations

import torch

from personalize.batching import WindowBank
from personalize.errors import ConfigError
from personalize.training import GanLoop, LoopPlugin


def importance_weights(
    scores: torch.Tensor, clip: tuple[float, float] = (0.1, 10.0), eps: float = 0.05
) -> torch.Tensor:
    """AISLe's sampling weights from the discriminator's scores of generated windows.

    Args:
        scores: ``(N,)`` D(G(x)) per window, an estimate of the probability of being real.
        clip: bounds of the final weights.
        eps: the scores are clamped to ``[eps, 1 - eps]`` first.

    Returns:
        ``(N,)`` float64 weights: ``(1 - d) / d``, standardized, plus 1, clipped. Equal scores
        (no spread) give all ones.
    """
    d = scores.detach().double().clamp(eps, 1 - eps)
    ratio = (1 - d) / d
    spread = ratio.std(unbiased=False) if len(ratio) > 1 else ratio.new_zeros(())
    if not bool(spread > 0):
        return torch.ones_like(ratio)
    return ((ratio - ratio.mean()) / spread + 1).clamp(*clip)


class AdversarialImportanceSampling(LoopPlugin):
    """Re-weights how often each window of ``bank`` is drawn, from D's view of G's output.

    Args:
        bank: the speaker's training windows (the bank the loop's batches draw from).
        every: iterations between two estimates of the weights.
        clip: bounds of the weights (the thesis's 0.1 and 10).
        eps: clamp of D's scores before the ratio.
        chunk: windows per forward pass while estimating.
    """

    def __init__(
        self,
        bank: WindowBank,
        every: int = 50,
        clip: tuple[float, float] = (0.1, 10.0),
        eps: float = 0.05,
        chunk: int = 64,
    ):
        if every < 1:
            raise ConfigError(f"importance sampling needs every >= 1, got {every}")
        self.bank, self.every, self.clip, self.eps, self.chunk = bank, every, clip, eps, chunk
        self.estimates = 0

    def before_training(self, loop: GanLoop) -> None:
        if loop.config.adversarial != "l1":
            raise ConfigError(
                "adversarial importance sampling needs the l1 adversarial pair (D's scores as "
                f"probabilities of being real); this loop uses {loop.config.adversarial!r}"
            )
        self.bank.weights = None  # uniform until the first estimate

    def after_iteration(self, loop: GanLoop) -> None:
        if (loop.iteration + 1) % self.every == 0:
            self.bank.weights = self.estimate(loop)
            self.estimates += 1

    def after_training(self, loop: GanLoop) -> None:
        self.bank.weights = None

    def on_exception(self, loop: GanLoop, error: BaseException) -> None:
        self.bank.weights = None

    @torch.no_grad()
    def estimate(self, loop: GanLoop) -> torch.Tensor:
        """The weights of every window of the bank for the generator as it is now."""
        scores = []
        for start in range(0, len(self.bank), self.chunk):
            index = torch.arange(start, min(start + self.chunk, len(self.bank)))
            fake = loop.generate(self.bank.take(index), None).poses
            scores.append(loop.model.discriminator(fake).mean(dim=1))
        return importance_weights(torch.cat(scores), self.clip, self.eps).to(self.bank.audio.device)
