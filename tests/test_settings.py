"""Every training setting is bounded and checked before any data is touched (issue 15).

For the Python API (``make_strategy``, ``Agent.learn_speaker``, ``Agent.pretrain``,
``training.pretrain``) and the CLI (``add-speaker``, ``add-speakers``, ``pretrain``) alike: a
bad value is refused with a ``ConfigError`` (CLI: one ``error:`` line, exit 1) that names the
setting, before the experience, the data folder or even the agent directory is looked at.
"""

from __future__ import annotations

import math
import typing

import pytest
from typer.testing import CliRunner

from personalize import Agent, strategies
from personalize.cli import app
from personalize.errors import ConfigError
from personalize.training import MAX_SEED, LoopConfig, pretrain, pretrain_config

BUILTINS = sorted(
    name
    for name, cls in strategies.available().items()
    if cls.__module__.startswith("personalize.strategies.")
)
assert len(BUILTINS) == 9, BUILTINS  # a renamed package must not empty the parametrization
NAN, INF = math.nan, math.inf

BAD_SHARED = [
    ("iterations", 0),  # would commit an untrained speaker as learned
    ("iterations", -5),
    ("iterations", NAN),
    ("iterations", INF),
    ("iterations", True),
    ("iterations", 10**12),
    ("batch_size", 0),
    ("batch_size", -1),
    ("batch_size", True),
    ("batch_size", 10**6),
    ("lr", 0),
    ("lr", -1e-3),
    ("lr", NAN),
    ("lr", INF),
    ("lr", "nan"),
    ("lr", True),
    ("lr", 1e7),
    ("seed", -1),
    ("seed", MAX_SEED + 1),
    ("seed", 2**64),
    ("seed", NAN),
    ("seed", True),
    ("adv_weight", -0.1),
    ("adv_weight", NAN),
    ("mix_weight", INF),
    ("id_weight", True),
]
"""(setting, value) pairs every strategy refuses."""


class Bomb:
    """Stands for data: any use of it fails the test (settings must be refused first)."""

    def __getattr__(self, name):
        raise AssertionError(f"the data was touched ({name}) before the settings were checked")

    def __iter__(self):
        raise AssertionError("the data was iterated before the settings were checked")


def _numeric_fields(cls) -> list[str]:
    """Names of a config's int/float settings (optional ones included)."""
    names = []
    for name, info in cls.model_fields.items():
        kinds = typing.get_args(info.annotation) or (info.annotation,)
        if any(k in (int, float) for k in kinds):
            names.append(name)
    return names


# -- the strategies' configs ---------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
@pytest.mark.parametrize(("setting", "value"), BAD_SHARED)
def test_every_strategy_refuses_bad_shared_settings(name, setting, value):
    with pytest.raises(ConfigError) as err:
        strategies.make_strategy(name, **{setting: value})
    message = str(err.value)
    assert f"{setting}=" in message and name in message
    assert "valid settings:" not in message  # only an unknown key lists them


@pytest.mark.parametrize("name", BUILTINS)
def test_every_numeric_setting_of_every_strategy_is_bounded(name):
    cls = strategies.get_strategy(name)
    fields = _numeric_fields(cls.Config)
    assert {"iterations", "batch_size", "lr", "seed"} <= set(fields)
    for field in fields:
        for value in (-1, NAN, INF, -INF, True, False):
            with pytest.raises(ConfigError, match=field):
                strategies.make_strategy(name, **{field: value})


