"""Window banks, batches and the batch rules: the one data path every training loop uses.

A :class:`WindowBank` holds one speaker's training windows as tensors on the training device,
already z-normalized and labelled with pose modes, and samples batches from them. The rules that
compose a batch from several banks live here too, once each, so that strategies state only which
banks they mix and with what share:

- :func:`new_speaker_rows`: how many rows of a batch go to the speaker being learned (the 1/j
  share of C-DiffGAN, replay and MeRGAN-JTR);
- :class:`SizeWeightedMix` (windows drawn uniformly from the union of banks) and
  :class:`SpeakerBalancedMix` (every bank equally likely per row);
- :class:`Rehearsal`: the new speaker's rows first, then rows of old speakers;
- :func:`pseudo_targets`: relabelling inputs through a frozen previous generator G_{j-1}.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal, Protocol

import numpy as np
import torch
from torch import nn

from personalize.data.experience import Windows
from personalize.data.poses import PoseStats
from personalize.errors import ConfigError, DataError
from personalize.model.modes import assign_modes


@dataclass
class Batch:
    """A training batch.

    Two row masks say what each row is; they are separate because they differ in rehearsal:
    replayed real windows of old speakers are ``adversarial`` but not ``current``; C-DiffGAN's
    remembered inputs with pseudo targets are neither; MeRGAN-JTR's pseudo pairs are
    ``adversarial`` (it treats them as real) but not ``current``.

    Attributes:
        audio: ``(B, T_a, 64)`` audio features.
        target: ``(B, T, 96)`` z-normalized target poses (real, or pseudo poses for
            remembered inputs); None for input-only rows whose target is not yet made.
        speaker: ``(B,)`` style-table rows.
        modes: ``(B, T)`` pose-mode labels of the target, or None.
        adversarial: ``(B,)`` bool, True where ``target`` is treated as real data: the
            discriminator and the style encoder see these rows as real, ``L_adv`` covers them,
            and with ``mixture="labels"`` their mode labels pick the sub-generator.
        current: ``(B,)`` bool, True for rows of the speaker being learned (every speaker in
            pretraining): the rows per-speaker terms such as DiffGAN's ``L_diff`` use, and
            whose complement C-DiffGAN's ``L_ccf`` aligns.
        text: ``(B, T, D)`` text features or None.
        audio_features: ``(B, hidden, T)`` the frozen audio encoder's output for ``audio``,
            when the bank cached it (:meth:`WindowBank.cache_audio_features`), else None.
        frames: pose frames the rows cover, when a plugin cut them shorter than the model's
            window (:class:`personalize.augment.RandomCrop`); None: the model's window.
    """

    audio: torch.Tensor
    target: torch.Tensor | None
    speaker: torch.Tensor
    modes: torch.Tensor | None
    adversarial: torch.Tensor
    current: torch.Tensor
    text: torch.Tensor | None = None
    audio_features: torch.Tensor | None = None
    frames: int | None = None

    @property
    def real(self) -> torch.Tensor:
        """Deprecated: the ``adversarial`` mask (``real`` meant two things; see the class)."""
        warnings.warn(
            "Batch.real is deprecated: use Batch.adversarial (rows shown to D as real) or "
            "Batch.current (rows of the speaker being learned)",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.adversarial

    def __len__(self) -> int:
        return len(self.audio)

    def select(self, rows: torch.Tensor | slice) -> Batch:
        """The sub-batch of ``rows`` (bool mask, indices or a slice)."""

        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t[rows]

        return Batch(
            audio=self.audio[rows],
            target=pick(self.target),
            speaker=self.speaker[rows],
            modes=pick(self.modes),
            adversarial=self.adversarial[rows],
            current=self.current[rows],
            text=pick(self.text),
            audio_features=pick(self.audio_features),
            frames=self.frames,
        )

    def shard(self, rank: int, world: int) -> Batch:
        """Rows ``rank, rank + world, …``: this process's share of a global batch."""
        return self.select(torch.arange(rank, len(self), world, device=self.audio.device))

    def with_target(self, target: torch.Tensor, modes: torch.Tensor | None = None) -> Batch:
        """The same batch with new targets (e.g. pseudo poses)."""
        return replace(self, target=target, modes=modes)


_FIELDS = ("audio", "target", "speaker", "modes", "adversarial", "current", "text",
           "audio_features")  # fmt: skip


