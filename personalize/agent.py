"""The Agent: one deployed gesture model that keeps learning speakers (SPEC 4, 9).

An agent owns the model (generator, discriminator, style encoder), the pose statistics, the
speaker registry, what each strategy kept of earlier speakers, and a version history. Every
change (pretraining, learning or forgetting a speaker, a rollback) makes a new version; the old
ones stay loadable. An agent bound to a directory commits each version to disk atomically under
the directory's lock, so a crash or kill mid-learning leaves the previous version intact.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, overload

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from personalize import __version__
from personalize.baselines import baseline_scores
from personalize.data.audio import audio_features
from personalize.data.experience import Experience
from personalize.data.poses import PoseStats
from personalize.errors import AgentStorageError, ConfigError, DataError, PersonalizeError
from personalize.evaluation import evaluate_model
from personalize.inference import generate_sequence
from personalize.model import GestureModel, ModelConfig, default_device
from personalize.model.adapters import AdaptedGenerator, SpeakerAdapter, base_fingerprint
from personalize.registry import Registry, SpeakerRecord, validate_speaker_name
from personalize.storage import (
    BLOBS,
    Manifest,
    VersionRecord,
    agent_lock,
    read_blob,
    read_manifest,
    sha256_bytes,
    write_blob,
    write_manifest,
)
from personalize.training import LoopPlugin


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

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (without the per-step history)."""
        return {k: v for k, v in self.__dict__.items() if k != "history"}


def _tensor_bytes(tensors: dict[str, torch.Tensor | np.ndarray]) -> bytes:
    as_torch = {
        k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
        .detach()
        .cpu()
        .contiguous()
        for k, v in tensors.items()
    }
    return save_safetensors(as_torch)


def _read_tensors(data: bytes, what: str) -> dict[str, torch.Tensor]:
    try:
        return load_safetensors(data)
    except Exception as err:  # noqa: BLE001 - safetensors raises several types
        raise AgentStorageError(f"{what} is not a valid safetensors file: {err}") from None


class SpeakerCard(BaseModel):
    """The JSON card of a speaker pack."""

    model_config = ConfigDict(extra="forbid")

    format: str = "personalize-speaker-pack"
    format_version: int = 1
    speaker: str
    base_fingerprint: str
    rank: int
    blocks: list[str]
    alpha: float
    data_seconds: float = 0.0
    metrics: dict[str, float] = Field(default_factory=dict)
    license: str = ""
    data_source: str = ""
    learned_at: str = ""
    strategy_config: dict[str, Any] = Field(default_factory=dict)


def read_pack(path: str | Path) -> tuple[SpeakerCard, dict[str, torch.Tensor]]:
    """The card and tensors of a speaker pack (never unpickles).

    Raises:
        AgentStorageError: for a missing, corrupt or foreign file.
    """
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise AgentStorageError(f"speaker pack {str(path)!r} does not exist")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # noqa: BLE001 - safetensors raises several types
        raise AgentStorageError(f"{path} is not a safetensors speaker pack: {err}") from None
    if "personalize.card" not in meta:
        raise AgentStorageError(f"{path} has no speaker card; it is not a personalize pack")
    try:
        card = SpeakerCard.model_validate_json(meta["personalize.card"])
    except ValueError as err:
        raise AgentStorageError(f"{path} has an invalid speaker card: {err}") from None
    return card, tensors


def _adapter_from(generator, record, tensors):
    cfg = record.strategy_config
    return SpeakerAdapter.from_tensors(
        generator, record.row, tensors, int(cfg["rank"]), list(cfg["blocks"]), float(cfg["alpha"])
    ).eval()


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
    from strategies.base import SpeakerMemory

    try:
        experience = experience.subset(minutes=minutes, seed=seed)
    except DataError:  # fewer windows than asked for: keep every one
        pass
    return SpeakerMemory.of_experience(experience.speaker, row, "inputs", experience)


