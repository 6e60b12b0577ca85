"""The agent says, before training, which known speakers a learning run may make it forget.

A strategy that changes the shared weights rehearses only what its definition allows: nothing
(``finetune``), kept real data (``replay``, ``joint``), kept inputs or data (``cdiffgan``), or
every old speaker id through G_{j-1} (MeRGAN). Every other known speaker, and every adapter
speaker (its adapter is a delta on the weights that change), is named in a ForgettingWarning
and in ``LearningReport.not_rehearsed``.
"""

from __future__ import annotations

import warnings

import pytest

from personalize.agent import source_inputs_memory
from personalize.errors import ForgettingWarning

FAST = dict(iterations=2, batch_size=8, holdout=0)


def _exp(corpus, i: int = 0):
    return corpus.targets[i].train.subset(minutes=1, seed=0)


def _learn_quietly(agent, name, exp, strategy):
    """Learn and return (report, the ForgettingWarnings raised)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = agent.learn_speaker(name, exp, strategy, **FAST)
    return report, [w for w in caught if issubclass(w.category, ForgettingWarning)]


@pytest.fixture
def remembering_agent(tiny_agent, tiny_corpus):
    """The tiny agent with 1 minute of its source speaker's inputs kept (as the product's
    ``Agent.pretrain`` default keeps them)."""
    source = tiny_agent.speakers[0]
    tiny_agent.memory[source.name] = source_inputs_memory(
        tiny_corpus.source.train, source.row, minutes=1.0, seed=0
    )
    return tiny_agent


def test_finetune_names_the_unrehearsed_source(tiny_agent, tiny_corpus):
    source = tiny_agent.speakers[0].name
    with pytest.warns(ForgettingWarning, match=f"without rehearsing '{source}'"):
        report = tiny_agent.learn_speaker("maher", _exp(tiny_corpus), "finetune", **FAST)
    assert report.not_rehearsed == [source]


def test_cdiffgan_rehearses_kept_inputs(remembering_agent, tiny_corpus):
    report, caught = _learn_quietly(remembering_agent, "maher", _exp(tiny_corpus), "cdiffgan")
    assert report.not_rehearsed == [] and caught == []


def test_replay_does_not_rehearse_kept_inputs(remembering_agent, tiny_corpus):
    source = remembering_agent.speakers[0].name
    report, caught = _learn_quietly(remembering_agent, "maher", _exp(tiny_corpus), "replay")
    assert report.not_rehearsed == [source] and len(caught) == 1
    # replay keeps the new speaker's real data, so a second replay speaker rehearses it
    report, _ = _learn_quietly(remembering_agent, "oliver", _exp(tiny_corpus, 1), "replay")
    assert report.not_rehearsed == [source]


def test_mergan_rehearses_every_old_speaker_id(tiny_agent, tiny_corpus):
    report, caught = _learn_quietly(tiny_agent, "maher", _exp(tiny_corpus), "mergan-ra")
    assert report.not_rehearsed == [] and caught == []


def test_adapter_speakers_are_at_risk_from_shared_weight_strategies(tiny_agent, tiny_corpus):
    source = tiny_agent.speakers[0].name
    report, caught = _learn_quietly(tiny_agent, "maher", _exp(tiny_corpus), "adapter")
    assert report.not_rehearsed == [] and caught == []  # the shared weights stay as they are
    # MeRGAN replays maher's style row through G_{j-1}, but not maher's adapter
    report, caught = _learn_quietly(tiny_agent, "oliver", _exp(tiny_corpus, 1), "mergan-ra")
    assert report.not_rehearsed == ["maher"] and len(caught) == 1
    assert source not in report.not_rehearsed


def test_the_cli_prints_the_warning_as_one_line(capsys):
    from personalize.cli.output import warnings_as_notes

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        with warnings_as_notes():
            warnings.warn("'maher' may be forgotten", ForgettingWarning, stacklevel=1)
    assert capsys.readouterr().err == "warning: 'maher' may be forgotten\n"


def test_the_continual_protocol_silences_it(tiny_agent, tiny_corpus):
    from personalize.continual import forgetting_measured

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with forgetting_measured():
            report = tiny_agent.learn_speaker("maher", _exp(tiny_corpus), "finetune", **FAST)
    assert report.not_rehearsed and not caught


def test_as_an_error_it_refuses_the_run_before_training(tiny_agent, tiny_corpus):
    version, names = tiny_agent.version, tiny_agent.registry.names()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ForgettingWarning)
        with pytest.raises(ForgettingWarning):
            tiny_agent.learn_speaker("maher", _exp(tiny_corpus), "finetune", **FAST)
    assert tiny_agent.version == version and tiny_agent.registry.names() == names
