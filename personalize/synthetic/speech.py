"""What is said and how it sounds: syllable events and their source-filter waveform.

:func:`speech_events` draws the phrases and syllables of a clip (the score that both the audio
and the motion are made from), :func:`render_speech` turns them into a 16 kHz waveform in a
speaker's :class:`~personalize.synthetic.styles.Voice`, and :func:`energy_envelope` pools audio
features onto pose frames (the audio-side signal the gestures are tied to).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from personalize.data.audio import AUDIO_FPS, SAMPLE_RATE, WIN_LENGTH
from personalize.data.poses import FPS
from personalize.errors import DataError
from personalize.synthetic.styles import Voice

_VOWELS = np.array(  # F1, F2, F3 in Hz of a, e, i, o, u, schwa (adult male)
    [[730, 1090, 2440], [530, 1840, 2480], [270, 2290, 3010],
     [570, 840, 2410], [300, 870, 2240], [500, 1500, 2500]], dtype=np.float64,
)  # fmt: skip
_BANDWIDTHS = np.array([80.0, 100.0, 150.0])
_NUCLEUS_RMS = 0.1  # waveform RMS of a nucleus at 0 dB
_NOISE_RMS = 0.003  # room-noise floor


@dataclass(frozen=True)
class SpeechEvents:
    """The syllables of one clip, the score both the audio and the motion are made from.

    All arrays have one entry per syllable, in time order.

    Attributes:
        seconds: clip duration.
        onset: syllable start, seconds.
        duration: syllable duration (consonant plus nucleus), seconds.
        consonant: 0 none, 1 fricative, 2 burst.
        consonant_s: consonant duration, seconds.
        vowel: index of the nucleus vowel (a, e, i, o, u, schwa).
        f0_start: nucleus pitch at its start, Hz.
        f0_end: nucleus pitch at its end, Hz.
        level_db: nucleus loudness relative to the speaker's level, dB.
        stressed: whether the syllable carries stress.
        z_pitch: pitch-level latent of a stressed syllable (standard normal; 0 unstressed).
        z_length: length latent of a stressed syllable.
        z_loud: loudness latent of a stressed syllable.
        phrase: index of the phrase the syllable belongs to.
    """

    seconds: float
    onset: np.ndarray
    duration: np.ndarray
    consonant: np.ndarray
    consonant_s: np.ndarray
    vowel: np.ndarray
    f0_start: np.ndarray
    f0_end: np.ndarray
    level_db: np.ndarray
    stressed: np.ndarray
    z_pitch: np.ndarray
    z_length: np.ndarray
    z_loud: np.ndarray
    phrase: np.ndarray

    def __len__(self) -> int:
        return len(self.onset)

    @property
    def nucleus_center(self) -> np.ndarray:
        """Centre of each voiced nucleus, seconds: the moment a stroke is aligned to."""
        return self.onset + self.consonant_s + 0.5 * (self.duration - self.consonant_s)


def speech_events(voice: Voice, seconds: float, rng: np.random.Generator) -> SpeechEvents:
    """Draw the phrases and syllables of a clip of ``seconds`` for a voice.

    Phrases of 3 + Poisson(5) syllables are separated by pauses around ``voice.pause_s``. About a
    third of the syllables are stressed (never two in a row, at least one per phrase). A
    stressed syllable gets independent standard-normal latents for pitch level, length and
    loudness: pitch ``base * (1.25 + 0.14 z)``, duration ``(1.45 + 0.28 z) / rate``, level
    ``2.5 z`` dB. Unstressed syllables follow the phrase declination (pitch falls 16 % and
    level 3 dB over the phrase).
    """
    rows: list[tuple] = []
    t = 0.25 + 0.3 * float(rng.random())
    end = seconds - 0.1
    base_d = 1.0 / voice.syllable_rate
    phrase = 0
    while t < end - 0.3:
        n = 3 + int(rng.poisson(5))
        stress = rng.random(n) < 0.4
        stress[1:] &= ~stress[:-1]
        if not stress.any():
            stress[int(rng.integers(n))] = True
        for j in range(n):
            u = j / max(1, n - 1)
            if stress[j]:
                zp, zl, zv = (float(z) for z in rng.standard_normal(3))
                dur = base_d * float(np.clip(1.45 + 0.28 * zl, 0.7, 2.4))
                f0 = voice.pitch_hz * (1.25 + 0.14 * zp) * (1.02 - 0.04 * u)
                level = 2.5 * zv
            else:
                zp = zl = zv = 0.0
                dur = base_d * 0.85 * float(np.exp(0.18 * rng.standard_normal()))
                f0 = voice.pitch_hz * (1.06 - 0.16 * u) * (1 + 0.03 * rng.standard_normal())
                level = -7.0 - 3.0 * u + 1.5 * float(rng.standard_normal())
            if t + dur > end:
                break
            kind = int(rng.choice(3, p=[0.3, 0.4, 0.3]))
            cons = (0.0, rng.uniform(0.05, 0.09), rng.uniform(0.02, 0.035))[kind]
            cons = min(float(cons), 0.35 * dur)
            f0_end = f0 * (0.85 if j == n - 1 else 0.96 + 0.02 * rng.standard_normal())
            rows.append(
                (t, dur, kind, cons, int(rng.integers(len(_VOWELS))), f0, f0_end, level,
                 bool(stress[j]), zp, zl, zv, phrase)
            )  # fmt: skip
            t += dur
        t += float(np.clip(voice.pause_s * np.exp(0.4 * rng.standard_normal()), 0.15, 2.0))
        phrase += 1
    cols = list(zip(*rows, strict=True)) if rows else [()] * 13
    f64, i64 = np.float64, np.int64
    dtypes = (f64, f64, i64, f64, i64, f64, f64, f64, bool, f64, f64, f64, i64)
    arrays = [np.asarray(c, dtype=d) for c, d in zip(cols, dtypes, strict=True)]
    return SpeechEvents(float(seconds), *arrays)


def _edge_envelope(n: int, attack: int, release: int) -> np.ndarray:
    """Raised-cosine attack and release over ``n`` samples."""
    env = np.ones(n)
    a, r = min(attack, n // 2), min(release, n // 2)
    if a:
        env[:a] = 0.5 - 0.5 * np.cos(np.pi * np.arange(a) / a)
    if r:
        env[n - r :] = 0.5 + 0.5 * np.cos(np.pi * (np.arange(r) + 1) / r)
    return env


def _resonator(freq: float, bandwidth: float) -> np.ndarray:
    """Denominator of a two-pole resonance at ``freq`` Hz with ``bandwidth`` Hz."""
    r = math.exp(-math.pi * bandwidth / SAMPLE_RATE)
    return np.array([1.0, -2.0 * r * math.cos(2 * math.pi * freq / SAMPLE_RATE), r * r])


def render_speech(
    events: SpeechEvents,
    voice: Voice,
    rng: np.random.Generator,
    num_samples: int | None = None,
) -> np.ndarray:
    """Synthesize the waveform of ``events`` in ``voice``: source-filter speech at 16 kHz.

    A voiced nucleus is a sawtooth at the syllable's pitch contour (a small rise-fall on
    stressed syllables) plus aspiration noise, shaped by a raised-cosine envelope and filtered
    through a cascade of three formant resonators (the vowel's F1-F3 times
    ``voice.formant_scale``, jittered 4 % per syllable), then scaled to the syllable's level.
    Consonants are band-passed noise (fricatives) or short decaying bursts. A low room-noise
    floor runs under everything.

    Returns:
        ``(num_samples,)`` float32 waveform in [-1, 1].
    """
    n_total = num_samples if num_samples is not None else round(events.seconds * SAMPLE_RATE)
    out = np.zeros(n_total)
    tail = SAMPLE_RATE // 50  # 20 ms of resonator ring-down
    gain = 10 ** (voice.level_db / 20) * _NUCLEUS_RMS
    fric_centres = np.array([2500.0, 4200.0, 5800.0]) * voice.formant_scale
    for i in range(len(events)):
        start = round(events.onset[i] * SAMPLE_RATE)
        cons = round(events.consonant_s[i] * SAMPLE_RATE)
        v0 = start + cons
        v1 = min(n_total, round((events.onset[i] + events.duration[i]) * SAMPLE_RATE))
        n = v1 - v0
        if n <= 8:
            continue
        rms = gain * 10 ** (events.level_db[i] / 20)
        # Voiced nucleus: glottal sawtooth along the pitch contour, then formants.
        tau = np.arange(n) / n
        f0 = events.f0_start[i] + (events.f0_end[i] - events.f0_start[i]) * tau
        if events.stressed[i]:
            f0 = f0 + 0.05 * events.f0_start[i] * np.sin(np.pi * tau)
        phase = np.cumsum(f0) / SAMPLE_RATE + rng.random()
        source = 2.0 * (phase - np.floor(phase)) - 1.0
        source += 0.08 * rng.standard_normal(n)
        source *= _edge_envelope(n, SAMPLE_RATE * 3 // 100, SAMPLE_RATE // 20)
        formants = _VOWELS[events.vowel[i]] * voice.formant_scale * rng.uniform(0.96, 1.04, 3)
        a = _resonator(formants[0], _BANDWIDTHS[0])
        for f, bw in zip(formants[1:], _BANDWIDTHS[1:], strict=True):
            a = np.convolve(a, _resonator(f, bw))
        voiced = lfilter([1.0], a, np.concatenate([source, np.zeros(tail)]))
        voiced *= rms / (np.sqrt(np.mean(voiced[:n] ** 2)) + 1e-12)
        stop = min(n_total, v0 + n + tail)
        out[v0:stop] += voiced[: stop - v0]
        # Consonant: fricative noise through a band resonance, or a decaying burst.
        if cons > 8 and events.consonant[i]:
            noise = rng.standard_normal(cons)
            if events.consonant[i] == 1:
                centre = fric_centres[rng.integers(len(fric_centres))]
                noise = lfilter([1.0], _resonator(centre, 1500.0), noise)
                noise *= _edge_envelope(cons, cons // 3, cons // 3)
                level = 0.25
            else:
                noise = lfilter([1.0, -0.9], [1.0], noise) * np.exp(-np.arange(cons) / (cons / 3))
                level = 0.4
            noise *= level * rms / (np.sqrt(np.mean(noise**2)) + 1e-12)
            out[start : start + cons] += noise[: max(0, min(cons, n_total - start))]
    out += lfilter([1.0], [1.0, -0.9], rng.standard_normal(n_total)) * (_NOISE_RMS * 0.44)
    return np.clip(out, -0.99, 0.99).astype(np.float32)


def energy_envelope(features: np.ndarray, num_frames: int | None = None) -> np.ndarray:
    """Mean log-mel energy of ``(T_a, 64)`` features pooled onto the 15 fps pose frames.

    Pose frame ``k`` (time ``k / 15`` s) gets the mean over the audio frames whose centres
    (``j / 100 + 0.0125`` s) fall within half a pose frame of it. This is the audio-side signal
    the beats and strokes are tied to, computed from the features alone, as a model sees them.

    Returns:
        ``(num_frames,)`` float32; ``num_frames`` defaults to the features' duration at 15 fps.
    """
    feats = np.asarray(features, dtype=np.float64)
    if feats.ndim != 2 or len(feats) == 0:
        raise DataError(f"features have shape {feats.shape}; expected (T_a, 64)")
    per_frame = feats.mean(axis=1)
    if num_frames is None:
        num_frames = round(len(feats) * FPS / AUDIO_FPS)
    offset = 0.5 * WIN_LENGTH / SAMPLE_RATE * AUDIO_FPS  # frame j is centred at j + offset
    edges = (np.arange(num_frames + 1) - 0.5) * AUDIO_FPS / FPS - offset
    bounds = np.clip(np.ceil(edges).astype(int), 0, len(per_frame))
    sums = np.concatenate([[0.0], np.cumsum(per_frame)])
    counts = bounds[1:] - bounds[:-1]
    env = (sums[bounds[1:]] - sums[bounds[:-1]]) / np.maximum(counts, 1)
    nearest = np.clip(np.round(np.arange(num_frames) * AUDIO_FPS / FPS - offset), 0, None)
    env[counts == 0] = per_frame[np.minimum(nearest[counts == 0].astype(int), len(per_frame) - 1)]
    return env.astype(np.float32)