class Agent:
    """A personalized co-speech gesture generator.

    Create one with :meth:`pretrain` or :meth:`load`; teach it speakers with
    :meth:`learn_speaker`; make poses with :meth:`generate`.
    """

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
        self.path: Path | None = None
        """The directory this agent commits to (None until saved or loaded)."""
        self._versions: list[VersionRecord] = []
        self._pending: dict[str, bytes] = {}
        self._source_cache: tuple[str, GestureModel] | None = None
        self._commit(action)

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
        """
        if not math.isfinite(keep_inputs_minutes) or keep_inputs_minutes < 0:
            raise ConfigError(f"keep_inputs_minutes must be >= 0, got {keep_inputs_minutes}")
        from personalize.training import pretrain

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
        root = Path(path)
        manifest = read_manifest(root)
        record = manifest.version(version) if version is not None else manifest.current
        agent = cls.__new__(cls)
        agent.path = root
        agent._versions = list(manifest.versions)
        agent._pending = {}
        agent._source_cache = None
        agent._restore(record, lambda name: read_blob(root, name, manifest), device)
        return agent

    def _restore(self, record: VersionRecord, fetch, device: str | None = None) -> None:
        from strategies.base import SpeakerMemory

        try:
            config = ModelConfig.model_validate(record.config)
        except ValueError as err:
            raise AgentStorageError(
                f"version {record.version} has an invalid config: {err}"
            ) from None
        tensors = _read_tensors(fetch(record.weights), f"weights of version {record.version}")
        model = GestureModel.from_config_and_tensors(config, tensors, f"{BLOBS}/{record.weights}")
        stats_t = _read_tensors(fetch(record.stats), "pose statistics")
        self.stats = PoseStats.from_tensors({k: v.numpy() for k, v in stats_t.items()})
        self.model = model.to(device or default_device()).eval()
        self.registry = record.registry.model_copy(deep=True)
        self.memory = {}
        for name, blob in record.memory.items():
            spk = self.registry.get(name)
            tensors = _read_tensors(fetch(blob), f"memory of {name}")
            arrays = {k: v.numpy() for k, v in tensors.items()}
            self.memory[name] = SpeakerMemory(name, spk.row, spk.memory_kind, arrays)
        self.adapters = {}
        for name, blob in record.adapters.items():
            spk = self.registry.get(name)
            tensors = _read_tensors(fetch(blob), f"adapter of {name}")
            self.adapters[name] = _adapter_from(self.model.generator, spk, tensors)

    # -- versions and storage -----------------------------------------------------------
    def _fetch(self, name: str) -> bytes:
        if name in self._pending:
            return self._pending[name]
        if self.path is not None:
            return read_blob(self.path, name, read_manifest(self.path))
        raise AgentStorageError(f"blob {name} is not available")

    def _snapshot(self, action: str) -> tuple[VersionRecord, dict[str, bytes]]:
        blobs: dict[str, bytes] = {}

        def put(data: bytes) -> str:
            name = f"{sha256_bytes(data)}.safetensors"
            blobs[name] = data
            return name

        weights = put(_tensor_bytes(self.model.state_tensors()))
        stats = put(_tensor_bytes(self.stats.to_tensors()))
        memory = {name: put(_tensor_bytes(m.tensors)) for name, m in self.memory.items()}
        adapters = {name: put(_tensor_bytes(a.tensors())) for name, a in self.adapters.items()}
        record = VersionRecord(
            version=(self._versions[-1].version + 1) if self._versions else 1,
            created=datetime.now(UTC).isoformat(),
            action=action,
            config=self.model.config.model_dump(mode="json"),
            weights=weights,
            stats=stats,
            memory=memory,
            adapters=adapters,
            registry=self.registry.model_copy(deep=True),
        )
        return record, blobs

    def _commit(self, action: str) -> None:
        record, blobs = self._snapshot(action)
        if self.path is None:
            self._pending.update(blobs)
            self._versions.append(record)
            return
        with agent_lock(self.path):
            on_disk = read_manifest(self.path)
            if on_disk.current.version != self._versions[-1].version:
                raise AgentStorageError(
                    f"agent {str(self.path)!r} changed on disk (now version "
                    f"{on_disk.current.version}, this copy has {self._versions[-1].version}); "
                    "load it again and retry"
                )
            self._write(self.path, on_disk, record, blobs)

    def _write(
        self, root: Path, manifest: Manifest | None, record: VersionRecord, blobs: dict[str, bytes]
    ) -> None:
        checksums = dict(manifest.checksums) if manifest else {}
        for data in blobs.values():
            name, digest = write_blob(root, data)
            checksums[name] = digest
        versions = list(manifest.versions) if manifest else list(self._versions[:-1])
        versions.append(record)
        write_manifest(
            root,
            Manifest(library_version=__version__, versions=versions, checksums=checksums),
        )
        self._versions = versions

    def save(self, path: str | Path) -> Path:
        """Write the agent (every version) to ``path`` and commit there from now on.

        Raises:
            AgentStorageError: if ``path`` already holds a different agent.
        """
        root = Path(path)
        with agent_lock(root):
            if (root / "manifest.json").exists() and root != self.path:
                existing = read_manifest(root)
                if existing.current.weights != self._versions[-1].weights:
                    raise AgentStorageError(
                        f"{str(root)!r} already holds another agent; choose an empty directory"
                    )
            checksums: dict[str, str] = {}
            for record in self._versions:
                names = [
                    record.weights, record.stats, *record.memory.values(),
                    *record.adapters.values(),
                ]  # fmt: skip
                for name in names:
                    name_on_disk, digest = write_blob(root, self._fetch(name))
                    checksums[name_on_disk] = digest
            write_manifest(
                root,
                Manifest(library_version=__version__, versions=self._versions, checksums=checksums),
            )
        self.path = root
        self._pending.clear()
        return root

    @property
    def version(self) -> int:
        """The current version number."""
        return self._versions[-1].version

    @property
    def history(self) -> list[dict[str, Any]]:
        """Every version: number, time, action and speakers."""
        return [
            {
                "version": v.version,
                "created": v.created,
                "action": v.action,
                "speakers": v.registry.names(),
            }
            for v in self._versions
        ]

    def rollback(self, version: int) -> None:
        """Make an earlier version current again (recorded as a new version)."""
        record = next((v for v in self._versions if v.version == version), None)
        if record is None:
            known = [v.version for v in self._versions]
            raise AgentStorageError(f"version {version} does not exist; versions are {known}")
        self._restore(record, self._fetch, str(self.model.device))
        self._commit(f"rollback to {version}")

    # -- speakers -----------------------------------------------------------------------
    @property
    def speakers(self) -> list[SpeakerRecord]:
        """Registry records in learning order."""
        return list(self.registry.speakers)

    def forget_speaker(self, name: str) -> None:
        """Remove a speaker: its registry entry, its kept memory, and its style row's values.

        The row is reset to the mean of the remaining rows so that no trace of the speaker's
        style stays in the table; other rows are unchanged.
        """
        record = self.registry.get(name)
        self.registry.remove(name)
        self.memory.pop(name, None)
        self.adapters.pop(name, None)
        rows = [s.row for s in self.registry.speakers]
        with torch.no_grad():
            table = self.model.generator.style.weight
            table[record.row] = table[rows].mean(0) if rows else 0.0
        self._commit(f"forget {name}")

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
            **config: the strategy's settings (e.g. ``iterations=300``).

        Returns:
            A :class:`LearningReport`.
        """
        import strategies
        from strategies.base import LearningContext

        validate_speaker_name(name)
        if name in self.registry and not replace:
            raise ConfigError(
                f"speaker {name!r} already exists; pass replace=True (--replace) to learn again"
            )
        if not isinstance(experience, Experience):
            raise DataError(f"experience must be an Experience, got {type(experience).__name__}")
        plugin = strategies.make_strategy(strategy, **config)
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
        )
        start = time.perf_counter()
        outcome = plugin.learn(ctx)
        seconds = time.perf_counter() - start
        work.eval()
        adapter = outcome.adapter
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
        registry = self.registry.model_copy(deep=True)
        kept = outcome.memory.get(name)
        registry.add(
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
            ),
            replace=replace,
        )
        for record in registry.speakers:  # replay buffers may shrink older memories
            m = outcome.memory.get(record.name)
            record.memory_bytes = m.nbytes if m else 0
            record.memory_kind = m.kind if m else "nothing"
        adapters = {k: v for k, v in self.adapters.items() if k != name}
        if adapter is not None:
            adapters[name] = adapter
        old = (self.model, self.registry, self.memory, self.adapters)
        self.model, self.registry, self.memory = work, registry, dict(outcome.memory)
        self.adapters = adapters
        try:
            self._commit(f"learn {name}")
        except BaseException:
            self.model, self.registry, self.memory, self.adapters = old
            raise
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
        )

    # -- generation and evaluation ------------------------------------------------------
    def generate(
        self,
        audio: str | Path | np.ndarray | None = None,
        speaker: str | None = None,
        *,
        sample_rate: int | None = None,
        features: np.ndarray | None = None,
        text: np.ndarray | None = None,
        normalized: bool = False,
    ) -> np.ndarray:
        """Generate the speaker's gestures for a piece of speech.

        Args:
            audio: a file path (wav/flac/mp3/ogg) or a waveform array (then ``sample_rate``).
            speaker: a known speaker name.
            sample_rate: the array's sample rate in Hz.
            features: precomputed ``(T_a, 64)`` log_mel_400 features instead of ``audio``.
            text: ``(T, D)`` text features at 15 fps when the model has a text stream.
            normalized: return ``(T, 96)`` z-normalized model vectors instead of poses.

        Returns:
            ``(T, 52, 2)`` poses at 15 fps in pose units (neck at the origin, shoulder 167),
            or ``(T, 96)`` when ``normalized``.

        Raises:
            UnknownSpeakerError, AudioError: on an unknown speaker or unusable audio.
        """
        if speaker is None:
            raise ConfigError("generate needs speaker=; known: " + ", ".join(self.registry.names()))
        row = self._row(speaker)
        if (audio is None) == (features is None):
            raise ConfigError("pass exactly one of audio or features")
        if features is None:
            features = audio_features(audio, sample_rate)
        poses = generate_sequence(
            self.model, self.stats, features, row, text, self.generator_for(speaker)
        )
        return self.stats.encode(poses) if normalized else poses

    @overload
    def evaluate(
        self, experience: Experience, speaker: str | None = None, *, baselines: None = None
    ) -> dict[str, float]: ...

    @overload
    def evaluate(
        self, experience: Experience, speaker: str | None = None, *, baselines: Experience
    ) -> dict[str, dict[str, float]]: ...

    def evaluate(self, experience, speaker=None, *, baselines=None):
        """Score the agent on a speaker's held-out data, optionally beside the baselines.

        Args:
            experience: the speaker's held-out data.
            speaker: a known speaker (default: ``experience.speaker``).
            baselines: the speaker's *training* data, optional. The agent keeps no speaker's
                poses, so the ``median`` and ``retrieval`` baselines need them passed in (e.g.
                the train split of a data folder); ``source`` is the agent as pretrained.

        Returns:
            Without ``baselines``: the model's scores
            (:data:`personalize.evaluation.SCORE_KEYS`: ``pck``, ``l1``, ``fid``,
            ``w1_speed``, ``w1_accel``, ``bc``, ``diversity``, ``grounding_pck``,
            ``grounding_bc``). With ``baselines``: a score table ``{"model": scores,
            "median": ..., "retrieval": ..., "source": ..., "truth": ...}``
            (:func:`personalize.baselines.baseline_scores`).

        Raises:
            UnknownSpeakerError: for a speaker the agent does not know.
            DataError: if the data has no 64-frame window to score.
        """
        name = speaker or experience.speaker
        scores = evaluate_model(
            self.model, self.stats, experience, self._row(name), self.generator_for(name)
        )
        if baselines is None:
            return scores
        test = Experience(name, experience.clips, source=experience.source)
        return {"model": scores, **baseline_scores(baselines, test, self.stats, source=self)}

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
        first = self._versions[0]
        if self._source_cache is None or self._source_cache[0] != first.weights:
            if first.weights == self._versions[-1].weights:  # nothing learned yet
                model = self.model.clone()
            else:
                config = ModelConfig.model_validate(first.config)
                data = self._fetch(first.weights)
                tensors = _read_tensors(data, "weights of the source version")
                model = GestureModel.from_config_and_tensors(
                    config, tensors, f"{BLOBS}/{first.weights}"
                )
            self._source_cache = (first.weights, model.to(self.model.device).eval())
        registry = first.registry
        row = registry.get(speaker).row if speaker in registry else registry.speakers[0].row
        return self._source_cache[1], row

    def generator_for(self, speaker: str) -> torch.nn.Module | None:
        """The generator override for one speaker: its adapter over the shared generator, or
        None when the speaker lives in the shared weights (then use ``model.generator``)."""
        adapter = self.adapters.get(speaker)
        return AdaptedGenerator(self.model.generator, adapter) if adapter is not None else None

    # -- speaker packs (adapter speakers) -----------------------------------------------
    def export_speaker(self, name: str, path: str | Path) -> Path:
        """Write an adapter speaker as a pack: one safetensors file with a JSON card.

        The card (in the file's metadata) names the speaker, the base-model fingerprint, the
        rank and blocks, the data duration, the metrics and the licence/consent note.

        Raises:
            ConfigError: if the speaker was not learned with the ``adapter`` strategy.
        """
        record = self.registry.get(name)
        adapter = self.adapters.get(name)
        if adapter is None:
            raise ConfigError(
                f"speaker {name!r} lives in the shared weights ({record.strategy}); only "
                "speakers learned with strategy='adapter' can be exported as packs"
            )
        card = SpeakerCard(
            speaker=name,
            base_fingerprint=base_fingerprint(self.model.generator),
            rank=adapter.rank,
            blocks=adapter.blocks,
            alpha=adapter.alpha,
            data_seconds=record.data_seconds,
            metrics=record.metrics,
            license=record.license,
            data_source=record.data_source,
            learned_at=record.learned_at,
            strategy_config=record.strategy_config,
        )
        path = Path(path)
        tensors = {k: v for k, v in adapter.tensors().items()}
        data = save_safetensors(tensors, metadata={"personalize.card": card.model_dump_json()})
        from personalize.storage import atomic_write

        atomic_write(path, data)
        return path

    def import_speaker(
        self, path: str | Path, *, name: str | None = None, replace: bool = False
    ) -> SpeakerRecord:
        """Add the speaker of a pack made by :meth:`export_speaker` for the same base model.

        Raises:
            AgentStorageError: if the file is not a valid pack.
            ConfigError: if the pack was made for another base model, or the name is taken.
        """
        card, tensors = read_pack(path)
        mine = base_fingerprint(self.model.generator)
        if card.base_fingerprint != mine:
            raise ConfigError(
                f"pack {str(path)!r} was made for another base model (fingerprint "
                f"{card.base_fingerprint[:12]}…, this agent's base is {mine[:12]}…); "
                "import it into an agent that shares its source model"
            )
        name = validate_speaker_name(name or card.speaker)
        if name in self.registry and not replace:
            raise ConfigError(f"speaker {name!r} already exists; pass replace=True (--replace)")
        work = self.model.clone()
        row = work.add_speaker("mean")
        try:
            adapter = SpeakerAdapter.from_tensors(
                work.generator, row, tensors, card.rank, card.blocks, card.alpha
            )
        except ConfigError as err:
            raise AgentStorageError(f"pack {str(path)!r} does not fit this model: {err}") from None
        record = SpeakerRecord(
            name=name, row=row, strategy="adapter", strategy_config=card.strategy_config,
            data_seconds=card.data_seconds, metrics=card.metrics, data_source=card.data_source,
            license=card.license, adapter_bytes=adapter.nbytes,
        )  # fmt: skip
        self._install_adapter(work, record, adapter, f"import {name}", replace)
        return record

    def import_speakers(self, paths: Sequence[str | Path]) -> list[SpeakerRecord]:
        """Import several packs as one new version: all of them, or (on any error) none.

        Raises:
            AgentStorageError, ConfigError: naming the first pack that cannot be imported;
                the agent is then unchanged.
        """
        packs = [(Path(p), *read_pack(p)) for p in paths]
        mine = base_fingerprint(self.model.generator)
        names = [card.speaker for _, card, _ in packs]
        for path, card, _ in packs:
            if card.base_fingerprint != mine:
                raise ConfigError(
                    f"pack {str(path)!r} was made for another base model; nothing was imported"
                )
            validate_speaker_name(card.speaker)
            if card.speaker in self.registry or names.count(card.speaker) > 1:
                raise ConfigError(
                    f"speaker {card.speaker!r} of {str(path)!r} already exists or is repeated; "
                    "nothing was imported"
                )
        work = self.model.clone()
        registry = self.registry.model_copy(deep=True)
        adapters = dict(self.adapters)
        records = []
        for path, card, tensors in packs:
            row = work.add_speaker("mean")
            try:
                adapter = SpeakerAdapter.from_tensors(
                    work.generator, row, tensors, card.rank, card.blocks, card.alpha
                )
            except ConfigError as err:
                raise AgentStorageError(
                    f"pack {str(path)!r} does not fit this model: {err}; nothing was imported"
                ) from None
            record = SpeakerRecord(
                name=card.speaker, row=row, strategy="adapter",
                strategy_config=card.strategy_config, data_seconds=card.data_seconds,
                metrics=card.metrics, data_source=card.data_source, license=card.license,
                adapter_bytes=adapter.nbytes,
            )  # fmt: skip
            registry.add(record)
            adapters[card.speaker] = adapter.eval()
            records.append(record)
        old = (self.model, self.registry, self.adapters)
        self.model, self.registry, self.adapters = work, registry, adapters
        try:
            self._commit(f"import {', '.join(names)}")
        except BaseException:
            self.model, self.registry, self.adapters = old
            raise
        return records

    def blend_speakers(self, name: str, first: str, second: str, weight: float = 0.5):
        """A new speaker whose style interpolates two adapter speakers' (exactly, in weights).

        ``weight`` 0 gives ``first``, 1 gives ``second``; the blend is (1 − w)·ΔW₁ + w·ΔW₂ on
        every adapted weight and the same mix of the two style rows.
        """
        if not 0.0 <= weight <= 1.0:
            raise ConfigError(f"blend weight must be in [0, 1], got {weight}")
        a, b = (self.adapters.get(s) for s in (first, second))
        for speaker, adapter in ((first, a), (second, b)):
            self.registry.get(speaker)
            if adapter is None:
                raise ConfigError(f"speaker {speaker!r} has no adapter; blend adapter speakers")
        validate_speaker_name(name)
        if name in self.registry:
            raise ConfigError(f"speaker {name!r} already exists")
        work = self.model.clone()
        row = work.add_speaker("mean")
        mix = a.blended(b, weight, row)
        record = SpeakerRecord(
            name=name, row=row, strategy="adapter",
            strategy_config={"blend": [first, second], "weight": weight, "rank": mix.rank,
                             "blocks": mix.blocks, "alpha": mix.alpha},
            data_source=f"blend of {first} and {second}", adapter_bytes=mix.nbytes,
        )  # fmt: skip
        self._install_adapter(work, record, mix, f"blend {name}", False)
        return record

    def _install_adapter(self, work, record, adapter, action: str, replace: bool) -> None:
        registry = self.registry.model_copy(deep=True)
        registry.add(record, replace=replace)
        adapters = {**self.adapters, record.name: adapter}
        old = (self.model, self.registry, self.adapters)
        self.model, self.registry, self.adapters = work, registry, adapters
        try:
            self._commit(action)
        except BaseException:
            self.model, self.registry, self.adapters = old
            raise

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


__all__ = ["Agent", "LearningReport", "PersonalizeError"]
