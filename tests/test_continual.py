"""The continual run shared by the benchmark and the demo: R rows, resuming, step hooks."""

from __future__ import annotations

import numpy as np
import pytest

from personalize.continual import (
    LOWER_IS_BETTER,
    R_METRICS,
    Task,
    continual_run,
    higher_is_better,
    r_matrices,
)


@pytest.fixture(scope="module")
def tasks(tiny_corpus):
    """Two targets of the tiny corpus, half a minute each."""
    return [
        Task(t.name, t.train.subset(minutes=0.5, seed=0), t.test) for t in tiny_corpus.targets[:2]
    ]


@pytest.fixture
def source(tiny_corpus):
    """A fresh (barely) pretrained agent that lives in memory."""
    from personalize.agent import Agent

    return Agent.pretrain(tiny_corpus.source.train, iterations=2, keep_inputs_minutes=0)


def test_metric_directions_are_defined_once():
    from personalize.benchmark import protocol, report

    assert protocol.METRICS == R_METRICS and report.LOWER_IS_BETTER is LOWER_IS_BETTER
    assert higher_is_better("pck") and higher_is_better("bc")
    assert not any(higher_is_better(k) for k in ("fid", "l1", "w1_speed"))


def test_rows_without_a_metric_are_blank():
    rows = [{"pck": [0.5, float("nan")]}, {"pck": [0.4, 0.6]}]
    r = r_matrices(rows, 2, ("pck", "fid"))
    np.testing.assert_array_equal(r["pck"], [[0.5, np.nan], [0.4, 0.6]])
    assert r["fid"].shape == (2, 2) and np.all(np.isnan(r["fid"]))


def test_a_run_fills_the_r_matrices_as_evaluate_scores(source, tasks):
    seen = []
    run = continual_run(
        source, tasks, "finetune", {"iterations": 2, "seed": 0}, baselines=True, on_step=seen.append
    )
    assert [s.index for s in seen] == [0, 1] and run.steps == seen
    r = run.R
    assert set(r) == set(R_METRICS) and r["pck"].shape == (2, 2)
    assert np.isnan(r["pck"][0, 1]) and np.all(np.isfinite(r["pck"][np.tril_indices(2)]))
    for j, task in enumerate(tasks):  # the last row is what Agent.evaluate gives
        scores = source.evaluate(task.test, speaker=task.name)
        assert r["pck"][1, j] == scores["pck"] and r["fid"][1, j] == scores["fid"]
    assert set(seen[0].poses) == {tasks[0].name}
    assert seen[1].poses[tasks[1].name].shape[1:] == (52, 2)
    assert {"median", "retrieval", "source"} <= set(seen[1].baselines)


def test_a_resumed_run_learns_only_the_remaining_tasks(source, tasks, monkeypatch):
    from personalize.agent import Agent
    from personalize.continual import score_learned

    source.learn_speaker(tasks[0].name, tasks[0].train, "finetune", iterations=1)
    row, _ = score_learned(source, tasks[:1], len(tasks))
    monkeypatch.setattr(
        Agent, "learn_speaker", _only(tasks[1].name, Agent.learn_speaker), raising=True
    )
    run = continual_run(source, tasks, "finetune", {"iterations": 1}, done=[row])
    assert [s.index for s in run.steps] == [1] and run.rows[0] == row
    assert run.R["pck"].shape == (2, 2) and np.isfinite(run.R["pck"][1, 0])


def _only(name, learn):
    def checked(self, speaker, *args, **kwargs):
        assert speaker == name, f"{speaker} was learned again"
        return learn(self, speaker, *args, **kwargs)

    return checked
