"""AISLe's adversarial importance sampling (personalize.importance): weights, sampling, wiring."""

from __future__ import annotations

import pytest
import torch

from personalize.errors import ConfigError
from personalize.importance import AdversarialImportanceSampling, importance_weights


def test_weights_follow_the_likelihood_ratio_standardized_around_one():
    scores = torch.tensor([0.5, 0.2, 0.8, 0.5])
    ratio = torch.tensor([1.0, 4.0, 0.25, 1.0], dtype=torch.float64)  # (1 - d) / d by hand
    expected = ((ratio - ratio.mean()) / ratio.std(unbiased=False) + 1).clamp(0.1, 10)
    weights = importance_weights(scores)
    assert torch.allclose(weights, expected)
    # The window D finds most fake (0.2) is drawn most often, the most real one (0.8) least.
    assert int(weights.argmax()) == 1 and int(weights.argmin()) == 2
    assert float(weights.min()) == pytest.approx(0.1)  # 1 - 1.06 clipped to the lower bound


def test_weights_are_clamped_and_uniform_without_spread():
    assert torch.equal(
        importance_weights(torch.full((5,), 0.3)), torch.ones(5, dtype=torch.float64)
    )
    # Scores outside (0, 1) are clamped to [eps, 1 - eps] before the ratio: finite weights.
    weights = importance_weights(torch.tensor([-3.0, 0.0, 1.0, 7.0]), eps=0.05)
    assert torch.isfinite(weights).all()
    assert weights[0] == weights[1] and weights[2] == weights[3]
    assert float(weights.max()) <= 10 and float(weights.min()) >= 0.1


def test_bank_draws_in_proportion_to_its_weights(tiny_agent, tiny_corpus):
    from personalize.batching import WindowBank

    target = tiny_corpus.targets[0]
    bank = WindowBank(target.train.windows(), tiny_agent.stats, 0)
    n = len(bank)
    draws = lambda: bank.sample(4000, torch.Generator().manual_seed(0)).audio  # noqa: E731
    uniform = draws()
    bank.weights = torch.zeros(n, dtype=torch.float64)
    bank.weights[1] = 1.0  # every draw is window 1
    assert torch.equal(draws(), bank.audio[1].expand(4000, *bank.audio.shape[1:]))
    bank.weights = None
    assert torch.equal(draws(), uniform)  # back to the uniform stream


def test_cdiffgan_with_importance_sampling_learns_and_updates_weights(
    tiny_agent, tiny_corpus, monkeypatch
):
    target = tiny_corpus.targets[0]
    seen = []

    class Spy(AdversarialImportanceSampling):
        def estimate(self, loop):
            weights = super().estimate(loop)
            seen.append(weights)
            return weights

    from personalize.strategies import base

    monkeypatch.setattr(base, "AdversarialImportanceSampling", Spy)  # our class, observed
    tiny_agent.learn_speaker(
        target.name, target.train, strategy="cdiffgan", holdout=0, iterations=6,
        batch_size=8, importance_sampling=True, importance_every=2,
    )  # fmt: skip
    assert len(seen) == 3
    for weights in seen:
        assert weights.shape == (len(target.train.windows()),)
        assert float(weights.min()) >= 0.1 and float(weights.max()) <= 10
    assert target.name in [s.name for s in tiny_agent.speakers]


def test_importance_sampling_refuses_a_wasserstein_critic(tiny_agent, tiny_corpus):
    with pytest.raises(ConfigError, match="l1 adversarial"):
        tiny_agent.learn_speaker(
            tiny_corpus.targets[0].name, tiny_corpus.targets[0].train, strategy="minegan",
            holdout=0, iterations=2, batch_size=4, importance_sampling=True,
        )  # fmt: skip


def test_importance_every_is_bounded():
    from personalize import strategies

    with pytest.raises(ConfigError, match="importance_every"):
        strategies.make_strategy("cdiffgan", importance_every=0)
