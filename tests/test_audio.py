"""Tests of the audio feature extractor (SPEC 2.2: PATS ``log_mel_400``)."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from personalize.data.audio import (
    AUDIO_FPS,
    HOP_LENGTH,
    N_FFT,
    N_MELS,
    SAMPLE_RATE,
    audio_features,
    audio_frames_for,
    load_waveform,
)
from personalize.errors import AudioError, PersonalizeError

_RNG = np.random.default_rng(0)
_FREQS = _RNG.uniform(150, 7000, 60)
_PHASES = _RNG.uniform(0, 2 * np.pi, 60)
_AMPS = _RNG.uniform(0.2, 1.0, 60)


def speech_like(rate: int, seconds: float = 2.0) -> np.ndarray:
    """A continuous broadband signal (60 partials under 7 kHz, 3 Hz envelope) at ``rate``."""
    t = np.arange(int(round(seconds * rate))) / rate
    env = 0.6 + 0.4 * np.sin(2 * np.pi * 3 * t)
    partials = zip(_AMPS, _FREQS, _PHASES, strict=True)
    x = sum(a * np.sin(2 * np.pi * f * t + p) for a, f, p in partials)
    return (0.02 * env * x).astype(np.float32)


def expected_frames(samples: int) -> int:
    """Frames of an STFT with center=False at 16 kHz (each frame spans n_fft samples)."""
    return 1 + (samples - N_FFT) // HOP_LENGTH


def test_mono_array_shape_dtype_and_rate():
    wave = speech_like(SAMPLE_RATE, 3.0)
    feats = audio_features(wave, SAMPLE_RATE)
    assert feats.dtype == np.float32 and feats.shape == (expected_frames(len(wave)), N_MELS)
    assert AUDIO_FPS == 100
    assert abs(len(feats) / 3.0 - 100) <= 1.5  # about 100 frames per second
    assert np.all(np.isfinite(feats))
    # log(x + 1e-6): the floor is log(1e-6), never below.
    assert feats.min() >= np.log(1e-6) - 1e-4


def test_stereo_is_the_mean_of_its_channels():
    left, right = speech_like(SAMPLE_RATE), 0.5 * speech_like(SAMPLE_RATE)
    mono = audio_features(0.5 * (left + right), SAMPLE_RATE)
    as_columns = audio_features(np.stack([left, right], axis=1), SAMPLE_RATE)  # soundfile
    as_rows = audio_features(np.stack([left, right], axis=0), SAMPLE_RATE)  # librosa
    np.testing.assert_allclose(as_columns, mono, atol=1e-5)
    np.testing.assert_allclose(as_rows, mono, atol=1e-5)


def test_44k_and_16k_of_the_same_signal_agree():
    a = audio_features(speech_like(16_000), 16_000)
    b = audio_features(speech_like(44_100), 44_100)
    assert abs(len(a) - len(b)) <= 1
    n = min(len(a), len(b))
    assert np.abs(a[:n] - b[:n]).mean() < 0.01  # log units
    assert np.corrcoef(a[:n].ravel(), b[:n].ravel())[0, 1] > 0.999


def test_file_input_matches_array_input(tmp_path):
    wave = speech_like(SAMPLE_RATE)
    path = tmp_path / "talk.wav"
    sf.write(path, wave, SAMPLE_RATE, subtype="FLOAT")
    np.testing.assert_array_equal(audio_features(path), audio_features(wave, SAMPLE_RATE))
    np.testing.assert_array_equal(audio_features(str(path)), audio_features(path))
    data, rate = load_waveform(path)
    assert rate == SAMPLE_RATE and data.shape == wave.shape


def test_integer_pcm_file_at_another_rate(tmp_path):
    wave = speech_like(22_050)
    path = tmp_path / "talk.wav"
    sf.write(path, wave, 22_050, subtype="PCM_16")
    feats = audio_features(path)
    ref = audio_features(speech_like(SAMPLE_RATE), SAMPLE_RATE)
    n = min(len(feats), len(ref))
    assert abs(len(feats) - len(ref)) <= 1
    assert np.abs(feats[:n] - ref[:n]).mean() < 0.05


@pytest.mark.parametrize(
    ("wave", "rate", "match"),
    [
        (np.zeros(0, np.float32), SAMPLE_RATE, "empty"),
        (speech_like(SAMPLE_RATE)[:399], SAMPLE_RATE, "too short"),
        (speech_like(SAMPLE_RATE)[:511], SAMPLE_RATE, "too short"),
        (speech_like(44_100)[:1400], 44_100, "too short"),
        (np.where(np.arange(16000) == 5, np.nan, speech_like(SAMPLE_RATE, 1.0)), SAMPLE_RATE,
         "1 NaN/inf"),
        (np.zeros(16000, np.float32), SAMPLE_RATE, "silent"),
        (np.full(16000, 1e-5, np.float32), SAMPLE_RATE, "silent"),
        (speech_like(SAMPLE_RATE), None, "needs its sample_rate"),
        (speech_like(SAMPLE_RATE), 0, "positive integer"),
        (speech_like(SAMPLE_RATE), -16000, "positive integer"),
        (speech_like(SAMPLE_RATE), 16000.5, "positive integer"),
        (np.array(["a", "b"] * 400), SAMPLE_RATE, "not numeric"),
        (np.zeros((2, 2, 400), np.float32), SAMPLE_RATE, "expected"),
    ],
)  # fmt: skip
def test_bad_arrays_are_audio_errors(wave, rate, match):
    with pytest.raises(AudioError, match=match):
        audio_features(wave, rate)


def test_audio_error_is_a_personalize_error():
    assert issubclass(AudioError, PersonalizeError) and issubclass(AudioError, ValueError)


@pytest.mark.parametrize(("rate", "samples"), [(16_000, N_FFT), (44_100, 1412), (8_000, 256)])
def test_shortest_accepted_clip_gives_one_frame(rate, samples):
    # One uncentered STFT frame needs n_fft = 512 samples at 16 kHz (32 ms).
    assert audio_features(speech_like(rate)[:samples], rate).shape == (1, 64)


def test_allow_silent():
    feats = audio_features(np.zeros(16000, np.float32), SAMPLE_RATE, allow_silent=True)
    assert feats.shape == (expected_frames(16000), 64)
    np.testing.assert_allclose(feats, np.log(1e-6), atol=1e-5)


def test_missing_and_unreadable_files(tmp_path):  # warns nothing: see test_audio_errors.py
    with pytest.raises(AudioError, match="does not exist"):
        audio_features(tmp_path / "nope.wav")
    garbage = tmp_path / "garbage.wav"
    garbage.write_bytes(b"RIFF\x00\x00not really a wave file" * 10)
    with pytest.raises(AudioError, match="cannot read audio file"):
        audio_features(garbage)
    with pytest.raises(AudioError, match="does not exist"):
        audio_features(tmp_path)  # a directory is not an audio file


def test_audio_frames_for_pose_windows():
    assert audio_frames_for(64) == 427  # 64 frames at 15 fps = 4.2667 s
    assert audio_frames_for(15) == 100
    assert audio_frames_for(1) == 7
