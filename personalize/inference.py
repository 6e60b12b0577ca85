"""Generation from audio features of any length with a window-trained generator."""

from __future__ import annotations

import numpy as np
import torch

from personalize.data.audio import AUDIO_FPS
from personalize.data.experience import Windows
from personalize.data.poses import FPS, PoseStats
from personalize.errors import AudioError, DivergenceError
from personalize.model import GestureModel

CHUNK_BATCH = 64
"""Windows per forward pass when generating long audio."""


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
) -> np.ndarray:
    """Poses for audio features of any length.

    The audio is cut into 64-frame windows that overlap by half; overlapping outputs are
    cross-faded with a triangular weight so that window seams do not jump.

    Args:
        features: ``(T_a, 64)`` log-mel features at 100 fps.
        text: optional ``(T, D)`` text features at 15 fps.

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
    ramp = np.minimum(np.arange(1, WINDOW + 1), np.arange(WINDOW, 0, -1)).astype(np.float64)
    ramp = (ramp / ramp.max())[:, None]
    for s, window in zip(starts, z, strict=True):
        acc[s : s + WINDOW] += window * ramp
        weight[s : s + WINDOW] += ramp
    z_full = (acc / weight)[:frames].astype(np.float32)
    return stats.decode(z_full)
