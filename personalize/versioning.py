"""The version history of an agent: snapshots of its state as blobs, commits, restores (SPEC 4).

Every change to an agent (pretraining, learning, importing or forgetting a speaker, a rollback)
is one new :class:`~personalize.storage.VersionRecord`. :class:`VersionStore` is what the
:class:`~personalize.agent.Agent` keeps of that history: it turns the agent's in-memory state
(:class:`AgentState`) into content-addressed safetensors blobs, commits the record, and rebuilds
the state of any version. An agent bound to a directory commits under the directory's lock and
refuses to commit (or save) over a directory another process has changed since; an agent in
memory only keeps its blobs until it is saved.

A speaker can also be erased from the whole history (:meth:`VersionStore.erasing`,
:func:`erase_history`): every version is rewritten without its registry record, memory, adapter
and style-table rows, and what no version needs any more is then collected
(:meth:`VersionStore.gc`).

The on-disk format (head, version files, blobs, checksums, lock) is
:mod:`personalize.storage`'s.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from personalize import __version__
from personalize.data.poses import PoseStats
from personalize.errors import AgentStorageError, ConfigError, UnknownSpeakerError
from personalize.model import GestureModel, ModelConfig, default_device
from personalize.model.adapters import SpeakerAdapter
from personalize.registry import Registry, SpeakerRecord
from personalize.storage import (
    BLOBS,
    MANIFEST,
    GcReport,
    Manifest,
    VersionRecord,
    agent_lock,
    collect_garbage,
    read_blob,
    read_manifest,
    sha256_bytes,
    write_blob,
    write_manifest,
)


@dataclass
class AgentState:
    """What one version holds: everything the agent generates and keeps learning with."""

    model: GestureModel
    stats: PoseStats
    registry: Registry
    memory: dict[str, Any]
    """Speaker name → :class:`SpeakerMemory` (what strategies kept of that speaker)."""
    adapters: dict[str, SpeakerAdapter]
    """Speaker name → private adapter (``adapter`` speakers only)."""


def tensor_bytes(tensors: dict[str, torch.Tensor | np.ndarray]) -> bytes:
    """``tensors`` (torch or numpy) as the bytes of one safetensors file."""
    as_torch = {
        k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
        .detach()
        .cpu()
        .contiguous()
        for k, v in tensors.items()
    }
    return save_safetensors(as_torch)


def read_tensors(data: bytes, what: str) -> dict[str, torch.Tensor]:
    """The tensors of safetensors bytes; :class:`AgentStorageError` naming ``what`` if invalid."""
    try:
        return load_safetensors(data)
    except Exception as err:  # noqa: BLE001 - safetensors raises several types
        raise AgentStorageError(f"{what} is not a valid safetensors file: {err}") from None


def adapter_from(
    generator: torch.nn.Module, record: SpeakerRecord, tensors: dict[str, torch.Tensor]
) -> SpeakerAdapter:
    """Rebuild a stored adapter with the rank, blocks and alpha its registry record names."""
    cfg = record.strategy_config
    return SpeakerAdapter.from_tensors(
        generator, record.row, tensors, int(cfg["rank"]), list(cfg["blocks"]), float(cfg["alpha"])
    ).eval()


def model_from(record: VersionRecord, fetch: Callable[[str], bytes]) -> GestureModel:
    """The model of one version (config validated, weights loaded strictly)."""
    try:
        config = ModelConfig.model_validate(record.config)
    except ValueError as err:
        raise AgentStorageError(f"version {record.version} has an invalid config: {err}") from None
    tensors = read_tensors(fetch(record.weights), f"weights of version {record.version}")
    return GestureModel.from_config_and_tensors(config, tensors, f"{BLOBS}/{record.weights}")


SPEAKER_ROW_TENSORS = (
    "generator.style.weight",
    "generator.latent.weight",
    "style_encoder.classify.weight",
    "style_encoder.classify.bias",
)
"""The weights with one row per speaker (the style table, the latent table, the style
encoder's classifier): what an erasure resets."""

ERASED = "(erased)"
"""What an erased speaker's name becomes in the actions of the history."""


def reset_speaker_rows(
    tensors: dict[str, torch.Tensor], rows: Sequence[int], keep: Sequence[int]
) -> bool:
    """Set ``rows`` of every per-speaker weight (:data:`SPEAKER_ROW_TENSORS`) to the mean of
    the ``keep`` rows (zeros when none), in place. Rows a table does not have are skipped.

    Returns:
        Whether any value changed.
    """
    changed = False
    with torch.no_grad():
        for key in SPEAKER_ROW_TENSORS:
            table = tensors.get(key)
            if table is None:
                continue
            targets = [r for r in rows if 0 <= r < table.shape[0]]
            if not targets:
                continue
            kept = [r for r in keep if 0 <= r < table.shape[0] and r not in targets]
            fill = table[kept].mean(0) if kept else torch.zeros_like(table[0])
            if not torch.equal(table[targets], fill.expand_as(table[targets])):
                table[targets] = fill
                changed = True
    return changed


def speaker_rows(versions: Sequence[VersionRecord], name: str) -> set[int]:
    """Every style row ``name`` had in any version (a speaker learned again gets a new row)."""
    return {s.row for v in versions for s in v.registry.speakers if s.name == name}


def _erase_action(action: str, name: str) -> str:
    verb, _, rest = action.partition(" ")
    names = rest.split(", ") if rest and verb in {"learn", "forget", "import", "blend"} else []
    if name not in names:
        return action
    return f"{verb} " + ", ".join(ERASED if n == name else n for n in names)


def check_erasable(versions: Sequence[VersionRecord], name: str) -> None:
    """Refuse to erase a speaker no version knows, or one another speaker was blended from.

    Raises:
        UnknownSpeakerError: if no version holds ``name``.
        ConfigError: naming the blend made from ``name`` (erase that speaker first).
    """
    if not any(name in v.registry or name in v.memory or name in v.adapters for v in versions):
        known = sorted({n for v in versions for n in v.registry.names()})
        raise UnknownSpeakerError(
            f"speaker {name!r} is in no version of the agent; speakers in its history: "
            f"{', '.join(known) or 'none'}"
        )
    for v in versions:
        for s in v.registry.speakers:
            if s.name != name and name in (s.strategy_config.get("blend") or []):
                raise ConfigError(
                    f"speaker {s.name!r} (version {v.version}) was blended from {name!r}; "
                    f"erase {s.name!r} first"
                )


def erase_history(
    versions: Sequence[VersionRecord], name: str, fetch: Callable[[str], bytes]
) -> tuple[list[VersionRecord], dict[str, bytes]]:
    """Every version rewritten without ``name``: no registry record, memory or adapter, the
    style-table rows it ever had reset to the mean of the version's other speakers' rows, and
    its name in the actions replaced by :data:`ERASED`. Version numbers, times and every other
    speaker are unchanged.

    Returns:
        The new records, and the new weights blobs they refer to (file name → bytes).
    """
    check_erasable(versions, name)
    rows = speaker_rows(versions, name)
    blobs: dict[str, bytes] = {}
    rewritten: dict[tuple[str, tuple[int, ...]], str] = {}
    out = []
    for v in versions:
        others = [s for s in v.registry.speakers if s.name != name]
        keep = [s.row for s in others]
        reset = sorted(rows - set(keep))
        weights = v.weights
        key = (v.weights, tuple(keep))
        if reset and key not in rewritten:
            tensors = dict(read_tensors(fetch(v.weights), f"weights of version {v.version}"))
            rewritten[key] = v.weights
            if reset_speaker_rows(tensors, reset, keep):
                data = tensor_bytes(tensors)
                rewritten[key] = f"{sha256_bytes(data)}.safetensors"
                blobs[rewritten[key]] = data
        if reset:
            weights = rewritten[key]
        registry = v.registry.model_copy(deep=True)
        registry.speakers = [s for s in registry.speakers if s.name != name]
        out.append(
            v.model_copy(
                update={
                    "action": _erase_action(v.action, name),
                    "weights": weights,
                    "memory": {k: b for k, b in v.memory.items() if k != name},
                    "adapters": {k: b for k, b in v.adapters.items() if k != name},
                    "registry": registry,
                }
            )
        )
    return out, blobs


def _same_directory(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return a == b


class VersionStore:
    """The versions of one agent and where they are committed.

    Args:
        path: the agent directory commits go to, or None for an agent in memory (its blobs are
            then kept in memory until :meth:`save`).
        versions: the history so far, oldest first.
    """

    def __init__(self, path: Path | None = None, versions: Sequence[VersionRecord] = ()):
        self.path = path
        self.versions: list[VersionRecord] = list(versions)
        self._pending: dict[str, bytes] = {}
        """Blobs of versions not yet written to a directory (file name → bytes)."""
        self._source: tuple[str, GestureModel] | None = None
        """The first version's weights blob and its model (:meth:`source_model`'s cache)."""
        self._erase: str | None = None
        """A speaker the next commit erases from every earlier version (:meth:`erasing`)."""

    @classmethod
    def open(cls, path: str | Path) -> tuple[VersionStore, Manifest]:
        """The store of an agent directory, and the manifest it was read from.

        Raises:
            AgentStorageError: if the directory is not a readable agent.
        """
        root = Path(path)
        manifest = read_manifest(root)
        return cls(root, manifest.versions), manifest

    # -- reading ------------------------------------------------------------------------
    @property
    def current(self) -> VersionRecord:
        """The latest version."""
        return self.versions[-1]

    def record(self, version: int) -> VersionRecord:
        """The record of ``version``.

        Raises:
            AgentStorageError: listing the versions there are.
        """
        for record in self.versions:
            if record.version == version:
                return record
        known = [v.version for v in self.versions]
        raise AgentStorageError(f"version {version} does not exist; versions are {known}")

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
            for v in self.versions
        ]

    def fetch(self, name: str, manifest: Manifest | None = None) -> bytes:
        """The bytes of a blob: kept in memory, or read (checksum verified) from the directory.

        Raises:
            AgentStorageError: if the blob is neither, or fails its checksum.
        """
        if name in self._pending:
            return self._pending[name]
        if self.path is not None:
            return read_blob(self.path, name, manifest or read_manifest(self.path))
        raise AgentStorageError(f"blob {name} is not available")

    def load(
        self,
        record: VersionRecord,
        device: str | torch.device | None = None,
        manifest: Manifest | None = None,
    ) -> AgentState:
        """Rebuild the state of the version ``record`` on ``device`` (default: the best one).

        Raises:
            AgentStorageError: naming the blob or config that is missing or invalid.
        """
        from personalize.memory import SpeakerMemory

        def fetch(name: str) -> bytes:
            return self.fetch(name, manifest)

        model = model_from(record, fetch)
        stats_t = read_tensors(fetch(record.stats), "pose statistics")
        stats = PoseStats.from_tensors({k: v.numpy() for k, v in stats_t.items()})
        model = model.to(device or default_device()).eval()
        registry = record.registry.model_copy(deep=True)
        memory = {}
        for name, blob in record.memory.items():
            spk = registry.get(name)
            tensors = read_tensors(fetch(blob), f"memory of {name}")
            arrays = {k: v.numpy() for k, v in tensors.items()}
            memory[name] = SpeakerMemory(name, spk.row, spk.memory_kind, arrays)
        adapters = {}
        for name, blob in record.adapters.items():
            tensors = read_tensors(fetch(blob), f"adapter of {name}")
            adapters[name] = adapter_from(model.generator, registry.get(name), tensors)
        return AgentState(model, stats, registry, memory, adapters)

    def source_model(self, current: GestureModel) -> GestureModel:
        """The model of the first version (the agent as pretrained), on ``current``'s device,
        in eval mode; built once and cached. ``current`` is the agent's model, used as it is
        while nothing was learned.

        Raises:
            AgentStorageError: if the first version's weights are no longer available.
        """
        first = self.versions[0]
        if self._source is None or self._source[0] != first.weights:
            if first.weights == self.current.weights:  # nothing learned yet
                model = current.clone()
            else:
                model = model_from(first, self.fetch)
            self._source = (first.weights, model.to(current.device).eval())
        return self._source[1]

    # -- writing ------------------------------------------------------------------------
    def snapshot(self, state: AgentState, action: str) -> tuple[VersionRecord, dict[str, bytes]]:
        """The next version's record for ``state``, and the blobs it refers to."""
        blobs: dict[str, bytes] = {}

        def put(data: bytes) -> str:
            name = f"{sha256_bytes(data)}.safetensors"
            blobs[name] = data
            return name

        weights = put(tensor_bytes(state.model.state_tensors()))
        stats = put(tensor_bytes(state.stats.to_tensors()))
        memory = {name: put(tensor_bytes(m.tensors)) for name, m in state.memory.items()}
        adapters = {name: put(tensor_bytes(a.tensors())) for name, a in state.adapters.items()}
        record = VersionRecord(
            version=(self.current.version + 1) if self.versions else 1,
            created=datetime.now(UTC).isoformat(),
            action=action,
            config=state.model.config.model_dump(mode="json"),
            weights=weights,
            stats=stats,
            memory=memory,
            adapters=adapters,
            registry=state.registry.model_copy(deep=True),
        )
        return record, blobs

    def commit(self, state: AgentState, action: str) -> VersionRecord:
        """Record ``state`` as the new current version (written to the directory, if any).

        Under the directory's lock, blobs first and the manifest last: a crash at any point
        leaves the previous version current. Nothing of the store changes unless the commit
        completes.

        Raises:
            AgentStorageError: if the directory changed on disk since this store last read or
                wrote it (another process committed), or cannot be written.
        """
        record, blobs = self.snapshot(state, action)
        if self.path is None:
            history = self.versions
            if self._erase is not None:
                history, rewritten = erase_history(history, self._erase, self.fetch)
                blobs.update(rewritten)
            self._pending.update(blobs)
            self.versions = [*history, record]
            if self._erase is not None:
                self.gc()  # drop the erased speaker's blobs from memory too
            return record
        root = self.path
        with agent_lock(root):
            on_disk = read_manifest(root)
            self._check_unchanged(root, on_disk)
            history = on_disk.versions
            if self._erase is not None:

                def fetch(name: str) -> bytes:
                    return read_blob(root, name, on_disk)

                history, rewritten = erase_history(history, self._erase, fetch)
                blobs.update(rewritten)
            checksums = dict(on_disk.checksums)
            for data in blobs.values():
                name, digest = write_blob(root, data)
                checksums[name] = digest
            versions = [*history, record]
            write_manifest(
                root,
                Manifest(library_version=__version__, versions=versions, checksums=checksums),
            )
            self.versions = versions
            if self._erase is not None:  # the commit is done: a failure here must not undo it
                try:
                    self.gc()
                except AgentStorageError as err:
                    warnings.warn(
                        f"erased, but the old files could not all be removed ({err}); "
                        "run `personalize gc` to finish",
                        stacklevel=2,
                    )
        return record

    def save(self, path: str | Path) -> Path:
        """Write every version to ``path`` and commit there from now on.

        Raises:
            AgentStorageError: if ``path`` holds another agent, or is this store's own
                directory and changed on disk since it was read (another process committed:
                saving would drop that commit).
        """
        root = Path(path)
        with agent_lock(root):
            if (root / MANIFEST).exists():
                on_disk = read_manifest(root)
                if self.path is not None and _same_directory(root, self.path):
                    self._check_unchanged(root, on_disk)
                elif on_disk.current.weights != self.current.weights:
                    raise AgentStorageError(
                        f"{str(root)!r} already holds another agent; choose an empty directory"
                    )
            checksums: dict[str, str] = {}
            for record in self.versions:
                for name in record.blobs():
                    name_on_disk, digest = write_blob(root, self.fetch(name))
                    checksums[name_on_disk] = digest
            write_manifest(
                root,
                Manifest(library_version=__version__, versions=self.versions, checksums=checksums),
            )
        self.path = root
        self._pending.clear()
        return root

    @contextmanager
    def erasing(self, name: str) -> Iterator[None]:
        """Make the commits inside the ``with`` block also erase ``name`` from every earlier
        version (:func:`erase_history`), in the same atomic commit: either the whole history
        is rewritten and the new version added, or nothing changes.

        Raises:
            UnknownSpeakerError, ConfigError: from :func:`check_erasable`, before the block.
        """
        check_erasable(self.versions, name)
        self._erase = name
        try:
            yield
        finally:
            self._erase = None

    def gc(self) -> GcReport:
        """Remove what no version needs: in a directory, temporary files and unreferenced
        blobs and version files (:func:`~personalize.storage.collect_garbage`, under the lock);
        in memory, blobs no version refers to."""
        if self.path is not None:
            return collect_garbage(self.path)
        needed = {name for record in self.versions for name in record.blobs()}
        report = GcReport()
        for name in [n for n in self._pending if n not in needed]:
            report.removed.append(f"{BLOBS}/{name}")
            report.bytes += len(self._pending.pop(name))
        return report

    def _check_unchanged(self, root: Path, on_disk: Manifest) -> None:
        theirs, mine = on_disk.current, self.current
        if theirs.version != mine.version or theirs.weights != mine.weights:
            raise AgentStorageError(
                f"agent {str(root)!r} changed on disk (now version {theirs.version}, this copy "
                f"has {mine.version}); load it again and retry"
            )
