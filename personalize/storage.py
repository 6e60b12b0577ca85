"""Agent directories on disk: atomic writes, checksums and a lock (SPEC 4).

Layout (format version 2)::

    AGENT_DIR/
      manifest.json                    # the head: format version, the version files in order
      versions/<n>-<sha256>.json       # one version: its record and its blobs' checksums
      blobs/<sha256>.safetensors       # every tensor file, content-addressed and immutable
      .lock                            # held while a process changes the agent

Blobs and version files are content-addressed: written once to a temporary name, fsynced and
renamed, and never changed. The head is written last the same way, so a crash at any point
leaves the previous head — and with it the previous version — intact; a commit writes one new
version file and a head of about 80 bytes per version, never the whole history again. Format
version 1 (one ``manifest.json`` holding every version) is still read; the first commit
rewrites it as version 2. Nothing is ever unpickled: tensors are safetensors, metadata JSON.

New files and folders get the modes the process umask allows (``0o666 & ~umask``, folders
``0o777 & ~umask``), so a group can share an agent. :func:`collect_garbage` removes what
killed commits and erasures leave behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError

from personalize.errors import AgentStorageError
from personalize.registry import Registry

FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)
MANIFEST = "manifest.json"
VERSIONS = "versions"
BLOBS = "blobs"
LOCK = ".lock"
MAX_MANIFEST_BYTES = 256 * 2**20
"""Largest head or version file read (a format-1 manifest of thousands of versions fits)."""
MAX_VERSIONS = 100_000
"""Most versions a head may list."""
_VERSION_FILE = re.compile(r"(\d{1,9})-([0-9a-f]{64})\.json")
_TEMPORARY = (".tmp", ".partial", ".old")
"""Name endings of what an interrupted write leaves (atomic_write, atomic_directory)."""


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

    def blobs(self) -> list[str]:
        """Every blob this version refers to."""
        return [self.weights, self.stats, *self.memory.values(), *self.adapters.values()]


class StoredVersion(BaseModel):
    """The JSON of one version file: the record and the checksums of the blobs it names."""

    model_config = ConfigDict(extra="forbid")

    record: VersionRecord
    checksums: dict[str, str]


class Head(BaseModel):
    """The JSON of ``manifest.json`` in format version 2: the version files, oldest first."""

    model_config = ConfigDict(extra="forbid")

    format: str = "personalize-agent"
    format_version: int = FORMAT_VERSION
    library_version: str = ""
    versions: list[str]
    """File names under ``versions/``, ``<number>-<sha256 of the file>.json``."""


class Manifest(BaseModel):
    """The JSON manifest of an agent directory."""

    model_config = ConfigDict(extra="forbid")

    format: str = "personalize-agent"
    format_version: int = FORMAT_VERSION
    library_version: str = ""
    versions: list[VersionRecord]
    checksums: dict[str, str] = Field(default_factory=dict)
    """Blob file name → sha256 of its bytes."""
    _files: list[str] = PrivateAttr(default_factory=list)
    """The version files the head listed (format 2), for :func:`collect_garbage`."""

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


_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process umask, read without changing it (Linux ``/proc``; elsewhere set and reset
    under a lock)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of a new file: ``0o666`` less the umask (what ``open`` would give)."""
    return 0o666 & ~current_umask()