@pytest.mark.parametrize(
    ("name", "setting", "value"),
    [
        ("adapter", "rank", 0),
        ("adapter", "rank", 10**6),
        ("adapter", "alpha", 0),
        ("adapter", "blocks", []),
        ("diffgan", "k", 0),
        ("diffgan", "k", 65),
        ("diffgan", "shift_steps", 0),
        ("diffgan", "shift_lr", 0),
        ("diffgan", "adapted_block", "encoder.0"),
        ("diffgan", "trainable", []),
        ("cdiffgan", "ccf_weight", -1),
        ("minegan", "miner_hidden", 0),
        ("minegan", "mining_fraction", 1.0),
        ("minegan", "gp_weight", NAN),
        ("mergan-ra", "ra_weight", INF),
        ("mergan-jtr", "new_fraction", 0),
        ("replay", "capacity", 0),
        ("replay", "new_fraction", 1.5),
        ("adapter", "rec_loss", "l2"),
        ("cdiffgan", "rec_scale", 0),
        ("finetune", "rec_scale", 101),
    ],
)
def test_strategy_specific_bounds(name, setting, value):
    with pytest.raises(ConfigError, match=setting):
        strategies.make_strategy(name, **{setting: value})


@pytest.mark.parametrize("name", BUILTINS)
def test_defaults_and_edges_are_accepted(name):
    default = strategies.make_strategy(name).config
    assert default == strategies.get_strategy(name).Config()
    edge = dict(iterations=1, batch_size=1, seed=MAX_SEED, lr=1e-8, adv_weight=0, id_weight=0)
    config = strategies.make_strategy(name, **edge).config
    assert config.model_dump(include=set(edge)) == edge
    assert strategies.make_strategy(name, lr="0.01").config.lr == 0.01  # CLI strings parse


def test_strategy_constructed_directly_refuses_too():
    finetune = strategies.get_strategy("finetune")
    with pytest.raises(ConfigError, match="iterations=0"):
        finetune(iterations=0)


def test_unknown_and_bad_together_are_all_named():
    with pytest.raises(ConfigError) as err:
        strategies.make_strategy("finetune", iters=3, lr=-1)
    message = str(err.value)
    assert "unknown setting 'iters'" in message and "lr=-1" in message
    assert "valid settings: adv_weight, batch_size" in message


