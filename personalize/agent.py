"""The Agent: one deployed gesture model that keeps learning speakers (SPEC 4, 9).

An agent owns the model (generator, discriminator, style encoder), the pose statistics, the
speaker registry, what each strategy kept of earlier speakers, and a version history. Every
change (pretraining, learning, importing or forgetting a speaker, a rollback) makes a new
version; the old ones stay loadable. An agent bound to a directory commits each version to disk
atomically under the directory's lock, so a crash or kill mid-learning leaves the previous
version intact.

This module holds the Agent and learning. The version history (snapshots, commits, restores)
is :mod:`personalize.versioning`; the speaker-pack format and the adapter-speaker methods are
:mod:`personalize.packs`.
"""

from __future__ import annotations

import copy
import json
import math
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

import numpy as np
import torch

from personalize.baselines import baseline_scores
from personalize.data.audio import audio_features
from personalize.data.experience import Experience
from personalize.data.poses import PoseStats
from personalize.errors import (
    AgentStorageError,
    ConfigError,
    DataError,
    DivergenceError,
    ForgettingWarning,
    PersonalizeError,
)
from personalize.evaluation import evaluate_model
from personalize.inference import generate_sequence
from personalize.matching import MotionLibrary, match_motion
from personalize.model import GestureModel
from personalize.model.adapters import AdaptedGenerator
from personalize.packs import SpeakerCard, SpeakerPacksMixin, read_pack
from personalize.registry import Registry, SpeakerRecord, validate_speaker_name
from personalize.training import LoopPlugin, check_finite_model
from personalize.versioning import AgentState, VersionStore

if TYPE_CHECKING:  # pragma: no cover
    from personalize.streaming import GestureStream
    from personalize.training import PretrainResult


@dataclass
class LearningReport:
    """What :meth:`Agent.learn_speaker` returns."""

    speaker: str
    strategy: str
    config: dict[str, Any]
    iterations: int
    seconds: float
    """Wall time of the strategy's training."""
    losses: dict[str, float]
    """Mean of each loss term over the last 10% of steps."""
    metrics: dict[str, float]
    """Held-out scores on the slice of the experience the strategy did not train on."""
    version: int
    memory_bytes: int
    history: list[dict[str, float]] = field(default_factory=list, repr=False)
    baselines: dict[str, dict[str, float]] = field(default_factory=dict)
    """Scores of the trivial baselines on the same held-out slice as ``metrics``
    (:func:`personalize.baselines.baseline_scores`: ``median``, ``retrieval``, ``source``,
    ``truth``); empty when nothing was held out."""
    not_rehearsed: list[str] = field(default_factory=list)
    """Earlier speakers whose shared weights this learning changed without rehearsing them
    (they may be forgotten; a :class:`~personalize.errors.ForgettingWarning` said so first)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (without the per-step history)."""
        return {k: v for k, v in self.__dict__.items() if k != "history"}