def merge_batches(parts: list[Batch]) -> Batch:
    """Concatenate batches; targets/modes/text must be present in all parts or in none, and
    every part must cover the same number of frames."""

    def cat(name: str) -> torch.Tensor | None:
        values = [getattr(p, name) for p in parts]
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"cannot merge batches where only some have {name!r}")
        return torch.cat(values)

    frames = {p.frames for p in parts}
    if len(frames) > 1:
        lengths = sorted(frames, key=str)
        raise ValueError(f"cannot merge batches of different lengths: frames {lengths}")
    return Batch(**{name: cat(name) for name in _FIELDS}, frames=frames.pop() if frames else None)


class WindowBank:
    """One speaker's windows on a device, ready to sample.

    Args:
        windows: the speaker's training windows.
        stats: pose statistics for z-normalization.
        speaker: the speaker's style-table row.
        centers: ``(M, F)`` k-means mode centers for the mode labels (None: no labels).
        adversarial: whether D and ``L_adv`` treat these windows as real data
            (:attr:`Batch.adversarial`).
        current: whether these are windows of the speaker being learned
            (:attr:`Batch.current`); False for every bank of old speakers.
        keep_poses: False builds an input-only bank (reminiscences): poses are dropped.
        device: where the tensors live.
        real: deprecated; sets both ``adversarial`` and ``current``.
    """

    def __init__(
        self,
        windows: Windows,
        stats: PoseStats,
        speaker: int,
        centers: np.ndarray | None = None,
        *,
        adversarial: bool = True,
        current: bool = True,
        keep_poses: bool = True,
        device: torch.device | str = "cpu",
        real: bool | None = None,
    ):
        if real is not None:
            warnings.warn(
                "WindowBank(real=...) is deprecated: pass adversarial= and current=",
                DeprecationWarning,
                stacklevel=2,
            )
            adversarial = current = real
        self.speaker_row = int(speaker)
        self.adversarial = adversarial
        self.current = current
        self.audio = torch.from_numpy(np.ascontiguousarray(windows.audio)).to(device)
        self.text = (
            None if windows.text is None else torch.from_numpy(windows.text).float().to(device)
        )
        self.target: torch.Tensor | None = None
        self.modes: torch.Tensor | None = None
        self.audio_features: torch.Tensor | None = None
        self.weights: torch.Tensor | None = None
        """Sampling weight of every window on the CPU (None: uniform), where the batch
        sampler's generator draws, e.g. set by
        :class:`personalize.importance.AdversarialImportanceSampling`."""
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
        n, device = len(index), self.audio.device
        return Batch(
            audio=self.audio[index],
            target=None if self.target is None else self.target[index],
            speaker=torch.full((n,), self.speaker_row, dtype=torch.long, device=device),
            modes=None if self.modes is None else self.modes[index],
            adversarial=torch.full((n,), self.adversarial, dtype=torch.bool, device=device),
            current=torch.full((n,), self.current, dtype=torch.bool, device=device),
            text=None if self.text is None else self.text[index],
            audio_features=None if self.audio_features is None else self.audio_features[index],
        )

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` windows drawn with replacement (seeded by ``generator``): uniformly, or in
        proportion to :attr:`weights` when they are set."""
        if self.weights is None:
            return self.take(torch.randint(len(self), (n,), generator=generator))
        return self.take(torch.multinomial(self.weights, n, True, generator=generator))

    def all(self) -> Batch:
        """Every window, in order."""
        return self.take(torch.arange(len(self)))


# ---------------------------------------------------------------------------------------------
# Batch rules: how many rows the new speaker gets, and drawing rows from several banks.


class Sampler(Protocol):
    """Anything that draws ``n`` rows as a batch with a seeded generator."""

    def sample(self, n: int, generator: torch.Generator) -> Batch: ...


def new_speaker_rows(
    batch_size: int,
    speakers: int,
    share: float | None = None,
    *,
    rule: Literal["share", "floor"] = "share",
) -> int:
    """Rows of a batch that go to the speaker being learned when ``speakers`` are in play.

    With one speaker in play (nothing to rehearse) the whole batch is the new speaker's. Else
    ``j = speakers`` and:

    - ``rule="share"`` (replay, mergan-jtr): ``int(batch_size * share)`` with ``share`` 1/j
      unless given, at least 1 and at most ``batch_size``;
    - ``rule="floor"`` (cdiffgan, the published C-DiffGAN rule): ``batch_size // j``, with no
      minimum: with more speakers than rows the new speaker has no row in a batch.

    The two rules agree whenever ``j <= batch_size``, except where the float ``batch_size *
    (1/j)`` rounds below an integer (e.g. 49 rows and j = 49: 0.99999… gives 1 by the minimum;
    98 rows and j = 49 give 1 under ``share``, 2 under ``floor``); each strategy keeps the rule
    its results were measured with.
    """
    if speakers <= 1:
        return batch_size
    if rule == "floor":
        if share is not None:
            raise ConfigError("the floor rule is batch_size // j: it takes no share")
        return batch_size // speakers
    if share is None:
        share = 1 / speakers
    return min(batch_size, max(1, int(batch_size * share)))


def _draw_per_bank(banks: Sequence[WindowBank], which: torch.Tensor, generator) -> Batch:
    """Draw ``(which == i).sum()`` windows of bank i, bank by bank, and merge them."""
    parts = [
        bank.sample(int((which == i).sum()), generator)
        for i, bank in enumerate(banks)
        if int((which == i).sum())
    ]
    return merge_batches(parts)


class SizeWeightedMix:
    """Rows drawn uniformly from the union of ``banks``' windows (banks weigh by their size).

    Each draw picks every row's bank with probability proportional to its size, then that many
    windows of each bank in bank order.

    Raises:
        DataError: when the banks hold no window.
    """

    def __init__(self, banks: Sequence[WindowBank]):
        self.banks = list(banks)
        sizes = torch.tensor([len(b) for b in self.banks], dtype=torch.float64)
        if not self.banks or sizes.sum() == 0:
            raise DataError("no training windows to sample from")
        self.weights = sizes / sizes.sum()

    def __len__(self) -> int:
        return len(self.banks)

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` rows (seeded by ``generator``)."""
        which = torch.multinomial(self.weights, n, True, generator=generator)
        return _draw_per_bank(self.banks, which, generator)


class SpeakerBalancedMix:
    """Rows whose bank (speaker) is drawn uniformly, then a window of it uniformly."""

    def __init__(self, banks: Sequence[WindowBank]):
        self.banks = list(banks)
        if not self.banks:
            raise DataError("no training windows to sample from")

    def __len__(self) -> int:
        return len(self.banks)

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """``n`` rows (seeded by ``generator``)."""
        which = torch.randint(len(self.banks), (n,), generator=generator)
        return _draw_per_bank(self.banks, which, generator)


class Rehearsal:
    """Batches of ``n_new`` rows of the new speaker first, then rows of old speakers.

    Args:
        new: the new speaker's bank.
        old: draws the old speakers' rows (None, or ``n_new == batch_size``: none are drawn).
        batch_size: rows per batch.
        n_new: the new speaker's rows (:func:`new_speaker_rows`).
    """

    def __init__(self, new: WindowBank, old: Sampler | None, batch_size: int, n_new: int):
        self.new, self.old = new, old
        self.batch_size, self.n_new = batch_size, n_new

    def sample(self, generator: torch.Generator) -> Batch:
        """One batch (seeded by ``generator``): new rows, then old rows."""
        new = self.new.sample(self.n_new, generator)
        if self.old is None or self.n_new >= self.batch_size:
            return new
        return merge_batches([new, self.old.sample(self.batch_size - self.n_new, generator)])

    def __call__(self, loop) -> Batch:
        """The training loop's batch function (draws with ``loop.sampler``)."""
        return self.sample(loop.sampler)


# ---------------------------------------------------------------------------------------------
# Relabelling inputs through the frozen previous generator.


@torch.no_grad()
def pseudo_targets(
    generator: nn.Module, inputs: Batch, centers: np.ndarray | None, chunk: int = 64
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Pseudo targets G_{j-1}(X, e) of ``inputs`` and their mode labels.

    The frozen previous generator runs deterministically (zero noise: the poses users get from
    it) on each row's inputs X with the row's ``speaker`` e, ``chunk`` rows at a time; the
    poses are labelled with the same k-means ``centers`` as real poses (None: no labels).

    Returns:
        ``(B, T, 96)`` poses and ``(B, T)`` mode labels (or None), on the inputs' device.
    """
    poses, modes = [], []
    for start in range(0, len(inputs), chunk):
        part = inputs.select(slice(start, start + chunk))
        pose = generator(part.audio, part.speaker, part.text)[0]
        poses.append(pose)
        if centers is not None:
            labels = torch.from_numpy(assign_modes(pose.cpu().numpy(), centers))
            modes.append(labels.to(pose.device))
    return torch.cat(poses), (torch.cat(modes) if centers is not None else None)