# -- the loop's own config ------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        dict(iterations=-1),
        dict(batch_size=0),
        dict(lr=NAN),
        dict(betas=(0.5, 1.0)),
        dict(grad_clip=0),
        dict(d_prob=1.5),
        dict(adv_ramp=-0.1),
        dict(gp_weight=INF),
        dict(noise_std=-1),
        dict(seed=-1),
        dict(iterations=True),
    ],
)
def test_loop_config_bounds(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        LoopConfig(**bad)


def test_loop_config_accepts_a_derived_stage_seed():
    assert LoopConfig(seed=MAX_SEED + 1).seed == MAX_SEED + 1  # minegan's stage 2: seed + 1
    assert LoopConfig(iterations=0).iterations == 0  # an initialized, untrained model


# -- the Python API: settings before data -----------------------------------------------------


@pytest.mark.parametrize(("setting", "value"), BAD_SHARED)
def test_learn_speaker_checks_settings_before_the_experience(tiny_agent, setting, value):
    version = tiny_agent.version
    with pytest.raises(ConfigError, match=setting):
        tiny_agent.learn_speaker("new", Bomb(), "finetune", **{setting: value})
    assert tiny_agent.version == version and tiny_agent.registry.names() == ["lec_cosmic"]


@pytest.mark.parametrize("holdout", [-0.1, 1.0, NAN, True])
def test_learn_speaker_refuses_a_bad_holdout_first(tiny_agent, holdout):
    with pytest.raises(ConfigError, match="holdout"):
        tiny_agent.learn_speaker("new", Bomb(), "finetune", holdout=holdout)


PRETRAIN_BAD = [
    ("iterations", 0),
    ("iterations", -1),
    ("iterations", True),
    ("seed", -1),
    ("seed", MAX_SEED + 1),
    ("seed", True),
    ("batch_size", 0),
    ("batch_size", -4),
    ("lr", NAN),
    ("lr", -1),
    ("lr", INF),
    ("preset", "huge"),
]


@pytest.mark.parametrize(("setting", "value"), PRETRAIN_BAD)
def test_agent_pretrain_checks_settings_before_the_data(setting, value):
    with pytest.raises(ConfigError, match=setting if setting != "preset" else "preset"):
        Agent.pretrain(Bomb(), **{setting: value})


@pytest.mark.parametrize("minutes", [-1, NAN, INF, True])
def test_agent_pretrain_refuses_bad_keep_inputs_minutes(minutes):
    with pytest.raises(ConfigError, match="keep_inputs_minutes"):
        Agent.pretrain(Bomb(), keep_inputs_minutes=minutes)


def test_low_level_pretrain_checks_settings_first_and_allows_zero_iterations():
    with pytest.raises(ConfigError, match="seed"):
        pretrain(Bomb(), seed=-1)
    with pytest.raises(ConfigError, match="iterations"):
        pretrain(Bomb(), iterations=-1)
    assert pretrain_config(iterations=0).iterations == 0  # an initialized, untrained model
    assert pretrain_config().iterations == 1000  # the cpu preset's schedule
    with pytest.raises(ConfigError, match="iterations=0"):
        pretrain_config(iterations=0, min_iterations=1)


# -- the CLI: settings before data (and before the agent directory) ---------------------------

runner = CliRunner()


def _error_line(result) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 1, (result.exit_code, result.output)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.stderr
    return lines[0]


CLI_BAD = [
    (["--seed", "-1"], "seed"),
    (["--seed", str(2**40)], "seed"),
    (["--set", "lr=nan"], "lr"),
    (["--set", "lr=-1"], "lr"),
    (["--set", "lr=Infinity"], "lr"),
    (["--set", "batch_size=0"], "batch_size"),
    (["--set", "batch_size=-3"], "batch_size"),
    (["--set", "iterations=0"], "iterations"),
    (["--set", "iterations=true"], "iterations"),
    (["--set", "adv_weight=-1"], "adv_weight"),
    (["--minutes", "-1"], "--minutes"),
    (["--minutes", "nan"], "--minutes"),
]


@pytest.mark.parametrize(("args", "needle"), CLI_BAD)
def test_add_speaker_checks_settings_before_agent_and_data(tmp_path, args, needle):
    missing = tmp_path / "missing"
    result = runner.invoke(
        app, ["add-speaker", str(missing / "agent"), "x", "--data", str(missing / "data"),
              "--strategy", "finetune", *args],
    )  # fmt: skip
    line = _error_line(result)
    assert needle in line and "does not exist" not in line
    assert not missing.exists()


def test_add_speaker_negative_iterations_is_a_usage_error_before_data(tmp_path):
    result = runner.invoke(
        app, ["add-speaker", str(tmp_path / "a"), "x", "--data", str(tmp_path / "d"),
              "--iterations", "-3"],
    )  # fmt: skip
    assert result.exit_code == 2 and "--iterations" in result.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "seed"),
        (["--seed", str(2**33)], "seed"),
        (["--minutes", "-2"], "minutes"),
    ],
)
def test_add_speakers_checks_settings_before_agent_and_data(tmp_path, args, needle):
    missing = tmp_path / "missing"
    result = runner.invoke(
        app, ["add-speakers", str(missing / "agent"), "--data", str(missing / "data"), *args]
    )
    line = _error_line(result)
    assert needle in line and "does not exist" not in line


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-1"], "seed"),
        (["--seed", str(2**32)], "seed"),
        (["--preset", "huge"], "preset"),
        (["--keep-inputs-minutes", "inf"], "keep-inputs-minutes"),
    ],
)
def test_pretrain_checks_settings_before_data(tmp_path, args, needle):
    missing = tmp_path / "missing"
    result = runner.invoke(
        app, ["pretrain", str(tmp_path / "agent"), "--data", str(missing), "--speaker", "s", *args]
    )
    line = _error_line(result)
    assert needle in line and "does not exist" not in line
    assert not (tmp_path / "agent").exists()
