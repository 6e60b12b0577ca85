"""Generation from audio features of any length with a window-trained generator."""

from __future__ import annotations

import numpy as np
import torch

from personalize.data.audio import AUDIO_FPS
from personalize.data.experience import Windows
from personalize.data.poses import FPS, PoseStats
from personalize.errors import AudioError, ConfigError, DivergenceError
from personalize.model import GestureModel

CHUNK_BATCH = 64
"""Windows per forward pass when generating long audio."""

CROSSFADE_BLEND = 8
"""Frames (0.53 s) over which :func:`generate_sequence` blends one window into the next.

Each frame comes from the middle half of one window, except these frames around each seam,
where two windows are averaged. Blending across the whole 32-frame overlap (the scheme of
0.1.0) averaged every frame of two windows, which smooths away motion: the adapter's held-out
clips kept 0.49-0.82 of the truth's spread that way, against 0.51-0.87 with 8 frames, at the
same PCK (within 0.006) and a lower FID, with the clips' 99th-percentile speed and
acceleration still below the truth's, so the shorter seams do not jump
(``bench/bench_sequence.py``, numbers in docs/results.md)."""

CROSSFADE_FLOOR = 1e-6
"""Weight of a window's frames outside its blend: where no other window covers a frame (the
clip's ends), that window alone decides it; elsewhere its share is negligible."""


def crossfade_weights(length: int, hop: int, blend: int | None = None) -> np.ndarray:
    """``(length, 1)`` weights of a window's frames when windows every ``hop`` frames are
    averaged into one sequence.

    Consecutive windows share ``length - hop`` frames. With ``blend``, a window has weight 1
    on its own frames and hands over to the next window linearly over ``blend`` frames in the
    middle of each shared stretch (``blend == length - hop`` is the full triangle). ``None``:
    a triangle over the whole window whatever the hop (the streaming presets' shape).

    Raises:
        ConfigError: if ``blend`` does not fit the shared stretch (``1 <= blend <=
            length - hop``, with ``length - hop - blend`` even so that it is centred).
    """
    if blend is None:
        ramp = np.minimum(np.arange(1, length + 1), np.arange(length, 0, -1)).astype(np.float64)
        return (ramp / ramp.max())[:, None]
    shared = length - hop
    if (
        isinstance(blend, bool)
        or not isinstance(blend, (int, np.integer))
        or not (1 <= blend <= shared and (shared - blend) % 2 == 0)
    ):
        raise ConfigError(
            f"a cross-fade of {blend!r} frames does not fit windows of {length} frames every "
            f"{hop}: need 1 <= blend <= {shared} with {shared} - blend even"
        )
    start = (shared - blend) // 2
    rise = np.arange(1, blend + 1, dtype=np.float64) / blend
    weights = np.full(length, CROSSFADE_FLOOR)
    weights[start : start + blend] = rise
    weights[start + blend : hop + start] = 1.0
    weights[hop + start : hop + start + blend] = rise[::-1]
    return weights[:, None]


def pose_frames_for(audio_frames: int) -> int:
    """Pose frames (15 fps) covered by ``audio_frames`` feature frames (100 fps)."""
    return max(1, round(audio_frames * FPS / AUDIO_FPS))


@torch.no_grad()
def generate_windows(
    model: GestureModel,
    audio: np.ndarray,
    speaker_row: int,
    text: np.ndarray | None = None,
    generator: torch.nn.Module | None = None,
) -> np.ndarray:
    """z-normalized poses ``(N, 64, 96)`` for ``(N, 427, 64)`` aligned audio windows.

    ``generator`` replaces ``model.generator`` (e.g. seen through a speaker's adapter).

    Raises:
        DivergenceError: if the output holds NaN or infinite values (a diverged model).
    """
    gen = generator if generator is not None else model.generator
    device = model.device
    outs = []
    for i in range(0, len(audio), CHUNK_BATCH):
        a = torch.from_numpy(np.ascontiguousarray(audio[i : i + CHUNK_BATCH])).to(device)
        t = None if text is None else torch.from_numpy(text[i : i + CHUNK_BATCH]).float().to(device)
        s = torch.full((len(a),), speaker_row, dtype=torch.long, device=device)
        outs.append(gen(a, s, t)[0].cpu().numpy())
    z = np.concatenate(outs)
    if not np.isfinite(z).all():
        # A diverged model must never hand NaN poses to a caller (or a file): refuse instead.
        raise DivergenceError(
            f"the generator produced {int((~np.isfinite(z)).sum())} NaN/inf values for speaker "
            f"row {speaker_row}; its weights have diverged. Roll the agent back to an earlier "
            "version (personalize rollback) or learn the speaker again"
        )
    return z


def generate_for_windows(
    model: GestureModel,
    stats: PoseStats,
    windows: Windows,
    speaker_row: int,
    generator: torch.nn.Module | None = None,
) -> np.ndarray:
    """Neck-relative poses ``(N, 64, 52, 2)`` generated for a batch of windows."""
    z = generate_windows(model, windows.audio, speaker_row, windows.text, generator)
    return stats.decode(z)


def generate_sequence(
    model: GestureModel,
    stats: PoseStats,
    features: np.ndarray,
    speaker_row: int,
    text: np.ndarray | None = None,
    generator: torch.nn.Module | None = None,
    blend: int | None = CROSSFADE_BLEND,
) -> np.ndarray:
    """Poses for audio features of any length.

    The audio is cut into 64-frame windows that overlap by half; each frame comes from the
    middle of a window, and consecutive windows are cross-faded over ``blend`` frames around
    each seam so that seams do not jump (:func:`crossfade_weights`; 32 or None: every frame
    blended from two windows, the scheme of 0.1.0).

    Args:
        features: ``(T_a, 64)`` log-mel features at 100 fps.
        text: optional ``(T, D)`` text features at 15 fps.
        blend: frames of each cross-fade (:data:`CROSSFADE_BLEND`).

    Returns:
        ``(T, 52, 2)`` neck-relative poses at 15 fps, ``T = round(T_a * 15 / 100)``.
    """
    from personalize.data.experience import WINDOW, audio_span

    features = np.asarray(features, dtype=np.float32)
    if features.ndim != 2 or features.shape[1] != model.config.n_mels:
        raise AudioError(
            f"audio features have shape {features.shape}; expected (T_a, {model.config.n_mels})"
        )
    if not np.all(np.isfinite(features)):
        raise AudioError("audio features contain NaN/inf values")
    frames = pose_frames_for(len(features))
    hop = WINDOW // 2
    ramp = crossfade_weights(WINDOW, hop, blend)
    starts = list(range(0, max(1, frames - WINDOW + hop), hop)) or [0]
    audio = np.stack([audio_span(features, s, WINDOW) for s in starts])
    text_w = None
    if text is not None:
        text = np.asarray(text, dtype=np.float32)
        pad = max(0, starts[-1] + WINDOW - len(text))
        text = np.concatenate([text, np.repeat(text[-1:], pad, axis=0)]) if pad else text
        text_w = np.stack([text[s : s + WINDOW] for s in starts])
    z = generate_windows(model, audio, speaker_row, text_w, generator)
    total = starts[-1] + WINDOW
    acc = np.zeros((total, z.shape[-1]), np.float64)
    weight = np.zeros((total, 1), np.float64)
    for s, window in zip(starts, z, strict=True):
        acc[s : s + WINDOW] += window * ramp
        weight[s : s + WINDOW] += ramp
    z_full = (acc / weight)[:frames].astype(np.float32)
    return stats.decode(z_full)
