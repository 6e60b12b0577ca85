"""Agent directories on disk: atomic writes, checksums and a lock (SPEC 4).

Layout::

    AGENT_DIR/
      manifest.json                    # format version, versions, registry, file checksums
      blobs/<sha256>.safetensors       # every tensor file, content-addressed and immutable
      .lock                            # held while a process changes the agent

Blobs are written to a temporary name, fsynced and renamed; the manifest is written last the
same way, so a crash at any point leaves the previous manifest — and with it the previous
version — intact. Nothing is ever unpickled: tensors are safetensors, metadata JSON.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from personalize.errors import AgentStorageError
from personalize.registry import Registry

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
BLOBS = "blobs"
LOCK = ".lock"


class VersionRecord(BaseModel):
    """One version of the agent: what changed, its weights and its memory files."""

    model_config = ConfigDict(extra="forbid")

    version: int
    created: str
    action: str
    """What made this version: ``pretrain``, ``learn <name>``, ``forget <name>``, ``rollback``."""
    config: dict[str, Any]
    """The model config (JSON of :class:`ModelConfig`)."""
    weights: str
    """Blob holding the model weights."""
    stats: str
    """Blob holding the pose statistics."""
    memory: dict[str, str] = Field(default_factory=dict)
    """Speaker name → blob holding what is kept of that speaker."""
    adapters: dict[str, str] = Field(default_factory=dict)
    """Speaker name → blob holding the speaker's private adapter."""
    registry: Registry


class Manifest(BaseModel):
    """The JSON manifest of an agent directory."""

    model_config = ConfigDict(extra="forbid")

    format: str = "personalize-agent"
    format_version: int = FORMAT_VERSION
    library_version: str = ""
    versions: list[VersionRecord]
    checksums: dict[str, str] = Field(default_factory=dict)
    """Blob file name → sha256 of its bytes."""

    @property
    def current(self) -> VersionRecord:
        return self.versions[-1]

    def version(self, number: int) -> VersionRecord:
        for v in self.versions:
            if v.version == number:
                return v
        known = [v.version for v in self.versions]
        raise AgentStorageError(f"version {number} does not exist; versions are {known}")


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file, fsync and rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


@contextmanager
def atomic_directory(path: str | Path, *, replace: bool = False) -> Iterator[Path]:
    """Build a directory under a temporary name and move it to ``path`` only when complete.

    Yields a fresh temporary folder next to ``path`` (same filesystem, so the final move is
    one rename). If the ``with`` body raises, the temporary folder is removed and ``path`` is
    untouched; if it finishes, the folder is fsynced into place. The one helper for every
    "write a whole folder or nothing" in the project (cached source models, corpora, the
    benchmark's source agent).

    Args:
        path: where the finished folder goes.
        replace: if True, an existing ``path`` is swapped out (and removed) after the new
            folder is complete; if False, an existing ``path`` raises ``FileExistsError``
            before anything is written.
    """
    import shutil

    path = Path(path)
    if path.exists() and not replace:
        raise FileExistsError(f"{str(path)!r} already exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield tmp
        _fsync_dir(tmp)
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(path.parent)


def write_blob(root: Path, data: bytes) -> tuple[str, str]:
    """Store ``data`` content-addressed under ``blobs/``; returns (file name, sha256)."""
    digest = sha256_bytes(data)
    name = f"{digest}.safetensors"
    target = root / BLOBS / name
    if not target.exists():
        atomic_write(target, data)
    return name, digest


def read_blob(root: Path, name: str, manifest: Manifest) -> bytes:
    """The bytes of a blob, checked against the manifest's checksum."""
    path = root / BLOBS / name
    if not path.is_file():
        raise AgentStorageError(f"agent {root} is corrupt: {BLOBS}/{name} is missing")
    data = path.read_bytes()
    expected = manifest.checksums.get(name)
    if expected is None:
        raise AgentStorageError(f"agent {root} is corrupt: no checksum for {BLOBS}/{name}")
    if sha256_bytes(data) != expected:
        raise AgentStorageError(
            f"agent {root} is corrupt: {BLOBS}/{name} does not match its checksum"
        )
    return data


def read_manifest(root: Path) -> Manifest:
    """Read and validate ``manifest.json``.

    Raises:
        AgentStorageError: if the folder is not an agent, the JSON is invalid, or the format
            version is unsupported.
    """
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        raise AgentStorageError(f"agent directory {str(root)!r} does not exist")
    if not path.is_file():
        raise AgentStorageError(
            f"{str(root)!r} is not an agent directory: {MANIFEST} is missing "
            "(create one with `personalize pretrain`)"
        )
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise AgentStorageError(f"{path} is corrupt: {err}") from None
    version = raw.get("format_version") if isinstance(raw, dict) else None
    if version != FORMAT_VERSION:
        raise AgentStorageError(
            f"{path} has format version {version!r}; this library reads version {FORMAT_VERSION}"
        )
    try:
        manifest = Manifest.model_validate(raw)
    except ValidationError as err:
        raise AgentStorageError(f"{path} is invalid: {err}") from None
    if not manifest.versions:
        raise AgentStorageError(f"{path} lists no versions")
    return manifest


def write_manifest(root: Path, manifest: Manifest) -> None:
    """Atomically replace the manifest (the commit point of every change)."""
    data = json.dumps(manifest.model_dump(mode="json"), indent=2, sort_keys=True).encode()
    atomic_write(Path(root) / MANIFEST, data)


_held = threading.local()


@contextmanager
def agent_lock(root: Path, timeout: float = 600.0) -> Iterator[None]:
    """Hold the agent's lock file; a second process waits up to ``timeout`` seconds.

    The lock is re-entrant within one thread: code that already holds it (e.g. the CLI around
    ``Agent.load`` + ``learn_speaker``) can call methods that take it again
    (``VersionStore.commit``).

    Raises:
        AgentStorageError: if the lock cannot be taken in time.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    key = str((root / LOCK).resolve())
    if not hasattr(_held, "depth"):
        _held.depth = {}
    depth: dict[str, int] = _held.depth  # lock file → nesting level, in this thread
    if depth.get(key):
        depth[key] += 1
        try:
            yield
        finally:
            depth[key] -= 1
        return
    lock = FileLock(key, timeout=timeout)
    try:
        lock.acquire()
    except Timeout:
        raise AgentStorageError(
            f"agent {str(root)!r} is locked by another process (waited {timeout:.0f} s); "
            "try again when it has finished"
        ) from None
    depth[key] = 1
    try:
        yield
    finally:
        depth.pop(key, None)
        lock.release()
