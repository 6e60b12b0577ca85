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

    Uses soundfile (wav, flac, ogg, mp3, aiff), then audioread's decoders of other formats (an
    installed ffmpeg, GStreamer or Core Audio reads m4a, webm, aac, wma, ...). The fallback is
    called directly rather than through ``librosa.load``, whose way to it warns twice on every
    use (and is deprecated), and without audioread's stdlib reader, which reads only what
    soundfile reads and leaks a file handle on tiny files. So a file that loads through the
    fallback loads quietly, and one that nothing reads gives one line naming the file and, in
    brief, what each decoder said. Other warnings pass through.

    Raises:
        AudioError: if the file does not exist or no decoder can read it.
    """
    import soundfile as sf

    path = Path(path)
    if not path.is_file():
        raise AudioError(f"audio file {str(path)!r} does not exist")
    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=False)
        return data, int(rate)
    except Exception as sf_error:  # noqa: BLE001 - try the other decoders, then report both
        try:
            return _decode_with_audioread(path)
        except Exception as fallback_error:  # noqa: BLE001
            raise AudioError(
                f"cannot read audio file {str(path)!r}: soundfile: {_decoder_said(sf_error)}; "
                f"{_fallback_said(fallback_error)}. Use a wav, flac, ogg or mp3 file"
            ) from None


class _NoFallbackDecoder(RuntimeError):
    """No decoder beyond soundfile is installed (no ffmpeg, GStreamer or Core Audio)."""


def _fallback_backends() -> list[type]:
    """audioread's installed decoders other than its stdlib reader (which soundfile covers)."""
    import warnings

    try:
        with warnings.catch_warnings():
            # audioread imports aifc, audioop and sunau, which Python 3.11-3.12 flag as
            # deprecated at import time: a note to audioread's authors, not to our users.
            warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"audioread\b")
            import audioread
            from audioread.rawread import RawAudioFile

            backends = audioread.available_backends()
    except ImportError:  # audioread comes with librosa < 1.0; later versions may not bring it
        return []
    return [backend for backend in backends if backend is not RawAudioFile]


def _decode_with_audioread(path: Path) -> tuple[np.ndarray, int]:
    """Decode ``path`` with audioread: float32 ``(samples,)`` or ``(samples, channels)``, rate."""
    backends = _fallback_backends()
    if not backends:
        raise _NoFallbackDecoder(
            "no other decoder is installed (install ffmpeg to read m4a, webm, aac and more)"
        )
    import audioread

    with audioread.audio_open(str(path), backends=backends) as reader:
        rate, channels = int(reader.samplerate), int(reader.channels)
        pcm = b"".join(reader)  # 16-bit signed little-endian PCM, channels interleaved
    data = np.frombuffer(pcm, dtype="<i2").astype(np.float32) / 32768.0
    if channels > 1:
        data = data[: len(data) - len(data) % channels].reshape(-1, channels)
    return data, rate


def _decoder_said(error: BaseException) -> str:
    """A decoder's error in brief, on one line (libsndfile's own words when it has them)."""
    said = getattr(error, "error_string", None) or str(error)
    said = " ".join(said.split()).rstrip(".") or type(error).__name__
    return said if len(said) <= 200 else said[:197] + "..."


def _fallback_said(error: BaseException) -> str:
    """What the audioread fallback said, for the error message."""
    if isinstance(error, _NoFallbackDecoder):
        return str(error)
    if type(error).__name__ == "NoBackendError":  # audioread's, without a message
        return "audioread: none of its decoders reads it"
    return f"audioread: {_decoder_said(error)}"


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
