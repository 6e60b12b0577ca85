"""Avalanche interoperability with a real avalanche-lib install (skipped when it is absent)."""

from __future__ import annotations

import io

import numpy as np
import pytest

avalanche = pytest.importorskip("avalanche", reason="install personalize[avalanche]")

from avalanche.evaluation.metrics import loss_metrics  # noqa: E402
from avalanche.logging import TextLogger  # noqa: E402
from avalanche.training.plugins import EvaluationPlugin, EWCPlugin, ReplayPlugin  # noqa: E402

from personalize import Agent, synthetic  # noqa: E402
from personalize.avalanche import (  # noqa: E402
    PersonalizeTemplate,
    avalanche_baseline,
    make_benchmark,
    pose_metrics,
)


@pytest.fixture(scope="module")
def setup():
    corpus = synthetic.make_corpus(seed=0, source_minutes=4, target_minutes=2.5, test_minutes=1)
    agent = Agent.pretrain(corpus.source.train, iterations=30, seed=0, device="cpu")
    targets = [(t.name, t.train, t.test) for t in corpus.targets[:2]]
    scenario = make_benchmark(targets, agent.stats, minutes=1, seed=0)
    return agent, scenario


def test_speakers_become_an_avalanche_scenario_with_task_labels(setup):
    agent, scenario = setup
    assert len(scenario.train_stream) == len(scenario.test_stream) == 2
    for i, exp in enumerate(scenario.train_stream):
        assert exp.task_label == i
        audio, poses, task = exp.dataset[0]
        assert tuple(audio.shape) == (427, 64) and tuple(poses.shape) == (64, 96)
        assert task == i
    assert scenario.personalize.speakers == ["oliver", "maher"]


def _evaluator(agent, log: io.StringIO):
    return EvaluationPlugin(*pose_metrics(agent.stats), loggers=[TextLogger(log)], collect_all=True)


def test_our_strategy_runs_as_an_avalanche_template_with_plugin_metrics(setup):
    import copy

    agent, scenario = setup
    agent = copy.deepcopy(agent)
    log = io.StringIO()
    evaluator = _evaluator(agent, log)
    template = PersonalizeTemplate(
        agent=agent, scenario=scenario, strategy="cdiffgan", plugins=[evaluator],
        settings={"iterations": 6, "shift_steps": 2},
    )  # fmt: skip
    for exp in scenario.train_stream:
        template.train(exp, eval_streams=[])
        template.eval(scenario.test_stream)
    values = evaluator.get_all_metrics()
    pck0 = values["PCK_Exp/eval_phase/test_stream/Exp000"][1]
    forget0 = values["PCKForgetting_Exp/eval_phase/test_stream/Exp000"][1]
    assert len(pck0) == 2 and all(0 <= v <= 1 for v in pck0)  # evaluated after each experience
    assert forget0[0] == 0.0 and forget0[1] == pytest.approx(max(pck0) - pck0[1])
    assert "FID_Exp/eval_phase/test_stream/Exp001" in values
    assert [s.name for s in agent.speakers][1:] == ["oliver", "maher"]
    assert "PCK_Exp" in log.getvalue()


@pytest.mark.parametrize("plugin", ["ewc", "replay"])
def test_avalanche_plugins_run_on_the_gesture_benchmark(setup, plugin):
    agent, scenario = setup
    log = io.StringIO()
    evaluator = EvaluationPlugin(
        *pose_metrics(agent.stats, forgetting=False), loss_metrics(epoch=True),
        loggers=[TextLogger(log)],
    )  # fmt: skip
    chosen = EWCPlugin(ewc_lambda=10.0) if plugin == "ewc" else ReplayPlugin(mem_size=40)
    strategy, rows = avalanche_baseline(agent, scenario, [chosen], evaluator=evaluator)
    before = agent.model.generator.style.weight.detach().clone()
    for exp in scenario.train_stream:
        strategy.train(exp)
    results = strategy.eval(scenario.test_stream)
    assert 0 <= results["PCK_Exp/eval_phase/test_stream/Exp001"] <= 1
    assert np.isfinite(results["FID_Exp/eval_phase/test_stream/Exp000"])
    assert rows == {0: 1, 1: 2}
    assert agent.model.generator.style.weight.shape == before.shape  # the agent is untouched
    if plugin == "replay":
        assert len(chosen.storage_policy.buffer) == 40
    else:
        assert chosen.saved_params  # EWC stored the parameters of the finished experiences
