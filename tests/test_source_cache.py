"""The source-model cache: one folder per key, written whole, stale keys pretrained again."""

from __future__ import annotations

import json

import pytest

from personalize.source_cache import (
    KEY_FILE,
    SourceKey,
    cached_source,
    load_source,
    matches,
    refuse_other_source,
    store_source,
)


@pytest.fixture(scope="module")
def pretrain(tiny_corpus):
    """A counting 2-iteration pretraining of the tiny corpus's source."""
    from personalize.agent import Agent

    calls = []

    def make():
        calls.append(1)
        return Agent.pretrain(tiny_corpus.source.train, iterations=2, keep_inputs_minutes=0)

    make.calls = calls
    return make


KEY = SourceKey(corpus={"seed": 0}, generator_version=1, iterations=2)


def test_a_miss_pretrains_and_stores_a_hit_loads(tmp_path, pretrain):
    path = tmp_path / "source"
    before = len(pretrain.calls)
    agent, fresh = cached_source(path, KEY, pretrain)
    assert fresh and len(pretrain.calls) == before + 1
    assert agent.path == path and matches(path, KEY)
    assert json.loads((path / KEY_FILE).read_text())["iterations"] == 2
    again, fresh = cached_source(path, KEY, pretrain)
    assert not fresh and len(pretrain.calls) == before + 1
    assert again.history == agent.history
    assert not list(tmp_path.glob(".source.*"))  # no temporary folder left behind


def test_another_key_is_stale_and_replaced(tmp_path, pretrain):
    path = tmp_path / "source"
    cached_source(path, KEY, pretrain)
    other = SourceKey(corpus={"seed": 0}, generator_version=2, iterations=2)
    assert load_source(path, other) is None
    _, fresh = cached_source(path, other, pretrain)
    assert fresh and matches(path, other) and not matches(path, KEY)


def test_a_folder_without_a_key_is_accepted_only_when_asked(tmp_path, pretrain):
    path = tmp_path / "source"
    pretrain().save(path)  # written before the cache recorded keys
    assert load_source(path, KEY) is None
    assert load_source(path, KEY, unkeyed=True) is not None
    (path / KEY_FILE).write_text("{not json")
    assert load_source(path, KEY, unkeyed=True) is None  # an unreadable key is stale


def test_a_failed_pretraining_leaves_no_folder(tmp_path):
    def fail():
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        cached_source(tmp_path / "source", KEY, fail)
    assert list(tmp_path.iterdir()) == []


def test_store_copies_a_saved_agent_which_keeps_its_own_folder(tmp_path, pretrain):
    agent = pretrain()
    agent.save(tmp_path / "mine")
    store_source(tmp_path / "cache", KEY, tmp_path / "mine")
    assert not (tmp_path / "cache" / ".lock").exists()
    assert agent.path == tmp_path / "mine"
    cached = load_source(tmp_path / "cache", KEY)
    assert cached is not None and cached.history == agent.history


def test_the_key_records_the_defaults_and_a_changed_default_is_stale(tmp_path, pretrain):
    from personalize.model.config import preset_config

    assert KEY.defaults["model"] == preset_config("cpu").model_dump(mode="json")
    assert KEY.defaults["loop"]["mixture"] == "labels"
    path = tmp_path / "source"
    cached_source(path, KEY, pretrain)
    # The same settings under a library whose decoder default differs: another model.
    changed = {**KEY.defaults, "model": {**KEY.defaults["model"], "mixture": "soft"}}
    assert not matches(path, SourceKey(corpus={"seed": 0}, generator_version=1, iterations=2,
                                       defaults=changed))  # fmt: skip
    # A key file written before keys held the defaults is judged on its other settings.
    stored = json.loads((path / KEY_FILE).read_text())
    del stored["defaults"]
    (path / KEY_FILE).write_text(json.dumps(stored))
    assert matches(path, KEY)
    assert not matches(path, SourceKey(corpus={"seed": 1}, generator_version=1, iterations=2))


def test_a_run_folder_source_of_other_settings_is_refused_by_name(tmp_path) -> None:
    from personalize.errors import ConfigError

    folder = tmp_path / "source"
    folder.mkdir()
    (folder / "manifest.json").write_text("{}")
    refuse_other_source(folder, SourceKey(corpus={"seed": 0}), what="a source", fix="new --out")
    key = SourceKey(corpus={"seed": 0}, iterations=250)
    (folder / KEY_FILE).write_text(json.dumps(key.to_json()))
    refuse_other_source(folder, key, what="a source", fix="use a new --out")  # same settings
    message = "source holds a source pretrained with other settings; use a new --out"
    with pytest.raises(ConfigError, match=message):
        refuse_other_source(
            folder, SourceKey(corpus={"seed": 0}, iterations=500), what="a source",
            fix="use a new --out",
        )  # fmt: skip
