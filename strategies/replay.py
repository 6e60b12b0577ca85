"""``replay`` — buffer replay of old speakers' real windows (SPEC 5).

The agent keeps real (audio, pose) windows of old speakers in a bounded buffer. Each batch
mixes windows of the new speaker with buffer windows of old speakers, and every loss covers
both: buffer rows count as real data (D, P and L_adv see them, with their own speaker ids).
All generator parameters are trained, so old speakers' style rows are trained too.

- **Batch composition**: with j speakers in play (the new one plus every old speaker that has
  windows in the buffer), 1/j of the rows come from the new speaker
  (``personalize.batching.new_speaker_rows``, rule ``"share"``: ``int(batch_size / j)``, at
  least 1) and the rest are drawn uniformly from the buffer's windows
  (``SizeWeightedMix``: old speakers share in proportion to what the buffer holds of them).
  This is C-DiffGAN's 1/j batch rule (SPEC 5), so the two differ in real poses versus pseudo
  poses (and in the rounding ``new_speaker_rows`` documents). ``new_fraction`` fixes the new
  speaker's share instead (e.g. 0.5 for half/half). Buffer rows are ``Batch.adversarial``
  (shown to D as real) but not ``Batch.current``.
- **Capacity**: ``capacity`` windows in all (default None: everything seen, i.e. the whole
  experience of every speaker, about 2 min each). When full, the buffer is a reservoir
  (Vitter's algorithm R, seeded): the n-th window ever offered replaces a uniformly chosen slot
  with probability capacity / n, so the buffer stays a uniform sample of everything seen.
- **What enters**: after learning, the new speaker's non-overlapping 64-frame windows (the
  distinct data, not the hop-5 training views), as for every strategy that keeps data.
- **Memory**: one ``SpeakerMemory(kind="real data")`` per speaker holding that speaker's part
  of the buffer (``audio``, ``poses``, ``text`` when present) and ``seen``, the number of
  windows the speaker ever offered (the reservoir needs the total). ``SpeakerMemory.nbytes``
  counts exactly these tensors; a speaker whose windows were all evicted keeps only ``seen``.

Departure: none in the method; the batch rule and the reservoir are choices the definition
leaves open, stated above. The source speaker's data is not kept by the agent, so it is never
replayed.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from personalize.strategies.base import (
    LearningContext,
    SpeakerMemory,
    Strategy,
    StrategyConfig,
    StrategyOutcome,
)
from personalize.strategies.registry import register
from pydantic import Field

from personalize.batching import (
    Batch,
    Rehearsal,
    SizeWeightedMix,
    WindowBank,
    new_speaker_rows,
)
from personalize.data.experience import WINDOW, Windows
from personalize.training import GanLoop, LoopPlugin

SEEN = "seen"
"""Memory tensor holding how many windows the speaker ever offered to the buffer."""
WINDOW_KEYS = ("audio", "poses", "text")


class ReplayConfig(StrategyConfig):
    """Settings of ``replay``."""

    capacity: int | None = Field(None, ge=1)
    """Windows the buffer holds over all speakers (None: everything seen)."""
    new_fraction: float | None = Field(None, gt=0.0, le=1.0)
    """Share of each batch from the new speaker (None: 1/j with j speakers in play)."""


def _seen(memory: SpeakerMemory) -> int:
    if SEEN in memory.tensors:
        return int(memory.tensors[SEEN][0])
    return len(memory.tensors["audio"])


class ReplayBuffer:
    """A bounded buffer of real windows kept per speaker, filled by reservoir sampling.

    Args:
        memories: the agent's memory; entries of kind ``"real data"`` form the buffer (others
            are left alone).
        capacity: windows held over all speakers (None: unbounded).
        seed: seeds the reservoir's choices.
    """

    def __init__(
        self, memories: dict[str, SpeakerMemory], capacity: int | None = None, seed: int = 0
    ):
        self.capacity = capacity
        self.seed = seed
        self.entries: dict[str, SpeakerMemory] = {
            k: m for k, m in memories.items() if m.kind == "real data" and "poses" in m.tensors
        }
        self.seen = sum(_seen(m) for m in self.entries.values())
        """Windows ever offered to the buffer, over all speakers."""
        if capacity is not None and len(self) > capacity:
            self._shrink(capacity)

    def __len__(self) -> int:
        return sum(len(m.tensors["audio"]) for m in self.entries.values())

    def __iter__(self) -> Iterator[SpeakerMemory]:
        return iter(self.entries.values())

    @property
    def nbytes(self) -> int:
        """Bytes of every stored tensor."""
        return sum(m.nbytes for m in self.entries.values())

    def _rng(self) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.seen])

    def _slots(self) -> list[tuple[str, int]]:
        return [(k, i) for k, m in self.entries.items() for i in range(len(m.tensors["audio"]))]

    def _rebuild(
        self,
        slots: list[tuple[str, int]],
        sources: dict[str, dict[str, np.ndarray | None]],
        rows: dict[str, int],
        seen: dict[str, int],
    ) -> None:
        entries = {}
        for name in sources:
            keep = np.array(sorted(i for k, i in slots if k == name), dtype=np.int64)
            tensors = {
                key: np.ascontiguousarray(sources[name][key][keep])
                for key in WINDOW_KEYS
                if sources[name].get(key) is not None
            }
            tensors[SEEN] = np.array([seen[name]], dtype=np.int64)
            entries[name] = SpeakerMemory(name, rows[name], "real data", tensors)
        self.entries = entries

    def _state(self):
        sources = {k: m.tensors for k, m in self.entries.items()}
        rows = {k: m.row for k, m in self.entries.items()}
        seen = {k: _seen(m) for k, m in self.entries.items()}
        return sources, rows, seen

    def _shrink(self, capacity: int) -> None:
        slots = self._slots()
        chosen = self._rng().choice(len(slots), size=capacity, replace=False)
        sources, rows, seen = self._state()
        self._rebuild([slots[i] for i in sorted(chosen)], sources, rows, seen)

    def add(self, speaker: str, row: int, windows: Windows) -> None:
        """Offer a speaker's windows, one by one, to the reservoir (replaces that speaker)."""
        if speaker in self.entries:  # learning a speaker again: its old windows go
            old = self.entries.pop(speaker)
            self.seen -= _seen(old)
        sources, rows, seen = self._state()
        new = {"audio": windows.audio, "poses": windows.poses, "text": windows.text}
        sources[speaker], rows[speaker], seen[speaker] = new, row, len(windows)
        slots = self._slots()
        rng = self._rng()
        for i in range(len(windows)):
            if self.capacity is None or len(slots) < self.capacity:
                slots.append((speaker, i))
            else:
                r = int(rng.integers(0, self.seen + 1))  # this is window number seen + 1
                if r < self.capacity:
                    slots[r] = (speaker, i)
            self.seen += 1
        self._rebuild(slots, sources, rows, seen)

    def memory(self) -> dict[str, SpeakerMemory]:
        """The buffer as per-speaker memory entries."""
        return dict(self.entries)


