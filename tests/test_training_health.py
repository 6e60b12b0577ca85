"""Training health: a run whose losses or weights stop being finite is stopped with a
``DivergenceError`` and nothing is committed (issue 15).

lr=1e6 diverges within a few iterations at this size (measured: finetune's losses are NaN from
its second step, cdiffgan's and adapter's from the fourth); plugins that write NaN into a
weight cover the checks that no loss would reveal (after the last step, or outside the loop).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from personalize import Agent, synthetic
from personalize.batching import WindowBank
from personalize.cli import app
from personalize.errors import DivergenceError, PersonalizeError
from personalize.training import GanLoop, LoopConfig, LoopPlugin, check_finite_model, pretrain

DIVERGE = dict(lr=1e6, holdout=0, iterations=20, batch_size=8)
"""Settings that reliably diverge on the small agent below."""


@pytest.fixture(scope="module")
def corpus():
    return synthetic.make_corpus(seed=0, source_minutes=1.0, target_minutes=1.0, test_minutes=0.5)


@pytest.fixture(scope="module")
def learned(corpus, tmp_path_factory):
    """A briefly pretrained agent that has learned one speaker, saved to a directory."""
    agent = Agent.pretrain(
        corpus.source.train, iterations=10, seed=0, device="cpu", keep_inputs_minutes=0
    )
    first = corpus.targets[0]
    agent.learn_speaker(first.name, first.train, "finetune", iterations=4, batch_size=8)
    path = tmp_path_factory.mktemp("health") / "agent"
    agent.save(path)
    return agent, path


def _snapshot(agent: Agent):
    state = {k: v.clone() for k, v in agent.model.state_dict().items()}
    return agent.version, agent.registry.names(), state, dict(agent.memory), dict(agent.adapters)


def _assert_unchanged(agent: Agent, snapshot) -> None:
    version, names, state, memory, adapters = snapshot
    assert agent.version == version and agent.registry.names() == names
    now = agent.model.state_dict()
    assert now.keys() == state.keys()
    assert all(torch.equal(now[k], state[k]) for k in state)
    assert agent.memory == memory and agent.adapters.keys() == adapters.keys()


def _earlier_speakers_generate_finite_poses(agent: Agent, corpus) -> None:
    audio = corpus.targets[0].test.clips[0].audio[:200]
    for name in agent.registry.names():
        poses = agent.generate(features=audio, speaker=name)
        assert np.isfinite(poses).all(), name


@pytest.mark.parametrize("strategy", ["finetune", "cdiffgan", "adapter"])
def test_diverging_learning_raises_and_commits_nothing(learned, corpus, strategy):
    saved, path = learned
    agent = copy.deepcopy(saved)
    before = _snapshot(agent)
    manifest = (path / "manifest.json").read_bytes()
    second = corpus.targets[1]
    with pytest.raises(DivergenceError) as err:
        agent.learn_speaker(second.name, second.train, strategy, **DIVERGE)
    message = str(err.value)
    assert "diverged" in message and "nothing was committed" in message and "lr=1e+06" in message
    _assert_unchanged(agent, before)
    _earlier_speakers_generate_finite_poses(agent, corpus)
    on_disk = Agent.load(path)
    assert on_disk.version == before[0] and on_disk.registry.names() == before[1]
    assert (path / "manifest.json").read_bytes() == manifest


class _PoisonAt(LoopPlugin):
    """Writes NaN into one generator weight at a hook (after the losses were computed)."""

    def __init__(self, when: str):
        self.when = when

    def _poison(self, loop):
        with torch.no_grad():
            loop.model.generator.output.weight.view(-1)[0] = math.nan

    def after_iteration(self, loop):
        if self.when == "last step" and loop.iteration == loop.total - 1:
            self._poison(loop)

    def after_training(self, loop):
        if self.when == "after training":
            self._poison(loop)


@pytest.mark.parametrize("when", ["last step", "after training"])
def test_non_finite_weights_no_loss_saw_are_refused(learned, corpus, when):
    # "last step": the loop's end-of-run weight check; "after training": the agent's check
    # of the whole learned model (what a strategy writes outside the loop, e.g. MineGAN's row).
    agent = copy.deepcopy(learned[0])
    before = _snapshot(agent)
    second = corpus.targets[1]
    with pytest.raises(DivergenceError, match="generator.output.weight"):
        agent.learn_speaker(second.name, second.train, "finetune", iterations=3, batch_size=8,
                            holdout=0, plugins=[_PoisonAt(when)])  # fmt: skip
    _assert_unchanged(agent, before)
    _earlier_speakers_generate_finite_poses(agent, corpus)


def test_the_loop_stops_at_the_first_non_finite_loss(corpus):
    result = pretrain(corpus.source.train, iterations=0, batch_size=8, seed=0, device="cpu")
    bank = WindowBank(corpus.source.train.windows(), result.stats, 0,
                      result.model.mode_centers.numpy())  # fmt: skip

    class Seen(LoopPlugin):
        def __init__(self):
            self.errors, self.iterations = [], []

        def after_iteration(self, loop):
            self.iterations.append(loop.iteration)

        def on_exception(self, loop, error):
            self.errors.append(error)

    seen = Seen()
    loop = GanLoop(result.model, LoopConfig(iterations=50, batch_size=8, lr=1e6),
                   lambda loop: bank.sample(8, loop.sampler), plugins=[seen])  # fmt: skip
    with pytest.raises(DivergenceError, match="iteration .* of 50") as err:
        loop.train()
    assert seen.errors == [err.value] and isinstance(err.value, PersonalizeError)
    assert len(seen.iterations) < 50  # stopped early, not at the end
    assert all(math.isfinite(v) for h in loop.history for k, v in h.items() if k != "d_step")


def test_pretraining_refuses_to_return_a_diverged_model(corpus):
    with pytest.raises(DivergenceError, match="diverged"):
        pretrain(corpus.source.train, iterations=30, batch_size=8, lr=1e6, device="cpu")
    with pytest.raises(DivergenceError, match="diverged"):
        Agent.pretrain(corpus.source.train, iterations=30, lr=1e6, device="cpu",
                       keep_inputs_minutes=0)  # fmt: skip


def test_check_finite_model_names_the_tensor(learned):
    model = copy.deepcopy(learned[0].model)
    check_finite_model(model, "the model")  # finite: nothing raised
    with torch.no_grad():
        model.generator.output.bias[0] = math.inf
    with pytest.raises(DivergenceError, match="the model holds .* generator.output.bias"):
        check_finite_model(model, "the model")


def test_cli_add_speaker_that_diverges_exits_1_with_one_line(learned, corpus, tmp_path):
    import shutil

    _, source = learned
    path = tmp_path / "agent"
    shutil.copytree(source, path)
    manifest = (path / "manifest.json").read_bytes()
    data = synthetic.write_corpus(corpus, tmp_path / "data")
    second = corpus.targets[1].name
    result = CliRunner().invoke(
        app, ["add-speaker", str(path), second, "--data", str(data), "--strategy", "finetune",
              "--iterations", "20", "--set", "lr=1e6", "--set", "batch_size=8", "--minutes", "0"],
    )  # fmt: skip
    assert result.exit_code == 1, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in result.stderr, result.stderr
    assert "diverged" in errors[0] and "nothing was committed" in errors[0]
    assert (path / "manifest.json").read_bytes() == manifest
    assert Agent.load(path).registry.names() == Agent.load(source).registry.names()
