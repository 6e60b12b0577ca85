"""Streaming generation: audio chunks in, 15-fps pose frames out as soon as they are decided.

:class:`GestureStream` is the live counterpart of :func:`personalize.inference.generate_sequence`.
It takes float32 PCM chunks of any size at any sample rate and returns, after each chunk, the
pose frames that no later audio can change any more.

How it works, stage by stage:

1. **Resampling** to 16 kHz with soxr's stateful ``ResampleStream`` (quality ``HQ``, the filter
   librosa's default ``soxr_hq`` uses offline): concatenated, its output is bit-identical to
   ``librosa.resample`` of the whole clip, and it lags its input by about 8 ms.
2. **Features**: each chunk completes some 512-sample STFT frames (hop 160, ``center=False``);
   only those frames are computed, with the same librosa call as
   :func:`personalize.data.audio.audio_features`, so the feature rows equal the offline ones.
3. **Windows**: the generator only knows 64-frame (4.27 s) windows. The stream runs it on the
   window that ends at pose frame ``e`` for every ``e`` on a grid of step ``hop``; a window that
   would start before the stream did is left-padded with the first feature frame.
4. **Cross-fade**: each window contributes its last ``fade`` frames, weighted by
   :func:`~personalize.inference.crossfade_weights` (a triangle, or with ``blend`` a hand-over
   over ``blend`` frames between windows), and each pose frame is the weighted mean of the
   windows that contributed to it, exactly as ``generate_sequence`` fades its half-overlapping
   windows. A frame is emitted once the last
   window that covers it has run, so the output does not depend on how the audio was chunked:
   a chunk boundary is never a seam.

Two settings matter (:data:`LATENCY_PRESETS`):

- ``"live"`` (``hop=1, fade=2``): one window per pose frame, lookahead about 90 ms. Each frame
  comes from the ends of the two windows that cover it; the frames differ from offline
  generation (a window's last frames see no future audio) and move faster (docs/live.md has
  the numbers).
- ``"offline"`` (``hop=32, fade=64, blend=8``): the offline scheme itself; the frames equal
  ``generate_sequence``'s, at the price of up to 4.3 s of lookahead.

Models with a text stream cannot stream (there is no live text): they raise ConfigError.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from personalize.data.audio import (
    HOP_LENGTH,
    N_FFT,
    N_MELS,
    SAMPLE_RATE,
    log_mel,
)
from personalize.data.experience import AUDIO_WINDOW, WINDOW
from personalize.data.poses import FPS, PoseStats
from personalize.errors import AudioError, ConfigError
from personalize.inference import (
    CROSSFADE_BLEND,
    crossfade_weights,
    generate_windows,
    pose_frames_for,
)
from personalize.model import GestureModel
from personalize.model.adapters import AdaptedGenerator

if TYPE_CHECKING:  # pragma: no cover
    from personalize.agent import Agent

MAX_CHANNELS = 8
"""Most channels a chunk may have (they are averaged to mono, as offline)."""


@dataclass(frozen=True)
class LatencyPreset:
    """A window grid: run the generator every ``hop`` pose frames, fade over ``fade`` frames
    (a triangle, or with ``blend`` a hand-over of ``blend`` frames: :func:`crossfade_weights`)."""

    hop: int
    fade: int
    blend: int | None = None


LATENCY_PRESETS: dict[str, LatencyPreset] = {
    "live": LatencyPreset(hop=1, fade=2),
    "offline": LatencyPreset(hop=WINDOW // 2, fade=WINDOW, blend=CROSSFADE_BLEND),
}
"""Named settings of :class:`GestureStream`: ``live`` (≈ 90 ms lookahead) and ``offline``
(frames equal to :func:`~personalize.inference.generate_sequence`, up to 4.3 s lookahead)."""


def _audio_start(pose_frame: int) -> int:
    """First feature frame of the window starting at ``pose_frame`` (as ``audio_span``)."""
    return round(pose_frame * (SAMPLE_RATE / HOP_LENGTH) / FPS)


def _samples_for_features(n: int) -> int:
    """16-kHz samples needed before feature frame ``n - 1`` is complete."""
    return (n - 1) * HOP_LENGTH + N_FFT


class _FeatureStream:
    """Incremental ``log_mel_400``: resample, buffer, compute the STFT frames a chunk completes."""

    def __init__(self, sample_rate: int):
        import soxr

        self.sample_rate = sample_rate
        self._resampler = (
            None
            if sample_rate == SAMPLE_RATE
            else soxr.ResampleStream(sample_rate, SAMPLE_RATE, 1, dtype="float32", quality="HQ")
        )
        self._buffer = np.zeros(0, np.float32)
        """16-kHz samples from ``self._buffer_start`` on (older ones are no longer needed)."""
        self._buffer_start = 0
        self.frames = 0
        """Feature frames computed so far."""
        self.samples_in = 0
        """Samples received at the input rate."""
        self.samples_16k = 0
        """Samples produced at 16 kHz."""

    def push(self, wave: np.ndarray) -> np.ndarray:
        """Feed mono float32 samples; return the ``(n, 64)`` feature frames they complete."""
        self.samples_in += len(wave)
        if self._resampler is not None:
            wave = self._resampler.resample_chunk(wave)
        return self._append(wave)

    def close(self) -> np.ndarray:
        """Flush the resampler (to offline's length) and return the last feature frames."""
        tail = np.zeros(0, np.float32)
        if self._resampler is not None:
            tail = self._resampler.resample_chunk(np.zeros(0, np.float32), last=True)
            # librosa.resample fixes the length to ceil(n * 16000 / rate): do the same.
            total = math.ceil(self.samples_in * SAMPLE_RATE / self.sample_rate)
            tail = tail[: max(0, total - self.samples_16k)]
            tail = np.pad(tail, (0, max(0, total - self.samples_16k - len(tail))))
        if 0 < self.samples_16k + len(tail) < N_FFT:  # offline pads a borderline clip
            tail = np.pad(tail, (0, N_FFT - self.samples_16k - len(tail)))
        return self._append(tail.astype(np.float32, copy=False))

    def _append(self, wave: np.ndarray) -> np.ndarray:
        self.samples_16k += len(wave)
        self._buffer = np.concatenate([self._buffer, wave]) if len(self._buffer) else wave
        available = self._buffer_start + len(self._buffer)
        n_total = 0 if available < N_FFT else 1 + (available - N_FFT) // HOP_LENGTH
        if n_total <= self.frames:
            return np.zeros((0, N_MELS), np.float32)
        lo = self.frames * HOP_LENGTH - self._buffer_start
        hi = _samples_for_features(n_total) - self._buffer_start
        features = log_mel(self._buffer[lo:hi])
        self.frames = n_total
        keep_from = n_total * HOP_LENGTH  # the first sample of the next frame
        self._buffer = self._buffer[keep_from - self._buffer_start :].copy()
        self._buffer_start = keep_from
        return features


def _materialize(generator: torch.nn.Module | None) -> torch.nn.Module | None:
    """An adapter's generator with its merged weights baked into a copy (same numbers, no
    per-call merge: a stream calls the generator 15 times a second)."""
    if not isinstance(generator, AdaptedGenerator):
        return generator
    with torch.no_grad():
        merged = {k: v.detach() for k, v in generator.adapter.merged(generator.base).items()}
        baked = copy.deepcopy(generator.base)
        state = baked.state_dict()
        state.update(merged)
        baked.load_state_dict(state)
    return baked.eval()


class GestureStream:
    """Turn streaming speech into pose frames with a fixed, stated lookahead.

    Example::

        stream = GestureStream.from_agent(agent, "oliver", sample_rate=48_000)
        for chunk in microphone_chunks():          # float32, any length
            for pose in stream.push(chunk):        # (52, 2) each, 15 per second
                draw(pose)
        last = stream.close()                      # the frames the end of speech decides

    Args:
        model: the agent's model (eval mode).
        stats: the agent's pose statistics.
        speaker_row: the speaker's style row.
        generator: the speaker's generator override (``Agent.generator_for``), or None.
        sample_rate: the chunks' sample rate in Hz (resampled to 16 kHz inside).
        latency: a :data:`LATENCY_PRESETS` name, ``"live"`` (default) or ``"offline"``.
        hop: pose frames between generator runs (overrides the preset).
        fade: trailing frames of each window that are cross-faded (overrides the preset);
            ``1 <= hop <= fade <= 64``.
        blend: frames over which one window hands over to the next (overrides the preset;
            None: a triangle over ``fade``). A preset's blend applies only when neither
            ``hop`` nor ``fade`` is given.
        normalized: emit ``(n, 96)`` z-normalized model vectors instead of ``(n, 52, 2)`` poses.

    Raises:
        ConfigError: bad settings, or a model with a text stream.
    """

    def __init__(
        self,
        model: GestureModel,
        stats: PoseStats,
        speaker_row: int,
        generator: torch.nn.Module | None = None,
        *,
        sample_rate: int = SAMPLE_RATE,
        latency: str = "live",
        hop: int | None = None,
        fade: int | None = None,
        blend: int | None = None,
        normalized: bool = False,
    ):
        if latency not in LATENCY_PRESETS:
            raise ConfigError(
                f"unknown latency {latency!r}; choose one of {', '.join(LATENCY_PRESETS)}"
            )
        preset = LATENCY_PRESETS[latency]
        if blend is None and hop is None and fade is None:
            blend = preset.blend
        hop = preset.hop if hop is None else hop
        fade = preset.fade if fade is None else fade
        if not (isinstance(hop, int) and isinstance(fade, int) and 1 <= hop <= fade <= WINDOW):
            raise ConfigError(f"need integers 1 <= hop <= fade <= {WINDOW}; got {hop}, {fade}")
        if isinstance(sample_rate, bool) or not isinstance(sample_rate, (int, np.integer)):
            raise ConfigError(f"sample_rate must be an integer in Hz, got {sample_rate!r}")
        if not 1000 <= int(sample_rate) <= 384_000:
            raise ConfigError(f"sample_rate must be between 1000 and 384000 Hz, got {sample_rate}")
        if model.config.text_dim:
            raise ConfigError("this model needs text features, which a live stream cannot give")
        if not 0 <= speaker_row < model.num_speakers:
            raise ConfigError(f"speaker row {speaker_row} is not in the model's style table")
        self.model = model.eval()
        self.stats = stats
        self.speaker_row = int(speaker_row)
        self.generator = _materialize(generator)
        self.sample_rate = int(sample_rate)
        self.hop, self.fade, self.blend = hop, fade, blend
        self.normalized = normalized
        self._ramp = crossfade_weights(fade, hop, blend)
        self._features = _FeatureStream(self.sample_rate)
        self._feat = np.zeros((0, N_MELS), np.float32)
        """Feature frames from absolute index ``self._feat_start`` on."""
        self._feat_start = 0
        self._first_feature: np.ndarray | None = None
        self._next_end = max(hop, fade)
        """End (exclusive pose frame) of the next window to run; a multiple of ``hop``."""
        self._next_end += (-self._next_end) % hop
        self._last_end: int | None = None
        """End of the last window run (None before the first)."""
        self._acc = np.zeros((0, model.config.pose_dim), np.float64)
        self._weight = np.zeros((0, 1), np.float64)
        self._emitted = 0
        """Pose frames emitted so far (index of the next frame)."""
        self._channels: int | None = None
        self.closed = False
        self.windows_run = 0
        """Generator windows computed so far (for benchmarks)."""

    # -- construction from an agent --------------------------------------------------------
    @classmethod
    def from_agent(cls, agent: Agent, speaker: str, **settings) -> GestureStream:
        """A stream of ``speaker``'s gestures from an agent (adapter speakers through their
        adapters); ``settings`` are the constructor's keyword arguments.

        Raises:
            UnknownSpeakerError: for a speaker the agent does not know.
        """
        row = agent.registry.get(speaker).row
        return cls(agent.model, agent.stats, row, agent.generator_for(speaker), **settings)

    # -- what the stream promises ------------------------------------------------------------
    @property
    def frames_emitted(self) -> int:
        """Pose frames returned so far; the next frame returned has this index."""
        return self._emitted

    @property
    def seconds_received(self) -> float:
        """Seconds of audio pushed so far."""
        return self._features.samples_in / self.sample_rate

    @property
    def lookahead_s(self) -> float:
        """Algorithmic latency: the most audio past the end of a pose frame that must have
        arrived before the frame is emitted (the generator's window grid and the STFT frame;
        the resampler adds about 8 ms when the rate is not 16 kHz). Chunking adds up to one
        chunk on top, computing the chunk adds its compute time."""
        worst = 0.0
        for t in range(4 * WINDOW, 4 * WINDOW + 3 * self.hop * 2 + 3):  # one full period
            last_end = (t + self.fade) // self.hop * self.hop  # last window covering t
            feats = _audio_start(last_end - WINDOW) + AUDIO_WINDOW
            needed = _samples_for_features(feats) / SAMPLE_RATE
            worst = max(worst, needed - (t + 1) / FPS)
        return worst

    # -- streaming -----------------------------------------------------------------------------
    def push(self, chunk: np.ndarray) -> np.ndarray:
        """Feed one chunk of float32 PCM; return the pose frames it decided.

        Args:
            chunk: ``(samples,)`` mono or ``(samples, channels)`` float32 samples (in [-1, 1]
                for speech at its usual level); any length, including 0.

        Returns:
            ``(n, 52, 2)`` poses (``(n, 96)`` when ``normalized``), ``n >= 0``, following the
            frames of earlier calls (:attr:`frames_emitted`).

        Raises:
            AudioError: a chunk that is not float32, has a bad shape, a changed channel count,
                or NaN/inf samples; the stream is unchanged and can go on.
            ConfigError: after :meth:`close`.
        """
        if self.closed:
            raise ConfigError("this stream is closed; start a new one")
        wave = self._check(chunk)
        return self._advance(self._features.push(wave), final=False)

    def close(self) -> np.ndarray:
        """End of speech: return the remaining frames, ended as offline generation ends a clip
        (the last window edge-padded); ``round(T_a * 15 / 100)`` frames in all."""
        if self.closed:
            raise ConfigError("this stream is already closed")
        self.closed = True
        return self._advance(self._features.close(), final=True)

    def run(self, chunks: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
        """Generator form: yield the frames each chunk decides, then those of :meth:`close`."""
        for chunk in chunks:
            frames = self.push(chunk)
            if len(frames):
                yield frames
        frames = self.close()
        if len(frames):
            yield frames

    # -- internals -----------------------------------------------------------------------------
    def _check(self, chunk: np.ndarray) -> np.ndarray:
        if not isinstance(chunk, np.ndarray):
            raise AudioError(f"an audio chunk must be a numpy array, got {type(chunk).__name__}")
        if chunk.dtype != np.float32:
            hint = " (divide int16 PCM by 32768)" if chunk.dtype == np.int16 else ""
            raise AudioError(f"an audio chunk must be float32, got {chunk.dtype}{hint}")
        if chunk.ndim == 2 and 1 <= chunk.shape[1] <= MAX_CHANNELS:
            channels = chunk.shape[1]
        elif chunk.ndim == 1:
            channels = 1
        else:
            raise AudioError(
                f"an audio chunk has shape {chunk.shape}; expected (samples,) or "
                f"(samples, channels) with at most {MAX_CHANNELS} channels"
            )
        if self._channels is not None and channels != self._channels and len(chunk):
            raise AudioError(
                f"this stream's chunks had {self._channels} channel(s); this one has {channels}"
            )
        if not np.all(np.isfinite(chunk)):
            raise AudioError(
                f"an audio chunk contains {int((~np.isfinite(chunk)).sum())} NaN/inf samples"
            )
        if len(chunk):
            self._channels = channels
        wave = chunk if chunk.ndim == 1 else chunk.mean(axis=1, dtype=np.float32)
        return np.ascontiguousarray(wave, dtype=np.float32)

    def _advance(self, new_features: np.ndarray, *, final: bool) -> np.ndarray:
        if len(new_features):
            if self._first_feature is None:
                self._first_feature = new_features[:1].copy()
            self._feat = np.concatenate([self._feat, new_features])
        total_features = self._feat_start + len(self._feat)
        total_frames = pose_frames_for(total_features) if total_features else 0
        ends: list[int] = []
        e, last = self._next_end, self._last_end
        while True:
            if final:  # offline ends with the first window that reaches the last frame
                if total_frames == 0 or (last is not None and last >= total_frames):
                    break
            elif _audio_start(e - WINDOW) + AUDIO_WINDOW > total_features:
                break
            ends.append(e)
            last, e = e, e + self.hop
        if ends:
            spans = np.stack([self._span(end - WINDOW) for end in ends])
            z = generate_windows(self.model, spans, self.speaker_row, None, self.generator)
            self.windows_run += len(ends)
            for end, window in zip(ends, z, strict=True):
                self._add(end, window[WINDOW - self.fade :])
            self._last_end, self._next_end = ends[-1], ends[-1] + self.hop
        decided = total_frames if final else self._next_end - self.fade
        out = self._take(max(self._emitted, decided))
        self._trim()
        return out

    def _span(self, start: int) -> np.ndarray:
        """Feature frames of the window starting at pose frame ``start`` (edge-padded both
        ends: before the stream began with its first frame, past its end with its last)."""
        a0 = _audio_start(start)
        index = np.arange(a0, a0 + AUDIO_WINDOW) - self._feat_start
        if len(self._feat) == 0:
            return np.zeros((AUDIO_WINDOW, N_MELS), np.float32)
        head = index < -self._feat_start  # before the first feature frame of the stream
        index = np.clip(index, 0, len(self._feat) - 1)
        span = self._feat[index]
        if head.any():
            span[head] = self._first_feature
        return span

    def _add(self, end: int, tail: np.ndarray) -> None:
        lo = end - self.fade
        need = end - self._emitted
        if need > len(self._acc):
            grow = need - len(self._acc)
            self._acc = np.concatenate([self._acc, np.zeros((grow, tail.shape[-1]))])
            self._weight = np.concatenate([self._weight, np.zeros((grow, 1))])
        first = max(lo, self._emitted)  # frames before the first emitted one are already out
        i0, i1 = first - self._emitted, end - self._emitted
        self._acc[i0:i1] += tail[first - lo :] * self._ramp[first - lo :]
        self._weight[i0:i1] += self._ramp[first - lo :]

    def _take(self, upto: int) -> np.ndarray:
        n = min(upto - self._emitted, len(self._acc))
        z = (self._acc[:n] / self._weight[:n]).astype(np.float32)
        self._acc, self._weight = self._acc[n:], self._weight[n:]
        self._emitted += n
        if self.normalized:
            return z
        return self.stats.decode(z) if n else np.zeros((0, 52, 2), np.float32)

    def _trim(self) -> None:
        """Drop feature frames no future window reads (a stream may run for hours)."""
        first_needed = _audio_start(self._next_end - WINDOW) - self._feat_start
        if first_needed > 0:
            drop = min(first_needed, max(0, len(self._feat) - 1))
            self._feat = self._feat[drop:]
            self._feat_start += drop


__all__ = ["GestureStream", "LATENCY_PRESETS", "LatencyPreset"]
