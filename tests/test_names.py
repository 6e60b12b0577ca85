"""Speaker names: the whole name must match, and look-alikes of a known speaker are refused
(issue 15.6)."""

from __future__ import annotations

import pytest

from personalize.errors import ConfigError, UnknownSpeakerError
from personalize.registry import Registry, SpeakerRecord, name_key, validate_speaker_name

BAD = [
    "oliver\n",  # accepted before: re.match with $ matches before a trailing newline
    "oliver\r\n",
    "oliver ",
    "oli\x00ver",
    "oli\tver",
    "oli\nver",
    "\u200boliver",
    "olíver",
    "a" * 65,
    " oliver",
    "-oliver",
    "",
    "  ",
    "a/b",
    "a\\b",
    "..",
]


@pytest.mark.parametrize("name", BAD)
def test_invalid_names_are_refused(name):
    with pytest.raises(ConfigError):
        validate_speaker_name(name)


@pytest.mark.parametrize("name", ["oliver", "Mary Ann", "a", "a" * 64, "maher_2.v-1", "x."])
def test_valid_names(name):
    assert validate_speaker_name(name) == name


def test_names_that_differ_only_by_case_or_spaces_are_refused():
    registry = Registry()
    registry.add(SpeakerRecord(name="Mary Ann", row=0, strategy="pretrain"))
    assert name_key("mary  ann") == name_key("Mary Ann")
    for lookalike in ("mary ann", "MARY ANN", "Mary  Ann"):
        with pytest.raises(ConfigError, match="only by case or spaces.*'Mary Ann'"):
            registry.add(SpeakerRecord(name=lookalike, row=1, strategy="finetune"))
        with pytest.raises(ConfigError, match="'Mary Ann'"):
            registry.check_new_name(lookalike)
    assert registry.names() == ["Mary Ann"]
    registry.add(SpeakerRecord(name="Mary Ann", row=1, strategy="finetune"), replace=True)
    registry.add(SpeakerRecord(name="Mary Anne", row=2, strategy="finetune"))  # distinct
    assert registry.names() == ["Mary Ann", "Mary Anne"]


def test_an_unknown_lookalike_is_named_in_the_error():
    registry = Registry(speakers=[SpeakerRecord(name="oliver", row=0, strategy="pretrain")])
    with pytest.raises(UnknownSpeakerError, match="did you mean 'oliver'"):
        registry.get("Oliver")


def test_names_stored_under_the_old_rule_still_load():
    """A registry written before the whole-name rule (one trailing newline, trailing spaces)
    still loads, so that speaker can be used, forgotten or erased."""
    for old in ("oliver\n", "oliver "):
        registry = Registry.model_validate(
            {"speakers": [{"name": old, "row": 0, "strategy": "finetune"}]}
        )
        assert registry.get(old).name == old
    with pytest.raises(ValueError):
        Registry.model_validate({"speakers": [{"name": "a\x00", "row": 0, "strategy": "x"}]})


def test_the_agent_refuses_a_lookalike_and_stays_unchanged(tiny_agent, tiny_corpus):
    version = tiny_agent.version
    exp = tiny_corpus.targets[0].train.subset(minutes=1, seed=0)
    with pytest.raises(ConfigError):
        tiny_agent.learn_speaker("Lec_Cosmic", exp, "finetune", iterations=2, batch_size=8)
    with pytest.raises(ConfigError):
        tiny_agent.learn_speaker("oliver\n", exp, "finetune", iterations=2, batch_size=8)
    assert tiny_agent.version == version and tiny_agent.registry.names() == ["lec_cosmic"]
