"""The shared strategy tester: every built-in strategy passes the same checks.

Parametrized over the registry, so a strategy added to ``strategies/`` is covered as soon as it
registers: lookup by name, a config round trip, unknown settings rejected, two tiny experiences
learned in sequence (old speakers' memory paths run), old speakers' style rows untouched where
the definition promises it, every loop hook reached, and (slow) a learned speaker scoring a
higher PCK on its held-out data than the source model does.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from personalize.strategies.base import Strategy, StrategyConfig

from personalize import strategies
from personalize.batching import WindowBank
from personalize.errors import ConfigError
from personalize.training import HOOKS, GanLoop, LoopConfig, LoopPlugin

BUILTIN_MODULES = ("personalize.strategies.",)
BUILTINS = sorted(
    name
    for name, cls in strategies.available().items()
    if cls.__module__.startswith(BUILTIN_MODULES)
)
PUBLISHED = {
    "finetune", "minegan", "replay", "mergan-jtr", "mergan-ra", "joint",  # the baselines
    "diffgan", "cdiffgan",  # the thesis's methods
    "adapter",  # the SDK's own: a private adapter per speaker
}  # fmt: skip
"""Every built-in strategy (SPEC 5 and docs/strategies.md): the registry holds these, no more."""
TINY = dict(iterations=4, batch_size=8)
"""Settings of the smoke runs: a few iterations on small batches."""
PCK_SETTINGS = dict(iterations=60, batch_size=16, lr=1e-2)
"""Settings of the PCK check, measured on the tiny corpus (see test_learned_speaker_pck_up)."""
PCK_ITERATIONS = {"mergan-ra": 200}
"""Strategies that need longer: L_RA holds G_j at G_{j-1} until the new style row separates
(measured: PCK still at the source's level after 100 iterations, 0.70 after 125)."""
PCK_XFAIL = {
    "minegan": (
        "MineGAN has no paired loss (no L_rec by definition) and D scores pose velocities, so "
        "nothing pulls the rest pose to the new speaker: measured on the tiny corpus (60 its, "
        "batch 16, lr 1e-2) PCK 0.191 for the source -> 0.152, 0.181, 0.134 with seeds 0, 1, "
        "2, and FID, W1 speed and W1 accel do not improve consistently either; on an AVX-512 "
        "CPU the same runs give 0.195 -> 0.200, 0.197, 0.173: PCK only wanders around the "
        "source's, and which side a seed lands on is float rounding"
    ),
}
"""Strategies whose PCK the check cannot decide: their learning must still run without error
(any exception but the assertion fails the test), and whether PCK ends above the source's is
not asserted, since it changes with the CPU's float rounding (a strict xfail failed on an
AVX-512 machine, nineteenth session)."""


class FlagHooks(LoopPlugin):
    """Records every hook the loop calls."""

    def __init__(self):
        self.fired: set[str] = set()
        for hook in HOOKS:
            setattr(self, hook, self._flag(hook))

    def _flag(self, hook: str):
        def flag(loop: GanLoop) -> None:
            self.fired.add(hook)

        return flag

    def g_losses(self, loop, batch, output):
        self.fired.add("g_losses")
        return {}

    def transform_noise(self, loop, noise):
        self.fired.add("transform_noise")
        return noise


ALL_HOOKS = {*HOOKS, "g_losses", "transform_noise"}


def _rows(agent) -> np.ndarray:
    g = agent.model.generator
    return torch.cat([g.style.weight, g.latent.weight], dim=1).detach().cpu().numpy().copy()


# -- registry and configuration ------------------------------------------------------------


def test_every_published_strategy_is_registered():
    assert set(BUILTINS) == PUBLISHED


@pytest.mark.parametrize("name", BUILTINS)
def test_registry_lookup(name):
    cls = strategies.get_strategy(name)
    assert issubclass(cls, Strategy) and cls.name == name
    assert issubclass(cls.Config, StrategyConfig)
    assert cls.keeps in ("nothing", "inputs", "real data")
    assert cls.summary and isinstance(cls.trains_old_rows, bool)
    assert isinstance(strategies.make_strategy(name), cls)


@pytest.mark.parametrize("name", BUILTINS)
def test_config_round_trip(name):
    cls = strategies.get_strategy(name)
    config = strategies.make_strategy(name, iterations=7, seed=3).config
    assert cls.Config(**config.model_dump()) == config
    assert cls.Config.model_validate_json(config.model_dump_json()) == config
    assert cls(config).config is config


@pytest.mark.parametrize("name", BUILTINS)
def test_unknown_setting_rejected_with_valid_keys(name):
    with pytest.raises(ConfigError) as err:
        strategies.make_strategy(name, no_such_setting=1)
    message = str(err.value)
    assert "no_such_setting" in message
    for field in strategies.get_strategy(name).Config.model_fields:
        assert field in message


# -- learning ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
def test_learns_two_speakers_in_sequence(name, tiny_agent, tiny_corpus):
    agent = tiny_agent
    cls = strategies.get_strategy(name)
    first, second = tiny_corpus.targets[:2]
    rows0 = _rows(agent)
    agent.learn_speaker(first.name, first.train, strategy=name, **TINY)
    rows1 = _rows(agent)
    report = agent.learn_speaker(second.name, second.train, strategy=name, **TINY)
    rows2 = _rows(agent)

    assert [s.name for s in agent.speakers][-2:] == [first.name, second.name]
    assert report.iterations == TINY["iterations"]
    assert all(math.isfinite(v) for v in report.losses.values())
    assert math.isfinite(report.metrics["pck"])
    for target in (first, second):
        record = agent.registry.get(target.name)
        kept = agent.memory.get(target.name)
        assert record.memory_kind == (kept.kind if kept else "nothing")
        assert record.memory_bytes == (kept.nbytes if kept else 0)
        if cls.keeps == "nothing":
            assert kept is None and record.memory_bytes == 0
        else:
            assert kept.kind == cls.keeps and kept.nbytes > 0
    assert report.memory_bytes == sum(m.nbytes for m in agent.memory.values())
    if not cls.trains_old_rows:
        n0 = rows0.shape[0]
        np.testing.assert_array_equal(rows1[:n0], rows0, err_msg="source rows changed")
        np.testing.assert_array_equal(rows2[: n0 + 1], rows1, err_msg="old rows changed")
    poses = agent.generate(features=second.test.clips[0].audio, speaker=second.name)
    assert poses.shape[1:] == (52, 2) and np.isfinite(poses).all()


def test_loop_fires_every_hook(tiny_agent, tiny_corpus):
    model = tiny_agent.model.clone()
    target = tiny_corpus.targets[0]
    bank = WindowBank(target.train.windows(), tiny_agent.stats, 0, model.mode_centers.cpu().numpy())
    flags = FlagHooks()
    loop = GanLoop(
        model,
        LoopConfig(iterations=8, batch_size=4),
        lambda loop: bank.sample(4, loop.sampler),
        plugins=[flags],
    )
    loop.train()
    assert {h["d_step"] for h in loop.history} == {True, False}
    assert flags.fired == ALL_HOOKS


@pytest.mark.parametrize("name", BUILTINS)
def test_strategy_reaches_every_hook(name, tiny_agent, tiny_corpus, monkeypatch):
    """Each strategy trains through the shared loop, whose hooks all fire."""
    flags = FlagHooks()
    original = Strategy.run_loop

    def run_loop(self, ctx, batch_fn, *, plugins=(), **kwargs):
        return original(self, ctx, batch_fn, plugins=[*plugins, flags], **kwargs)

    monkeypatch.setattr(Strategy, "run_loop", run_loop)
    target = tiny_corpus.targets[0]
    tiny_agent.learn_speaker(target.name, target.train, strategy=name, holdout=0,
                             iterations=8, batch_size=4)  # fmt: skip
    assert flags.fired == ALL_HOOKS


@pytest.fixture(scope="module")
def source_pck(tiny_agent_session, tiny_corpus):
    """The source model's PCK on the first target's held-out data (speaker = the source)."""
    target = tiny_corpus.targets[0]
    source = tiny_agent_session.speakers[0].name
    return tiny_agent_session.evaluate(target.test, speaker=source)["pck"]


def _pck_cases() -> list:
    return [
        pytest.param(
            n, marks=pytest.mark.xfail(reason=PCK_XFAIL[n], raises=AssertionError, strict=False)
        )
        if n in PCK_XFAIL
        else n
        for n in BUILTINS
    ]


@pytest.mark.slow
@pytest.mark.parametrize("name", _pck_cases())
def test_learned_speaker_pck_up(name, tiny_agent, tiny_corpus, source_pck):
    """A learned speaker generates closer to its own held-out poses than the source model.

    Measured on the tiny corpus with the 400-iteration tiny source of before (source PCK 0.33
    on the first target; that target's own mean pose scores 0.70): at the default lr 1e-4
    nothing moves in a test's budget, and at lr 1e-3 finetune needs about 600 iterations of
    32 — the targets' poses lie about 2 z-units from the source's and Adam moves each weight by
    about lr per step. At lr 1e-2 on batches of 16,
    finetune reaches 0.77 after 50 iterations.
    """
    target = tiny_corpus.targets[0]
    settings = {**PCK_SETTINGS, "iterations": PCK_ITERATIONS.get(name, 60)}
    tiny_agent.learn_speaker(target.name, target.train, strategy=name, holdout=0, **settings)
    after = tiny_agent.evaluate(target.test, speaker=target.name)["pck"]
    assert after > source_pck, f"{name}: PCK {after:.4f} <= source {source_pck:.4f}"


@pytest.mark.filterwarnings("ignore::personalize.errors.ForgettingWarning")
def test_speaker_pose_modes_label_the_new_speaker_with_its_own_table(
    tiny_agent, tiny_corpus, monkeypatch
):
    from personalize.strategies import base

    from personalize.model import align_modes, fit_modes
    from personalize.model.modes import assign_modes

    target = tiny_corpus.targets[0]
    built = []
    new_bank = base.LearningContext.new_bank

    def observed(ctx):  # our own method, observed
        bank = new_bank(ctx)
        built.append((ctx.speaker_modes, bank.modes.cpu().numpy()))
        return bank

    monkeypatch.setattr(base.LearningContext, "new_bank", observed)
    source_centers = tiny_agent.model.mode_centers.cpu().numpy().copy()
    for pose_modes in ("source", "speaker", "aligned"):
        tiny_agent.learn_speaker(
            f"{target.name}-{pose_modes}", target.train, strategy="finetune", holdout=0,
            iterations=2, batch_size=4, seed=3, pose_modes=pose_modes,
        )  # fmt: skip
    z = tiny_agent.stats.encode(target.train.windows().poses)
    (source_table, source_labels), (speaker_table, speaker_labels), (aligned, aligned_labels) = (
        built
    )
    assert source_table is None
    np.testing.assert_array_equal(source_labels, assign_modes(z, source_centers))
    expected = fit_modes(z, tiny_agent.model.config.num_modes, seed=3)
    np.testing.assert_allclose(speaker_table, expected)
    np.testing.assert_array_equal(speaker_labels, assign_modes(z, expected))
    # The speaker's own table spreads its frames over more modes than the source's does.
    assert len(np.unique(speaker_labels)) > len(np.unique(source_labels))
    # "aligned" is the same table, rows matched to the model's modes, and labels by it.
    np.testing.assert_allclose(aligned, align_modes(expected, source_centers))
    assert sorted(map(tuple, aligned.tolist())) == sorted(map(tuple, expected.tolist()))
    np.testing.assert_array_equal(aligned_labels, assign_modes(z, aligned))
    # The table only labels the windows: the model's own table is left as it was.
    np.testing.assert_array_equal(tiny_agent.model.mode_centers.cpu().numpy(), source_centers)


def test_pose_modes_setting_is_checked():
    with pytest.raises(ConfigError, match="pose_modes"):
        strategies.make_strategy("finetune", pose_modes="cluster")
