"""Audio features: any waveform → the PATS ``log_mel_400`` representation (SPEC 2.2).

One extractor serves real files and the synthetic corpus, so the model never sees features made
by a path a user's audio does not take.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from personalize.errors import AudioError

SAMPLE_RATE = 16_000
N_FFT = 512
HOP_LENGTH = 160
WIN_LENGTH = 400
N_MELS = 64
FMIN = 125.0
FMAX = 7500.0
LOG_EPS = 1e-6
AUDIO_FPS = SAMPLE_RATE / HOP_LENGTH
"""Feature frames per second (100)."""

SILENCE_PEAK = 1e-4
"""Peak amplitude below which a whole clip counts as silent."""


def load_waveform(path: str | Path) -> tuple[np.ndarray, int]:
    """Read an audio file as float32 ``(samples,)`` or ``(samples, channels)`` and its rate.

    Uses soundfile (wav, flac, ogg) and falls back to librosa's decoder (mp3 and others).

    Raises:
        AudioError: if the file does not exist or cannot be decoded.
    """
    import soundfile as sf

    path = Path(path)
    if not path.is_file():
        raise AudioError(f"audio file {str(path)!r} does not exist")
    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=False)
        return data, int(rate)
    except Exception as sf_error:  # noqa: BLE001 - try the second decoder, then report both
        try:
            import librosa

            data, rate = librosa.load(str(path), sr=None, mono=False)
            return np.asarray(data, dtype=np.float32).T, int(rate)
        except Exception:  # noqa: BLE001
            raise AudioError(
                f"cannot read audio file {str(path)!r}: {sf_error}; "
                "use a wav, flac, ogg or mp3 file"
            ) from None


def _to_mono(wave: np.ndarray) -> np.ndarray:
    if wave.ndim == 1:
        return wave
    if wave.ndim == 2:
        # Accept (samples, channels) as soundfile returns and (channels, samples) as librosa does.
        channel_axis = 1 if wave.shape[1] <= 8 and wave.shape[0] > wave.shape[1] else 0
        return wave.mean(axis=channel_axis)
    raise AudioError(f"audio array has shape {wave.shape}; expected (samples,) or (samples, ch)")


def audio_features(
    audio: str | Path | np.ndarray,
    sample_rate: int | None = None,
    *,
    allow_silent: bool = False,
) -> np.ndarray:
    """Compute ``log_mel_400`` features of a waveform.

    Resamples to 16 kHz mono, takes the magnitude STFT (n_fft 512, hop 160, window 400,
    ``center=False``), 64 mel bands between 125 and 7500 Hz, then ``log(x + 1e-6)``.

    Args:
        audio: a file path (wav/flac/ogg/mp3) or a waveform array, mono ``(samples,)`` or
            multi-channel ``(samples, channels)``.
        sample_rate: the array's sample rate in Hz; required for arrays, ignored for files.
        allow_silent: accept a clip whose peak is below ``1e-4`` (useful for corpus padding);
            by default such a clip is an error because nothing can be generated from it.

    Returns:
        ``(T_a, 64)`` float32 features, about 100 frames per second.

    Raises:
        AudioError: unreadable file, missing or invalid sample rate, empty or too-short audio
            (under one 32 ms, 512-sample STFT frame), NaN/inf samples, or an all-silent clip.
    """
    import librosa

    if isinstance(audio, (str, Path)):
        wave, rate = load_waveform(audio)
        source = repr(str(audio))
    else:
        if sample_rate is None:
            raise AudioError("a waveform array needs its sample_rate (Hz)")
        wave, rate, source = np.asarray(audio), sample_rate, "the audio array"
    if not isinstance(rate, (int, np.integer)) or rate <= 0:
        raise AudioError(f"sample rate must be a positive integer in Hz, got {rate!r}")
    if not np.issubdtype(wave.dtype, np.number):
        raise AudioError(f"{source} is not numeric (dtype {wave.dtype})")
    wave = _to_mono(wave.astype(np.float32, copy=False))
    if wave.size == 0:
        raise AudioError(f"{source} is empty")
    if not np.all(np.isfinite(wave)):
        raise AudioError(f"{source} contains {int((~np.isfinite(wave)).sum())} NaN/inf samples")
    # With center=False every frame spans n_fft samples (the 400-sample window sits inside it).
    min_samples = math.ceil(N_FFT * rate / SAMPLE_RATE)
    if wave.size < min_samples:
        raise AudioError(
            f"{source} is too short: {wave.size / rate * 1000:.1f} ms, need at least "
            f"{N_FFT / SAMPLE_RATE * 1000:.0f} ms"
        )
    if not allow_silent and float(np.max(np.abs(wave))) < SILENCE_PEAK:
        raise AudioError(f"{source} is silent (peak amplitude below {SILENCE_PEAK:g})")
    if rate != SAMPLE_RATE:
        wave = librosa.resample(wave, orig_sr=int(rate), target_sr=SAMPLE_RATE)
    if wave.size < N_FFT:  # resampling can shave a sample off a borderline clip
        wave = np.pad(wave, (0, N_FFT - wave.size))
    return log_mel(wave)


def log_mel(wave_16k: np.ndarray) -> np.ndarray:
    """``log_mel_400`` of a 16 kHz mono waveform of at least ``N_FFT`` samples, unchecked.

    The one definition of the features (offline in :func:`audio_features`, chunk by chunk in
    :mod:`personalize.streaming`): magnitude STFT without centring, 64 mel bands, log.

    Returns:
        ``(T_a, 64)`` float32, ``T_a = 1 + (samples - N_FFT) // HOP_LENGTH``.
    """
    import librosa

    mel = librosa.feature.melspectrogram(
        y=wave_16k,
        sr=SAMPLE_RATE,
        n_fft=N_FFT,
        hop_length=HOP_LENGTH,
        win_length=WIN_LENGTH,
        center=False,
        power=1.0,
        n_mels=N_MELS,
        fmin=FMIN,
        fmax=FMAX,
    )
    return np.log(mel + LOG_EPS).T.astype(np.float32)


def audio_frames_for(pose_frames: int, pose_fps: float = 15.0) -> int:
    """Number of audio feature frames that cover ``pose_frames`` pose frames (427 for 64)."""
    return math.ceil(pose_frames * AUDIO_FPS / pose_fps)
