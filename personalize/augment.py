"""Input augmentation while training, as loop plugins: audio masking, time stretching and
random cropping.

Issue 11 found that every model memorizes what it is trained on (the source model fits its 20
minutes to PCK 0.92 and scores 0.37 on held-out speech; an adapter fits its 2 minutes to 0.89)
and falls back to the speaker's average pose on new speech. Masking stretches of the input
(Park et al. 2019, "SpecAugment") is the standard regularizer of speech models against that:
a model that cannot rely on every frame of one recording has to read the speech more broadly.

:class:`AudioMasking` replaces, in each training window independently, ``time_masks`` runs of
at most ``time_width`` audio frames and ``freq_masks`` bands of at most ``freq_width`` mel bins
by the generator's audio mean (0 after its input normalization, so a mask carries no signal).
Widths are drawn uniformly in 0..width as in SpecAugment; time warping is left out. Targets,
labels and every other part of the batch are untouched, and the drawn batch itself is never
changed in place (a bank may share its tensors). The plugin draws from its own seeded
generator, restarted at every training run, so the loop's batch and noise draws are the same
with it as without it and one instance gives every run it is passed to the same masks.

:class:`TimeStretch` (twenty-first session) slows a random share of the new speaker's
windows down: it takes a stretch of ``1/rate`` of the window (``rate`` uniform in
1..``max_rate``, the start uniform) and resamples audio features, target poses and mode labels
to the window's length, so the speaker's gestures are seen over speech of another tempo with
the pairing kept. Only slowing is possible: a window holds no frames beyond its end, so a faster
version would need longer windows than the bank draws. That biases the seen tempo towards
slower motion (by at most ``(max_rate - 1) / 2`` on average over the stretched rows).

:class:`RandomCrop` (twenty-third session) cuts a share of the training batches to ``frames``
pose frames, each row at its own uniformly drawn start, with the audio (or the cached encoder
features), target poses, mode labels and text of the same span. A 2-minute subset is 28 whole
windows, so without it the generator sees each recording at one alignment only; a crop shows
the same speech and motion at many alignments and never changes their tempo or the lag between
them, which time stretching does. One batch has one length, so a crop takes every row of the
batch (replayed rows of other speakers too) and the generator produces ``frames`` frames for it
(:attr:`personalize.batching.Batch.frames`). With cached encoder features (a frozen encoder)
their frames are cut instead of the audio being re-encoded, so the encoder saw the whole window.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from pydantic import Field

from personalize.batching import Batch
from personalize.data.audio import AUDIO_FPS, audio_frames_for
from personalize.data.poses import FPS
from personalize.errors import ConfigError
from personalize.training import GanLoop, LoopPlugin, Settings, settings_error


class _SeededAugmentation(LoopPlugin):
    """What the augmentations share: bounded settings (``Config``), a random stream of their
    own, restarted at every training run, and (unless a subclass says otherwise) the raw audio
    of every batch.

    Every training run starts the stream again, so that one instance passed to several learns
    gives each the draws a fresh instance would (same seed, same model), and the loop's own
    batch and noise draws are the same with the plugin as without it.
    """

    Config: type[Settings]
    label: str  # what the plugin does, for messages: "audio masking"

    needs_raw_audio = True  # strategies then leave the encoder's features uncached

    def __init__(self, **raw) -> None:
        try:
            self.config = self.Config(**raw)
        except ValueError as error:
            raise settings_error(error, self.label, raw) from None
        self._rng = torch.Generator().manual_seed(self.config.seed)

    def before_training(self, loop: GanLoop) -> None:
        self._rng = torch.Generator().manual_seed(self.config.seed)

    def _require_raw_audio(self, batch: Batch) -> None:
        if batch.audio_features is not None:
            raise ConfigError(
                f"{self.label} needs the raw audio, but the batch carries cached audio-encoder "
                "features; do not cache them (WindowBank.cache_audio_features) with this plugin"
            )


class AudioMaskingConfig(Settings):
    """Bounds of the masks (SpecAugment's T, m_T, F, m_F)."""

    time_masks: int = Field(2, ge=0, le=16)
    time_width: int = Field(20, ge=0, le=1000)
    """Largest time mask, in audio frames (100 per second: 20 is 0.2 s, about a syllable)."""
    freq_masks: int = Field(2, ge=0, le=16)
    freq_width: int = Field(8, ge=0, le=64)
    """Largest frequency mask, in mel bins (of 64)."""
    seed: int = Field(0, ge=0, le=2**63 - 1)


class AudioMasking(_SeededAugmentation):
    """Masks time runs and mel bands of every training window's audio (see the module).

    Args:
        time_masks, time_width, freq_masks, freq_width: as :class:`AudioMaskingConfig`.
        seed: seeds the masks' draws.

    Raises:
        ConfigError: for a bound out of range, naming it.
    """

    Config, label = AudioMaskingConfig, "audio masking"

    def __init__(
        self,
        *,
        time_masks: int = 2,
        time_width: int = 20,
        freq_masks: int = 2,
        freq_width: int = 8,
        seed: int = 0,
    ):
        super().__init__(time_masks=time_masks, time_width=time_width, freq_masks=freq_masks,
                         freq_width=freq_width, seed=seed)  # fmt: skip

    def transform_batch(self, loop: GanLoop, batch: Batch) -> Batch:
        self._require_raw_audio(batch)
        fill = loop.model.generator.audio_mean.to(batch.audio.dtype)
        keep = mask_keep(batch.audio.shape, self.config, self._rng).to(batch.audio.device)
        return replace(batch, audio=torch.where(keep, batch.audio, fill))


def mask_keep(
    shape: torch.Size | tuple[int, int, int], config: AudioMaskingConfig, rng: torch.Generator
) -> torch.Tensor:
    """A ``(B, T_a, n_mels)`` bool tensor: False inside each window's drawn masks.

    Each mask's width is uniform in 0..width and its start uniform over the positions where
    it fits, per window and mask (SpecAugment's draws).
    """
    b, t, f = shape
    keep = torch.ones(b, t, f, dtype=torch.bool)
    for axis, count, width, size in (
        (1, config.time_masks, config.time_width, t),
        (2, config.freq_masks, config.freq_width, f),
    ):
        if not count or not width:
            continue
        width = min(width, size)
        widths = torch.randint(0, width + 1, (b, count), generator=rng)
        starts = (torch.rand(b, count, generator=rng) * (size - widths + 1)).long()
        index = torch.arange(size)
        inside = (index >= starts[..., None]) & (index < (starts + widths)[..., None])
        hit = inside.any(dim=1)  # (B, size)
        keep &= ~(hit[:, :, None] if axis == 1 else hit[:, None, :])
    return keep


class TimeStretchConfig(Settings):
    """How often and how much the new speaker's windows are slowed."""

    probability: float = Field(0.5, ge=0.0, le=1.0)
    """Share of the current speaker's rows that are stretched."""
    max_rate: float = Field(1.25, ge=1.0, le=2.0)
    """Largest slowdown: 1.25 plays 80 % of a window over its whole length."""
    seed: int = Field(0, ge=0, le=2**63 - 1)


class TimeStretch(_SeededAugmentation):
    """Slows a share of the new speaker's training windows (see the module).

    Only ``batch.current`` rows with a target are stretched (the speaker being learned);
    replayed or remembered rows of other speakers are left as they are. Audio features and
    text features are interpolated linearly in time, target poses too, mode labels take the
    nearest frame's label.

    Args:
        probability, max_rate, seed: as :class:`TimeStretchConfig`.

    Raises:
        ConfigError: for a setting out of range, naming it.
    """

    Config, label = TimeStretchConfig, "time stretching"

    def __init__(self, *, probability: float = 0.5, max_rate: float = 1.25, seed: int = 0):
        super().__init__(probability=probability, max_rate=max_rate, seed=seed)

    def transform_batch(self, loop: GanLoop, batch: Batch) -> Batch:
        self._require_raw_audio(batch)
        n = batch.speaker.shape[0]
        draw = torch.rand(n, generator=self._rng)
        rate = 1.0 + torch.rand(n, generator=self._rng) * (self.config.max_rate - 1.0)
        start = torch.rand(n, generator=self._rng) * (1.0 - 1.0 / rate)
        rows = (draw < self.config.probability) & batch.current.cpu()
        if batch.target is None or not bool(rows.any()):
            return batch
        rows = rows.to(batch.audio.device)
        start, rate = start.to(batch.audio.device), rate.to(batch.audio.device)

        def stretched(x: torch.Tensor | None, nearest: bool = False) -> torch.Tensor | None:
            if x is None:
                return None
            return torch.where(
                rows.view(-1, *[1] * (x.dim() - 1)), stretch(x, start, rate, nearest), x
            )

        return replace(
            batch,
            audio=stretched(batch.audio),
            target=stretched(batch.target),
            modes=stretched(batch.modes, nearest=True),
            text=stretched(batch.text),
        )


def stretch(
    x: torch.Tensor, start: torch.Tensor, rate: torch.Tensor, nearest: bool = False
) -> torch.Tensor:
    """Each row of ``x`` (``(B, T)`` or ``(B, T, C)``) slowed by ``rate`` from ``start``.

    Row b's output frame i shows the input at time ``(start[b] + (i + 0.5) / (T · rate[b]))``
    of the window (times in window lengths, frame centres at ``(j + 0.5) / T``), linearly
    interpolated between the two nearest frames, or the nearest frame with ``nearest``. The
    same ``start`` and ``rate`` therefore align streams of different frame rates (audio at 100
    frames a second, poses at 15). ``rate`` 1 and ``start`` 0 give ``x`` back.
    """
    b, t = x.shape[:2]
    centres = (torch.arange(t, dtype=torch.float64, device=x.device) + 0.5) / t
    times = start.double()[:, None] + centres[None, :] / rate.double()[:, None]  # (B, T)
    position = (times * t - 0.5).clamp(0, t - 1)
    if nearest:
        index = position.round().long()
        return torch.gather(x, 1, index if x.dim() == 2 else _expand(index, x))
    low = position.floor().long().clamp(max=t - 1)
    high = (low + 1).clamp(max=t - 1)
    weight = (position - low).to(x.dtype)
    if x.dim() == 2:
        return torch.lerp(x.gather(1, low), x.gather(1, high), weight)
    below, above = x.gather(1, _expand(low, x)), x.gather(1, _expand(high, x))
    return torch.lerp(below, above, weight[..., None])


def _expand(index: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return index[..., None].expand(-1, -1, *x.shape[2:])


class RandomCropConfig(Settings):
    """How often and how short the training batches are cut."""

    frames: int = Field(48, ge=8, le=1024)
    """Pose frames a cut batch covers (48 of the 64-frame window: 3.2 s of 4.3 s)."""
    probability: float = Field(0.5, ge=0.0, le=1.0)
    """Share of the batches that are cut (the others keep the model's window, the length that
    generation uses)."""
    seed: int = Field(0, ge=0, le=2**63 - 1)


class RandomCrop(_SeededAugmentation):
    """Cuts a share of the training batches to a shorter span at a random start per row (see
    the module).

    Args:
        frames, probability, seed: as :class:`RandomCropConfig`.

    Raises:
        ConfigError: for a setting out of range, naming it, and at the first batch when
            ``frames`` is not shorter than the batch's windows.
    """

    Config, label = RandomCropConfig, "random cropping"
    needs_raw_audio = False  # cached encoder features are cut like the audio

    def __init__(self, *, frames: int = 48, probability: float = 0.5, seed: int = 0):
        super().__init__(frames=frames, probability=probability, seed=seed)

    def transform_batch(self, loop: GanLoop, batch: Batch) -> Batch:
        length = self.config.frames
        window = batch.frames or loop.model.generator.config.window
        if length >= window:
            raise ConfigError(
                f"random cropping to {length} frames needs windows longer than that; the "
                f"batch's windows have {window} frames"
            )
        n = len(batch)
        cut = float(torch.rand((), generator=self._rng)) < self.config.probability
        starts = torch.randint(0, window - length + 1, (n,), generator=self._rng)
        if not cut:
            return batch
        return crop(batch, starts, length, window)


def crop(batch: Batch, starts: torch.Tensor, length: int, window: int) -> Batch:
    """Row b of ``batch`` cut to pose frames ``[starts[b], starts[b] + length)`` of its
    ``window`` frames, every stream with it.

    Audio frames follow the data layer's rule for a span (``personalize.data.experience.
    audio_span``: first frame ``round(start · 100 / 15)``, ``audio_frames_for(length)`` frames),
    so a cut window holds exactly the audio that a window of ``length`` frames cut from the
    recording at that start would.
    """
    device = batch.audio.device
    starts = starts.to(device)
    poses = starts[:, None] + torch.arange(length, device=device)  # (B, length)
    n_audio = audio_frames_for(length, FPS)
    first = torch.round(starts.double() * AUDIO_FPS / FPS).long()
    first = first.clamp(max=batch.audio.shape[1] - n_audio)
    audio = first[:, None] + torch.arange(n_audio, device=device)

    def along_time(x: torch.Tensor | None, index: torch.Tensor) -> torch.Tensor | None:
        if x is None:
            return None
        return torch.gather(x, 1, index if x.dim() == 2 else _expand(index, x))

    features = batch.audio_features
    if features is not None:  # (B, hidden, T): time is the last axis
        features = along_time(features.transpose(1, 2), poses).transpose(1, 2)
    return replace(
        batch,
        audio=along_time(batch.audio, audio),
        target=along_time(batch.target, poses),
        modes=along_time(batch.modes, poses),
        text=along_time(batch.text, poses),
        audio_features=features,
        frames=length,
    )