def directory_mode() -> int:
    """The mode of a new folder: ``0o777`` less the umask (what ``mkdir`` would give)."""
    return 0o777 & ~current_umask()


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
        os.fchmod(fd, file_mode())  # mkstemp makes 0600; give what the umask allows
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
    path = Path(path)
    if path.exists() and not replace:
        raise FileExistsError(f"{str(path)!r} already exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, directory_mode())  # mkdtemp makes 0700; give what the umask allows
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


def _read_json(path: Path, what: str) -> Any:
    """The JSON of ``path``, its size bounded before it is read.

    Raises:
        AgentStorageError: if the file is too large, not UTF-8 JSON, or nested too deep.
    """
    try:
        size = path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise AgentStorageError(
                f"{path} is corrupt: {size} bytes, more than the {MAX_MANIFEST_BYTES} a {what} "
                "may have"
            )
        return json.loads(path.read_bytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        raise AgentStorageError(f"{path} is corrupt: {err}") from None
    except OSError as err:
        raise AgentStorageError(f"{path} cannot be read: {err}") from None


def _read_version_file(root: Path, name: str) -> StoredVersion:
    """One version file named by the head, checked against the digest in its name."""
    match = _VERSION_FILE.fullmatch(name) if isinstance(name, str) else None
    head = root / MANIFEST
    if match is None:
        raise AgentStorageError(f"{head} is invalid: {name!r} is not a version file name")
    path = root / VERSIONS / name
    if not path.is_file():
        raise AgentStorageError(f"agent {root} is corrupt: {VERSIONS}/{name} is missing")
    data = _read_bounded(path)
    if sha256_bytes(data) != match.group(2):
        raise AgentStorageError(
            f"agent {root} is corrupt: {VERSIONS}/{name} does not match its checksum"
        )
    try:
        stored = StoredVersion.model_validate_json(data)
    except ValueError as err:
        raise AgentStorageError(f"{path} is invalid: {err}") from None
    if stored.record.version != int(match.group(1)):
        raise AgentStorageError(f"{path} is invalid: it holds version {stored.record.version}")
    return stored


def _read_bounded(path: Path) -> bytes:
    try:
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise AgentStorageError(f"{path} is corrupt: larger than {MAX_MANIFEST_BYTES} bytes")
        return path.read_bytes()
    except OSError as err:
        raise AgentStorageError(f"{path} cannot be read: {err}") from None


def read_manifest(root: Path) -> Manifest:
    """Read and validate an agent's history: the head and its version files (format 2), or
    the single ``manifest.json`` of format 1.

    Raises:
        AgentStorageError: if the folder is not an agent, a file is invalid or fails its
            checksum, or the format version is unsupported.
    """
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "does not exist"
        raise AgentStorageError(f"agent directory {str(root)!r} {what}")
    if not path.is_file():
        raise AgentStorageError(
            f"{str(root)!r} is not an agent directory: {MANIFEST} is missing "
            "(create one with `personalize pretrain`)"
        )
    raw = _read_json(path, "manifest")
    version = raw.get("format_version") if isinstance(raw, dict) else None
    if version not in READABLE_FORMATS:
        readable = " and ".join(str(v) for v in READABLE_FORMATS)
        raise AgentStorageError(
            f"{path} has format version {version!r}; this library reads versions {readable}"
        )
    try:
        if version == 1:
            manifest = Manifest.model_validate(raw)
        else:
            head = Head.model_validate(raw)
            if len(head.versions) > MAX_VERSIONS:
                raise AgentStorageError(f"{path} lists more than {MAX_VERSIONS} versions")
            stored = [_read_version_file(root, name) for name in head.versions]
            checksums = {k: v for s in stored for k, v in s.checksums.items()}
            manifest = Manifest(
                format_version=version,
                library_version=head.library_version,
                versions=[s.record for s in stored],
                checksums=checksums,
            )
            manifest._files = list(head.versions)
    except ValidationError as err:
        raise AgentStorageError(f"{path} is invalid: {err}") from None
    if not manifest.versions:
        raise AgentStorageError(f"{path} lists no versions")
    numbers = [v.version for v in manifest.versions]
    if any(b <= a for a, b in zip(numbers, numbers[1:], strict=False)):
        raise AgentStorageError(f"{path} is invalid: version numbers {numbers} do not increase")
    return manifest


def version_file(record: VersionRecord, checksums: dict[str, str]) -> tuple[str, bytes]:
    """The file name and bytes of one version file (deterministic: the same record and
    checksums always give the same name)."""
    try:
        own = {name: checksums[name] for name in record.blobs()}
    except KeyError as err:
        raise AgentStorageError(f"version {record.version}: no checksum for blob {err}") from None
    stored = StoredVersion(record=record, checksums=own)
    data = json.dumps(stored.model_dump(mode="json"), indent=1, sort_keys=True).encode()
    return f"{record.version}-{sha256_bytes(data)}.json", data


def write_manifest(root: Path, manifest: Manifest) -> int:
    """Commit ``manifest``: write the version files not on disk yet, then atomically replace
    the head (the commit point of every change). Returns the bytes written.

    Version files are content-addressed, so a commit writes only its new version's file and
    the head; a format-1 directory gets all its version files on its first commit.
    """
    root = Path(root)
    written = 0
    names = []
    for record in manifest.versions:
        name, data = version_file(record, manifest.checksums)
        target = root / VERSIONS / name
        if not target.exists():
            atomic_write(target, data)
            written += len(data)
        names.append(name)
    head = Head(library_version=manifest.library_version, versions=names)
    data = json.dumps(head.model_dump(mode="json"), indent=1).encode()
    atomic_write(root / MANIFEST, data)
    return written + len(data)


@dataclass
class GcReport:
    """What :func:`collect_garbage` removed."""

    removed: list[str] = field(default_factory=list)
    """Paths relative to the agent directory."""
    bytes: int = 0

    @property
    def count(self) -> int:
        return len(self.removed)

    def to_dict(self) -> dict[str, Any]:
        return {"removed": self.count, "bytes": self.bytes, "paths": self.removed}


def _size(path: Path) -> int:
    if path.is_dir() and not path.is_symlink():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.lstat().st_size


def collect_garbage(root: str | Path, *, timeout: float = 600.0) -> GcReport:
    """Remove what no version of the agent at ``root`` needs, under its lock.

    Removed: temporary files and folders of interrupted writes (names ending ``.tmp``,
    ``.partial`` or ``.old``) in the agent folder, ``blobs/`` and ``versions/``; blobs no
    version refers to; version files the head does not list. Never removed: anything a version
    refers to, the head, the lock, and files the library does not own in the agent folder.
    The history is read (and validated) first, so a corrupt agent is refused, not cleaned.

    Raises:
        AgentStorageError: if the agent cannot be read or locked.
    """
    root = Path(root)
    report = GcReport()
    with agent_lock(root, timeout=timeout):
        manifest = read_manifest(root)
        blobs = {name for record in manifest.versions for name in record.blobs()}
        names = set(manifest._files)  # format 1 has none: any there are leftovers
        candidates: list[Path] = []
        for folder in (root, root / BLOBS, root / VERSIONS):
            if folder.is_dir():
                candidates += [p for p in folder.iterdir() if p.name.endswith(_TEMPORARY)]
        if (root / BLOBS).is_dir():
            candidates += [
                p for p in (root / BLOBS).iterdir()
                if p.is_file() and not p.name.endswith(_TEMPORARY) and p.name not in blobs
            ]  # fmt: skip
        if (root / VERSIONS).is_dir():
            candidates += [
                p for p in (root / VERSIONS).iterdir()
                if p.is_file() and not p.name.endswith(_TEMPORARY) and p.name not in names
            ]  # fmt: skip
        for path in candidates:
            try:
                size = _size(path)
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
            except FileNotFoundError:
                continue
            except OSError as err:
                raise AgentStorageError(f"cannot remove {path}: {err}") from None
            report.removed.append(str(path.relative_to(root)))
            report.bytes += size
        for folder in (root, root / BLOBS, root / VERSIONS):
            if folder.is_dir():
                _fsync_dir(folder)
    return report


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
