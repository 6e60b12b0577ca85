"""Window banks and batches: the one data path every training loop uses.

A :class:`WindowBank` holds one speaker's training windows as tensors on the training device,
already z-normalized and labelled with pose modes, and samples batches from them. Strategies mix
banks (new speaker, replay buffer, reminiscences) through :func:`merge_batches`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from personalize.data.experience import Windows
from personalize.data.poses import PoseStats
from personalize.model.modes import assign_modes


@dataclass
class Batch:
    """A training batch.

    Attributes:
        audio: ``(B, T_a, 64)`` audio features.
        target: ``(B, T, 96)`` z-normalized target poses (real, or pseudo poses for
            remembered inputs); None for input-only rows whose target is not yet made.
        speaker: ``(B,)`` style-table rows.
        modes: ``(B, T)`` pose-mode labels of the target, or None.
        real: ``(B,)`` bool, True where ``target`` is real data of the speaker being learned;
            the discriminator and ``L_adv`` see only these rows.
        text: ``(B, T, D)`` text features or None.
        audio_features: ``(B, hidden, T)`` the frozen audio encoder's output for ``audio``,
            when the bank cached it (:meth:`WindowBank.cache_audio_features`), else None.
    """

    audio: torch.Tensor
    target: torch.Tensor | None
    speaker: torch.Tensor
    modes: torch.Tensor | None
    real: torch.Tensor
    text: torch.Tensor | None = None
    audio_features: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.audio)

    def select(self, rows: torch.Tensor) -> Batch:
        """The sub-batch of ``rows`` (bool mask or indices)."""

        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[rows]

        return Batch(
            audio=self.audio[rows],
            target=pick(self.target),
            speaker=self.speaker[rows],
            modes=pick(self.modes),
            real=self.real[rows],
            text=pick(self.text),
            audio_features=pick(self.audio_features),
        )

    def shard(self, rank: int, world: int) -> Batch:
        """Rows ``rank, rank + world, …``: this process's share of a global batch."""
        return self.select(torch.arange(rank, len(self), world, device=self.audio.device))

    def with_target(self, target: torch.Tensor, modes: torch.Tensor | None = None) -> Batch:
        """The same batch with new targets (e.g. pseudo poses)."""
        return replace(self, target=target, modes=modes)


def merge_batches(parts: list[Batch]) -> Batch:
    """Concatenate batches; targets/modes/text must be present in all parts or in none."""

    def cat(name: str) -> torch.Tensor | None:
        values = [getattr(p, name) for p in parts]
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"cannot merge batches where only some have {name!r}")
        return torch.cat(values)

    return Batch(
        audio=cat("audio"),
        target=cat("target"),
        speaker=cat("speaker"),
        modes=cat("modes"),
        real=cat("real"),
        text=cat("text"),
        audio_features=cat("audio_features"),
    )


class WindowBank:
    """One speaker's windows on a device, ready to sample.

    Args:
        windows: the speaker's training windows.
        stats: pose statistics for z-normalization.
        speaker: the speaker's style-table row.
        centers: ``(M, F)`` k-means mode centers for the mode labels (None: no labels).
        real: whether these windows are real data of the speaker being learned.
        keep_poses: False builds an input-only bank (reminiscences): poses are dropped.
        device: where the tensors live.
    """

    def __init__(
        self,
        windows: Windows,
        stats: PoseStats,
        speaker: int,
        centers: np.ndarray | None = None,
        *,
        real: bool = True,
        keep_poses: bool = True,
        device: torch.device | str = "cpu",
    ):
        self.speaker_row = int(speaker)
        self.real = real
        self.audio = torch.from_numpy(np.ascontiguousarray(windows.audio)).to(device)
        self.text = (
            None if windows.text is None else torch.from_numpy(windows.text).float().to(device)
        )
        self.target: torch.Tensor | None = None
        self.modes: torch.Tensor | None = None
        self.audio_features: torch.Tensor | None = None
        if keep_poses:
            z = stats.encode(windows.poses)
            self.target = torch.from_numpy(z).to(device)
            if centers is not None:
                self.modes = torch.from_numpy(assign_modes(z, centers)).to(device)

    def __len__(self) -> int:
        return len(self.audio)

    @torch.no_grad()
    def cache_audio_features(self, generator, chunk: int = 64) -> None:
        """Compute the audio encoder's features of every window once.

        Exact only while the encoder does not train: the training loop refuses batches that
        carry them when encoder parameters are trainable. The encoder is per-window
        (GroupNorm, no dropout), so its train and eval outputs agree.
        """
        parts = [
            generator.encode_audio(self.audio[i : i + chunk]) for i in range(0, len(self), chunk)
        ]
        self.audio_features = torch.cat(parts) if parts else None

    def set_targets(self, target: torch.Tensor, modes: torch.Tensor | None = None) -> None:
        """Give an input-only bank its targets (e.g. pseudo poses of a frozen generator)."""
        if len(target) != len(self):
            raise ValueError(f"{len(target)} targets for a bank of {len(self)} windows")
        self.target, self.modes = target, modes

    def take(self, index: torch.Tensor) -> Batch:
        """The windows at ``index`` as a batch."""
        index = index.to(self.audio.device)
        n = len(index)
        return Batch(
            audio=self.audio[index],
            target=None if self.target is None else self.target[index],
            speaker=torch.full((n,), self.speaker_row, dtype=torch.long, device=self.audio.device),
            modes=None if self.modes is None else self.modes[index],
            real=torch.full((n,), self.real, dtype=torch.bool, device=self.audio.device),
            text=None if self.text is None else self.text[index],
            audio_features=None if self.audio_features is None else self.audio_features[index],
        )

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` windows drawn uniformly with replacement (seeded by ``generator``)."""
        return self.take(torch.randint(len(self), (n,), generator=generator))

    def all(self) -> Batch:
        """Every window, in order."""
        return self.take(torch.arange(len(self)))