def _loss_summary(history: list[dict[str, float]]) -> dict[str, float]:
    if not history:
        return {}
    tail = history[-max(1, len(history) // 10) :]
    keys = {k for h in tail for k in h if k not in {"iteration", "d_step"}}
    return {k: float(np.mean([h[k] for h in tail if k in h])) for k in sorted(keys)}


SOURCE_KEEP_INPUTS_MINUTES = 2.0
"""Default minutes of each source speaker's input windows kept by :meth:`Agent.pretrain`: the
per-speaker size of the low-resource protocol (28 windows, SPEC 2.5), so that ``cdiffgan``
rehearses the source speakers as it rehearses every learned one. The benchmark passes 0, the
published protocol, which scores only the new speakers."""


def source_inputs_memory(experience: Experience, row: int, minutes: float, seed: int):
    """What ``Agent.pretrain(keep_inputs_minutes=...)`` keeps of a source speaker: the input
    windows (never poses) of a seeded ``minutes`` subset, as ``cdiffgan`` keeps of a speaker.

    A speaker with less than ``minutes`` of whole 64-frame windows keeps all of them."""
    from personalize.memory import SpeakerMemory

    try:
        experience = experience.subset(minutes=minutes, seed=seed)
    except DataError:  # fewer windows than asked for: keep every one
        pass
    return SpeakerMemory.of_experience(experience.speaker, row, "inputs", experience)


class Agent(SpeakerPacksMixin):
    """A personalized co-speech gesture generator.

    Create one with :meth:`pretrain` or :meth:`load`; teach it speakers with
    :meth:`learn_speaker`; make poses with :meth:`generate`. Adapter speakers move between
    agents as packs (``export_speaker``, ``import_speaker(s)``, ``blend_speakers``:
    :class:`~personalize.packs.SpeakerPacksMixin`).
    """

    pretrain_result: PretrainResult | None = None
    """What :meth:`pretrain` trained in this process (losses per step, validation scores);
    None for an agent made by :meth:`load` or the constructor: it is not stored."""

    def __init__(
        self,
        model: GestureModel,
        stats: PoseStats,
        registry: Registry,
        *,
        memory: dict | None = None,
        action: str = "create",
    ):
        self.model = model.eval()
        self.stats = stats
        self.registry = registry
        self.memory: dict[str, Any] = dict(memory or {})
        """What strategies kept of each speaker (name → SpeakerMemory)."""
        self.adapters: dict[str, Any] = {}
        """Private per-speaker adapters (name → SpeakerAdapter), for ``adapter`` speakers."""
        self._store = VersionStore()
        self._store.commit(self._state(), action)

    # -- construction -------------------------------------------------------------------
    @classmethod
    def pretrain(
        cls,
        train: Experience | Sequence[Experience],
        *,
        preset: str = "cpu",
        iterations: int | None = None,
        seed: int = 0,
        validation: Experience | Sequence[Experience] | None = None,
        device: str | torch.device | None = None,
        progress: bool | str = False,
        license: str = "",
        keep_inputs_minutes: float = SOURCE_KEEP_INPUTS_MINUTES,
        **settings,
    ) -> Agent:
        """Pretrain a source model on one or more high-resource speakers.

        Args:
            train: one experience per source speaker.
            preset: ``cpu`` (default, practical on 2 cores) or ``paper`` (published sizes).
            iterations: training iterations (default: the preset's schedule).
            seed: seeds everything; the same seed gives the same agent.
            validation: held-out data of the same speakers, scored into the registry.
            device: default CUDA when present, else CPU.
            progress: show a progress bar.
            license: license/consent note recorded for the source speakers.
            keep_inputs_minutes: keep this many minutes of each source speaker's *input*
                windows (audio/text features, never poses) as its memory, so that
                ``cdiffgan`` rehearses the source speakers too (all of them when a speaker
                has less). Default 2 (:data:`SOURCE_KEEP_INPUTS_MINUTES`, ≈ 3 MB per source
                speaker): an app's agent keeps its source speakers. 0 keeps nothing, as the
                published protocol (which scores only the new speakers) assumes and the
                benchmark sets; then ``cdiffgan`` forgets the source speakers
                (docs/results.md).
            **settings: ``batch_size``, ``lr`` or model-config overrides.

        Raises:
            ConfigError: for a setting out of bounds (iterations >= 1, a seed in
                0..2**32 - 1, ``personalize.training.pretrain_config``), before any data is
                touched.
            DivergenceError: when training stops being finite; no agent is made.
        """
        from personalize.training import pretrain, pretrain_config

        minutes = keep_inputs_minutes
        if isinstance(minutes, bool) or not (0 <= minutes < math.inf):  # NaN fails too
            raise ConfigError(f"keep_inputs_minutes must be a number >= 0, got {minutes!r}")
        loop_keys = ("batch_size", "lr", "adv_weight", "mixture")
        pretrain_config(  # every setting bounded before the data is touched
            preset=preset, iterations=iterations, seed=seed, min_iterations=1,
            **{k: settings[k] for k in loop_keys if k in settings},
        )  # fmt: skip

        result = pretrain(
            train, preset=preset, iterations=iterations, seed=seed, validation=validation,
            device=device, progress=progress, **settings,
        )  # fmt: skip
        experiences = [train] if isinstance(train, Experience) else list(train)
        memory = {}
        if keep_inputs_minutes > 0:
            memory = {
                exp.speaker: source_inputs_memory(exp, row, keep_inputs_minutes, seed)
                for row, exp in enumerate(experiences)
            }
        registry = Registry()
        for row, exp in enumerate(experiences):
            kept = memory.get(exp.speaker)
            registry.add(
                SpeakerRecord(
                    name=validate_speaker_name(exp.speaker),
                    row=row,
                    strategy="pretrain",
                    strategy_config={
                        "preset": preset,
                        "iterations": result.iterations,
                        "seed": seed,
                    },
                    data_seconds=exp.duration,
                    metrics=result.validation,
                    data_source=exp.source,
                    license=license,
                    memory_kind=kept.kind if kept else "nothing",
                    memory_bytes=kept.nbytes if kept else 0,
                )
            )
        agent = cls(result.model, result.stats, registry, memory=memory, action="pretrain")
        agent.pretrain_result = result
        return agent

    @classmethod
    def load(
        cls, path: str | Path, *, version: int | None = None, device: str | None = None
    ) -> Agent:
        """Load an agent directory (its current version, or ``version``).

        Raises:
            AgentStorageError: naming what is missing or corrupt.
        """
        store, manifest = VersionStore.open(path)
        record = manifest.version(version) if version is not None else manifest.current
        agent = cls.__new__(cls)
        agent._store = store
        agent._adopt(store.load(record, device, manifest))
        return agent

    # -- state and transactions ---------------------------------------------------------
    def _state(self) -> AgentState:
        return AgentState(self.model, self.stats, self.registry, self.memory, self.adapters)

    def _adopt(self, state: AgentState) -> None:
        self.model, self.stats, self.registry = state.model, state.stats, state.registry
        self.memory, self.adapters = state.memory, state.adapters

    @contextmanager
    def _transaction(self, action: str) -> Iterator[None]:
        """Change the agent in the ``with`` body, then commit it as a new version ``action``.

        If the body or the commit raises (an error, an interrupt, a commit refused because the
        directory changed on disk), the agent in memory is put back exactly as it was. The
        body gets private copies of ``registry``, ``memory`` and ``adapters`` to change in
        place; ``model`` and ``stats`` it must replace, never change in place (work on a clone).
        """
        before = self._state()
        self.registry = before.registry.model_copy(deep=True)
        self.memory, self.adapters = dict(before.memory), dict(before.adapters)
        try:
            yield
            self._store.commit(self._state(), action)
        except BaseException:
            self._adopt(before)
            raise

    # -- versions and storage -----------------------------------------------------------
    @property
    def path(self) -> Path | None:
        """The directory this agent commits to (None until saved or loaded)."""
        return self._store.path

    @path.setter
    def path(self, value: str | Path | None) -> None:
        self._store.path = None if value is None else Path(value)

    def save(self, path: str | Path) -> Path:
        """Write the agent (every version) to ``path`` and commit there from now on.

        Raises:
            AgentStorageError: if ``path`` already holds a different agent, or is this agent's
                own directory and another process committed to it since it was loaded (saving
                would drop that commit: load it again).
        """
        return self._store.save(path)

    @property
    def version(self) -> int:
        """The current version number."""
        return self._store.current.version

    @property
    def history(self) -> list[dict[str, Any]]:
        """Every version: number, time, action and speakers."""
        return self._store.history

    def rollback(self, version: int) -> None:
        """Make an earlier version current again (recorded as a new version).

        Raises:
            AgentStorageError: for an unknown or unreadable version, or a refused commit; the
                agent is then unchanged.
        """
        record = self._store.record(version)
        with self._transaction(f"rollback to {version}"):
            self._adopt(self._store.load(record, self.model.device))

    # -- speakers -----------------------------------------------------------------------
    @property
    def speakers(self) -> list[SpeakerRecord]:
        """Registry records in learning order."""
        return list(self.registry.speakers)

    def forget_speaker(self, name: str, *, erase: bool = False) -> None:
        """Remove a speaker: its registry entry, its kept memory, and its style row's values.

        The row is reset to the mean of the remaining rows so that no trace of the speaker's
        style stays in the table; other rows are unchanged. Earlier versions still hold the
        speaker (a rollback brings it back) unless ``erase``.

        Args:
            name: the speaker.
            erase: also rewrite every earlier version without the speaker (its registry
                record, memory, adapter and every style-table, latent and classifier row it
                ever had; its name in the history's actions becomes ``(erased)``), in the same
                atomic commit as the new version ``erase``, then remove the files no version
                needs (:meth:`gc`). Version numbers and every other speaker stay as they were.
                A speaker only earlier versions hold can be erased too.

        Raises:
            UnknownSpeakerError: for a speaker the agent does not know (with ``erase``: that
                no version holds).
            ConfigError: with ``erase``, if another speaker was blended from this one.
            AgentStorageError: if the commit is refused; the agent is then unchanged.
        """
        if erase:
            self._erase_speaker(name)
            return
        record = self.registry.get(name)
        with self._transaction(f"forget {name}"):
            self.registry.remove(name)
            self.memory.pop(name, None)
            self.adapters.pop(name, None)
            rows = [s.row for s in self.registry.speakers]
            work = copy.deepcopy(self.model)  # a copy, not a clone: no random initialization
            with torch.no_grad():
                table = work.generator.style.weight
                table[record.row] = table[rows].mean(0) if rows else 0.0
            self.model = work

    def _erase_speaker(self, name: str) -> None:
        """``forget_speaker(name, erase=True)``: see there."""
        from personalize.versioning import reset_speaker_rows, speaker_rows

        ever = speaker_rows(self._store.versions, name)
        with self._store.erasing(name), self._transaction("erase"):
            self.registry.speakers = [s for s in self.registry.speakers if s.name != name]
            self.memory.pop(name, None)
            self.adapters.pop(name, None)
            keep = [s.row for s in self.registry.speakers]
            work = copy.deepcopy(self.model)  # a copy, not a clone: no random initialization
            reset_speaker_rows(work.state_dict(), sorted(ever - set(keep)), keep)
            self.model = work

    def gc(self) -> dict[str, Any]:
        """Remove what no version needs: temporary files left by killed writes, blobs and
        version files no version refers to (under the directory's lock). Never removes
        anything a version refers to.

        Returns:
            ``{"removed": count, "bytes": total size, "paths": [...]}``.

        Raises:
            AgentStorageError: if the directory is corrupt (nothing is removed) or locked.
        """
        return self._store.gc().to_dict()

    def _row(self, speaker: str) -> int:
        return self.registry.get(speaker).row

    # -- learning -----------------------------------------------------------------------
    def learn_speaker(
        self,
        name: str,
        experience: Experience,
        strategy: str = "cdiffgan",
        *,
        replace: bool = False,
        holdout: float = 0.2,
        progress: bool | str = False,
        license: str = "",
        plugins: Sequence[LoopPlugin] = (),
        data_quality: Sequence[dict[str, Any]] = (),
        **config,
    ) -> LearningReport:
        """Learn a new speaker from an experience, transactionally.

        A slice of ``holdout`` of the experience's windows is kept out of training and scored
        afterwards. Until the new version is complete nothing of the agent changes; an
        exception or interrupt leaves it exactly as it was.

        Args:
            name: the new speaker's name.
            experience: the speaker's paired data (about 2 minutes in the low-resource setting).
            strategy: a registered strategy name (see ``personalize strategies``).
            replace: learn again a speaker already known.
            holdout: fraction of the experience kept out for the report's metrics (0 to
                train on everything and skip the metrics).
            progress: show a progress bar.
            license: license/consent note for the speaker's data.
            plugins: loop plugins run with the strategy's training loops (e.g. logging).
            data_quality: quality reports of extracted data (one dict per source file, e.g.
                :class:`~personalize.data.video.VideoQuality` dumps), kept in the registry.
            **config: the strategy's settings (e.g. ``iterations=300``), each bounded
                (docs/strategies.md) and checked before anything else.

        Returns:
            A :class:`LearningReport`.

        Raises:
            ConfigError: for a bad setting (naming it and its bound), checked first, or a
                known name without ``replace``.
            DivergenceError: when training stops being finite (a loss, a gradient or a
                weight is NaN or infinite); nothing is committed.
        """
        from personalize import strategies
        from personalize.strategies.base import LearningContext

        # Settings first (every bound, ConfigError naming the setting), before anything of the
        # experience or the model is touched.
        plugin = strategies.make_strategy(strategy, **config)
        if isinstance(holdout, bool) or not (0 <= holdout < 1):  # NaN fails the comparison
            raise ConfigError(f"holdout must be a fraction in [0, 1), got {holdout!r}")
        validate_speaker_name(name)
        if name in self.registry and not replace:
            raise ConfigError(
                f"speaker {name!r} already exists; pass replace=True (--replace) to learn again"
            )
        if name not in self.registry:
            self.registry.check_new_name(name)  # a look-alike of a known name, before training
        if not isinstance(experience, Experience):
            raise DataError(f"experience must be an Experience, got {type(experience).__name__}")
        text_dim = self.model.config.text_dim
        if (text_dim > 0) != experience.has_text or (text_dim and experience.text_dim != text_dim):
            raise DataError(
                f"the model expects text features of size {text_dim} but the experience has "
                f"{experience.text_dim}"
            )
        if holdout > 0:
            train, held_out = experience.split(holdout, seed=plugin.config.seed)
        else:
            train, held_out = experience, None
        if train.num_windows() == 0:
            raise DataError(f"experience of {name!r} has no complete 64-frame window to train on")

        work = self.model.clone()
        previous = self.model.clone().eval()
        for p in previous.parameters():
            p.requires_grad_(False)
        old_rows = [s.row for s in self.registry.speakers if s.name != name]
        row = work.add_speaker("mean")
        train = Experience(name, train.clips, source=train.source)
        ctx = LearningContext(
            model=work,
            previous=previous,
            stats=self.stats,
            experience=train,
            speaker=name,
            row=row,
            old_rows=old_rows,
            memory={k: v for k, v in self.memory.items() if k != name},
            device=work.device,
            progress=progress if progress is not True else f"learning {name} ({strategy})",
            plugins=list(plugins),
            adapters={k: v for k, v in self.adapters.items() if k != name},
            pose_modes=plugin.config.pose_modes,
            seed=plugin.config.seed,
        )
        not_rehearsed = self._not_rehearsed(plugin, ctx)
        if not_rehearsed:
            warnings.warn(
                f"learning {name!r} with {strategy} changes the shared weights without "
                f"rehearsing {', '.join(map(repr, not_rehearsed))}: they may be forgotten "
                "(docs/strategies.md, 'What each strategy rehearses')",
                ForgettingWarning,
                stacklevel=2,
            )
        start = time.perf_counter()
        try:
            outcome = plugin.learn(ctx)
            adapter = outcome.adapter
            # The loop checked what it trained; strategies may also write weights outside it
            # (MineGAN's latent row), so the whole result is checked before anything commits.
            extra = [adapter] if adapter is not None else []
            check_finite_model(work, f"the model learned for {name!r}", *extra)
        except DivergenceError as error:
            raise DivergenceError(
                f"learning {name!r} with {strategy} failed: {error}; nothing was committed "
                f"(the agent is still at version {self.version})"
            ) from None
        seconds = time.perf_counter() - start
        work.eval()
        gen = AdaptedGenerator(work.generator, adapter) if adapter is not None else None
        scores, baselines = {}, {}
        if held_out is not None:
            scores = evaluate_model(work, self.stats, held_out, row, gen)
            held_out = Experience(name, held_out.clips, source=held_out.source)
            try:
                baselines = baseline_scores(train, held_out, self.stats, source=self)
            except AgentStorageError:  # the source version is unreadable: the rest still
                baselines = baseline_scores(train, held_out, self.stats)

        # Everything below only swaps in finished objects: the commit is the last step.
        kept = outcome.memory.get(name)
        with self._transaction(f"learn {name}"):
            self.registry.add(
                SpeakerRecord(
                    name=name,
                    row=row,
                    strategy=strategy,
                    strategy_config=plugin.config.model_dump(mode="json"),
                    data_seconds=experience.duration,
                    metrics=scores,
                    memory_kind=kept.kind if kept else "nothing",
                    memory_bytes=kept.nbytes if kept else 0,
                    adapter_bytes=adapter.nbytes if adapter is not None else 0,
                    data_source=experience.source,
                    license=license,
                    data_quality=[dict(q) for q in data_quality],
                ),
                replace=replace,
            )
            for record in self.registry.speakers:  # replay buffers may shrink older memories
                m = outcome.memory.get(record.name)
                record.memory_bytes = m.nbytes if m else 0
                record.memory_kind = m.kind if m else "nothing"
            self.model, self.memory = work, dict(outcome.memory)
            self.adapters.pop(name, None)
            if adapter is not None:
                self.adapters[name] = adapter
        return LearningReport(
            speaker=name,
            strategy=strategy,
            config=plugin.config.model_dump(mode="json"),
            iterations=outcome.iterations,
            seconds=seconds,
            losses=_loss_summary(outcome.history),
            metrics=scores,
            version=self.version,
            memory_bytes=sum(m.nbytes for m in self.memory.values()),
            history=outcome.history,
            baselines=baselines,
            not_rehearsed=not_rehearsed,
        )

    def _not_rehearsed(self, plugin, ctx) -> list[str]:
        """Known speakers (other than the one being learned) that learning with ``plugin``
        puts at risk: the strategy changes the shared weights and does not rehearse them.
        Adapter speakers always are: their adapters are deltas on the weights that change,
        and no strategy rehearses an adapter's output."""
        if not plugin.trains_shared_weights:
            return []
        rehearsed = plugin.rehearsed_rows(ctx)
        return [
            s.name
            for s in self.registry.speakers
            if s.name != ctx.speaker and (s.name in ctx.adapters or s.row not in rehearsed)
        ]

    # -- generation and evaluation ------------------------------------------------------
    def stream(self, speaker: str, **settings: Any) -> GestureStream:
        """A live stream of ``speaker``'s gestures: push audio chunks, get pose frames.

        See :class:`~personalize.streaming.GestureStream` for the settings (``sample_rate``,
        ``latency="live"|"offline"``, ``hop``, ``fade``, ``normalized``) and the lookahead
        each gives.

        Raises:
            UnknownSpeakerError: ``speaker`` is not known to the agent.
        """
        from personalize.streaming import GestureStream

        return GestureStream.from_agent(self, speaker, **settings)

    def generate(
        self,
        audio: str | Path | np.ndarray | None = None,
        speaker: str | None = None,
        *,
        sample_rate: int | None = None,
        features: np.ndarray | None = None,
        text: np.ndarray | None = None,
        normalized: bool = False,
        motion_library: MotionLibrary | None = None,
    ) -> np.ndarray:
        """Generate the speaker's gestures for a piece of speech.

        Args:
            audio: a file path (wav/flac/mp3/ogg) or a waveform array (then ``sample_rate``).
            speaker: a known speaker name.
            sample_rate: the array's sample rate in Hz.
            features: precomputed ``(T_a, 64)`` log_mel_400 features instead of ``audio``.
            text: ``(T, D)`` text features at 15 fps when the model has a text stream.
            normalized: return ``(T, 96)`` z-normalized model vectors instead of poses.
            motion_library: the speaker's recorded motion
                (:meth:`personalize.matching.MotionLibrary.from_experience` of their training
                data): snap the generated motion to it (:func:`personalize.matching.match_motion`,
                off by default; the agent keeps no speaker's poses).

        Returns:
            ``(T, 52, 2)`` poses at 15 fps in pose units (neck at the origin, shoulder 167),
            or ``(T, 96)`` when ``normalized``.

        Raises:
            UnknownSpeakerError, AudioError: on an unknown speaker or unusable audio.
            ConfigError: a motion library of another speaker.
            DataError: speech shorter than one motion-matching segment.
        """
        if speaker is None:
            raise ConfigError("generate needs speaker=; known: " + ", ".join(self.registry.names()))
        row = self._row(speaker)
        if (audio is None) == (features is None):
            raise ConfigError("pass exactly one of audio or features")
        if motion_library is not None:
            motion_library.check_speaker(speaker)
        if features is None:
            features = audio_features(audio, sample_rate)
        poses = generate_sequence(
            self.model, self.stats, features, row, text, self.generator_for(speaker)
        )
        if motion_library is not None:
            poses = match_motion(poses, motion_library, audio=features)
        return self.stats.encode(poses) if normalized else poses

    @overload
    def evaluate(
        self,
        experience: Experience,
        speaker: str | None = None,
        *,
        baselines: None = None,
        motion_library: MotionLibrary | None = None,
    ) -> dict[str, float]: ...

    @overload
    def evaluate(
        self,
        experience: Experience,
        speaker: str | None = None,
        *,
        baselines: Experience,
        motion_library: MotionLibrary | None = None,
    ) -> dict[str, dict[str, float]]: ...

    def evaluate(self, experience, speaker=None, *, baselines=None, motion_library=None):
        """Score the agent on a speaker's held-out data, optionally beside the baselines.

        Args:
            experience: the speaker's held-out data.
            speaker: a known speaker (default: ``experience.speaker``).
            baselines: the speaker's *training* data, optional. The agent keeps no speaker's
                poses, so the ``median`` and ``retrieval`` baselines need them passed in (e.g.
                the train split of a data folder); ``source`` is the agent as pretrained.
            motion_library: score the model's poses after motion matching against the
                speaker's recordings, as :meth:`generate` makes them with it (the baselines
                are not matched).

        Returns:
            Without ``baselines``: the model's scores
            (:data:`personalize.evaluation.SCORE_KEYS`: ``pck``, ``l1``, ``fid``,
            ``w1_speed``, ``w1_accel``, ``bc``, ``diversity``, ``grounding_pck``,
            ``grounding_bc``). With ``baselines``: a score table ``{"model": scores,
            "median": ..., "retrieval": ..., "source": ..., "truth": ...}``
            (:func:`personalize.baselines.baseline_scores`).

        Raises:
            UnknownSpeakerError: for a speaker the agent does not know.
            ConfigError: a motion library of another speaker.
            DataError: if the data has no 64-frame window to score.
        """
        name = speaker or experience.speaker
        row = self._row(name)
        if motion_library is not None:
            motion_library.check_speaker(name)
        scores = evaluate_model(
            self.model, self.stats, experience, row, self.generator_for(name), motion_library
        )
        if baselines is None:
            return scores
        test = Experience(name, experience.clips, source=experience.source)
        return {"model": scores, **baseline_scores(baselines, test, self.stats, source=self)}

    def rescore(self, tests: Mapping[str, Experience]) -> dict[str, dict[str, float]]:
        """Score speakers again on held-out data and store the scores, as a new version.

        A speaker's registry scores are those of learning time until it is re-scored, and the
        agent keeps no speaker's poses, so the held-out data is passed in. Each speaker is
        scored as :meth:`evaluate` scores it; then their records' ``metrics`` and
        ``scored_at`` change in one commit (action ``rescore NAME, ...``, atomic where the
        agent is saved); nothing else changes. An error leaves the agent as it was.

        Args:
            tests: speaker name → that speaker's held-out data.

        Returns:
            speaker name → its new scores (:data:`personalize.evaluation.SCORE_KEYS`).

        Raises:
            ConfigError: ``tests`` is empty.
            UnknownSpeakerError: a speaker the agent does not know (before anything is scored).
            DataError: data without a 64-frame window to score (nothing is stored).
        """
        if not tests:
            raise ConfigError("rescore needs the held-out data of at least one speaker")
        for name in tests:
            self.registry.get(name)
        scores = {name: self.evaluate(exp, speaker=name) for name, exp in tests.items()}
        now = datetime.now(UTC).isoformat()
        with self._transaction(f"rescore {', '.join(scores)}"):
            for record in self.registry.speakers:
                if record.name in scores:
                    record.metrics = scores[record.name]
                    record.scored_at = now
        return scores

    def source_model(self, speaker: str | None = None) -> tuple[GestureModel, int]:
        """The unadapted source model and the style row it generates ``speaker`` with.

        The model is the agent's first version (as pretrained), loaded from its stored weights
        (cached). The row is the speaker's own when it is a source speaker, else the first
        source speaker's: what the agent generated before it learned anything new.

        Returns:
            ``(GestureModel in eval mode, style row)``.

        Raises:
            AgentStorageError: if the first version's weights are no longer available (an
                agent detached from its directory after learning).
        """
        registry = self._store.versions[0].registry
        row = registry.get(speaker).row if speaker in registry else registry.speakers[0].row
        return self._store.source_model(self.model), row

    def generator_for(self, speaker: str) -> torch.nn.Module | None:
        """The generator override for one speaker: its adapter over the shared generator, or
        None when the speaker lives in the shared weights (then use ``model.generator``)."""
        adapter = self.adapters.get(speaker)
        return AdaptedGenerator(self.model.generator, adapter) if adapter is not None else None

    def __repr__(self) -> str:
        where = f", path={str(self.path)!r}" if self.path else ""
        return (
            f"Agent(preset={self.model.config.preset!r}, speakers={self.registry.names()}, "
            f"version={self.version}{where})"
        )

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly summary (for ``personalize speakers --json``)."""
        return json.loads(
            json.dumps(
                {
                    "version": self.version,
                    "preset": self.model.config.preset,
                    "speakers": [s.model_dump(mode="json") for s in self.registry.speakers],
                }
            )
        )


__all__ = ["Agent", "LearningReport", "PersonalizeError", "SpeakerCard", "read_pack"]