class ReplayPlugin(LoopPlugin):
    """Mixes buffer windows into every batch and, after training, adds the new speaker.

    Args:
        buffer: the replay buffer (old speakers' real windows).
        new: the new speaker's training bank.
        ctx: the learning context (stats, mode centers, device, the new speaker's data).
        batch_size: rows per batch.
        new_fraction: share of the new speaker (None: 1/j).
    """

    def __init__(
        self,
        buffer: ReplayBuffer,
        new: WindowBank,
        ctx: LearningContext,
        batch_size: int,
        new_fraction: float | None = None,
    ):
        self.buffer, self.new, self.ctx = buffer, new, ctx
        self.batch_size, self.new_fraction = batch_size, new_fraction
        self.batches = Rehearsal(new, None, batch_size, batch_size)

    @property
    def n_new(self) -> int:
        """Rows of the new speaker per batch (set when training starts)."""
        return self.batches.n_new

    def before_training(self, loop: GanLoop) -> None:
        banks = [self.ctx.memory_bank(m) for m in self.buffer if len(m.tensors["audio"])]
        n_new = new_speaker_rows(self.batch_size, 1 + len(banks), self.new_fraction)
        old = SizeWeightedMix(banks) if banks and n_new < self.batch_size else None
        self.batches = Rehearsal(self.new, old, self.batch_size, n_new)

    def draw(self, loop: GanLoop) -> Batch:
        """The batch function: new-speaker rows first, then buffer rows."""
        return self.batches(loop)

    def after_training(self, loop: GanLoop) -> None:
        self.buffer.add(self.ctx.speaker, self.ctx.row, self.ctx.experience.windows(hop=WINDOW))


@register
class Replay(Strategy):
    name = "replay"
    keeps = "real data"
    Config = ReplayConfig
    summary = "Mix real windows of old speakers from a bounded reservoir buffer into each batch."
    trains_old_rows = True

    def rehearsed_rows(self, ctx: LearningContext) -> set[int]:
        # The same seeded buffer learn() builds, so a speaker a capacity evicts entirely is
        # named; without a capacity this only filters the memory (no copy, no draw).
        buffer = ReplayBuffer(ctx.memory, self.config.capacity, self.config.seed)
        return {m.row for m in buffer.entries.values() if len(m.tensors["audio"])}

    def learn(self, ctx: LearningContext) -> StrategyOutcome:
        buffer = ReplayBuffer(ctx.memory, self.config.capacity, self.config.seed)
        plugin = ReplayPlugin(
            buffer, ctx.new_bank(), ctx, self.config.batch_size, self.config.new_fraction
        )
        loop = self.run_loop(ctx, plugin.draw, plugins=[plugin])
        memory = {k: m for k, m in ctx.memory.items() if k not in buffer.entries}
        memory.update(buffer.memory())
        return StrategyOutcome(self.config.iterations, loop.history, memory)
