"""The embedded default data: a seeded synthetic multi-speaker co-speech corpus (SPEC 2.6).

There is no real corpus to ship, so every default command and test runs on this one. It is made
to carry the structure a gesture model has to learn, and to make forgetting visible:

1. **Speech.** Each clip is a 16 kHz waveform of phrases of syllables separated by pauses. A
   syllable is an optional noise consonant (fricative or burst) and a voiced nucleus: a
   sawtooth glottal source following a pitch contour (phrase declination, stress raises pitch
   and loudness), filtered by three formant resonances of one of six vowels. Every speaker has
   a voice (base pitch, speaking rate, vocal-tract scale, level). Features come from
   :func:`personalize.data.audio_features`, the extractor users' audio goes through.
2. **Body.** A 52-joint skeleton in the PATS layout with plausible bone lengths, animated by
   forward kinematics of shoulder/elbow/wrist angles, forearm foreshortening and finger curl,
   with idle sway of the body, arms and fingers, then put in the PATS ``pose/normalize``
   convention (neck absolute near (380, 300), shoulder 167).
3. **Style.** Per speaker: rest pose, dominant arm (right, left, both), gesture extent, gesture
   rate, timing lag relative to stressed syllables, body orientation and shoulder tilt.
4. **Grounding.** Per speaker: a vocabulary of 4-6 gesture strokes (arm-angle offsets and hand
   shapes). A stressed syllable's acoustic context (pitch level in 3 bins, syllable length and
   loudness in 2 bins each: 12 context bins) picks the stroke through a speaker-specific table,
   so the same audio yields different gestures for different speakers.
5. **Beats.** Every syllable drives a small down-beat of the gesturing hand(s), scaled by its
   loudness and shifted by the speaker's lag, so timing is learnable from the energy envelope.

Everything is a pure function of the seed. Example::

    from personalize import synthetic
    corpus = synthetic.make_corpus(seed=0)          # lec_cosmic + 4 targets, train/test each
    corpus.speaker("maher").train.subset(minutes=2)
    synthetic.write_corpus(corpus, "data/synthetic")  # <dir>/<speaker>/{train,test}/*.wav|npz
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import lfilter

from personalize.data.audio import AUDIO_FPS, SAMPLE_RATE, WIN_LENGTH, audio_features
from personalize.data.experience import WINDOW, Clip, Experience
from personalize.data.poses import FPS, NUM_JOINTS, normalize
from personalize.errors import ConfigError, DataError, UnknownSpeakerError

FORMAT_VERSION = 1
"""Version of the on-disk ``corpus.json`` written by :func:`write_corpus`."""

GENERATOR_VERSION = 2
"""Bumped whenever a change alters the generated data for a given seed."""

SOURCE_NAME = "lec_cosmic"
"""Name of the high-resource source speaker."""

TARGET_NAMES = ("oliver", "maher", "chemistry", "ytch_prof", "lec_evol")
"""Names of the target speakers, in learning order (the published PATS order of SPEC 7)."""

ARMS = ("right", "left", "both")
HAND_SHAPES: dict[str, tuple[float, float, float, float, float]] = {
    "open": (0.05, 0.05, 0.05, 0.05, 0.05),
    "point": (0.55, 0.0, 0.9, 0.95, 0.95),
    "fist": (0.8, 0.95, 0.95, 0.95, 0.95),
    "pinch": (0.5, 0.55, 0.2, 0.15, 0.15),
    "relaxed": (0.3, 0.35, 0.4, 0.45, 0.5),
}
"""Finger curl (thumb, index, middle, ring, little; 0 straight, 1 folded) of each hand shape."""

NUM_CONTEXT_BINS = 12
"""Acoustic context bins of a stressed syllable: 3 pitch levels x 2 lengths x 2 loudness."""

_PITCH_TERTILE = 0.4307  # standard-normal tertile boundary
_VOWELS = np.array(  # F1, F2, F3 in Hz of a, e, i, o, u, schwa (adult male)
    [[730, 1090, 2440], [530, 1840, 2480], [270, 2290, 3010],
     [570, 840, 2410], [300, 870, 2240], [500, 1500, 2500]], dtype=np.float64,
)  # fmt: skip
_BANDWIDTHS = np.array([80.0, 100.0, 150.0])
_NUCLEUS_RMS = 0.1  # waveform RMS of a nucleus at 0 dB
_NOISE_RMS = 0.003  # room-noise floor


# --------------------------------------------------------------------------------------------
# 1. Styles: voice, body and grounding of one speaker (all JSON-serializable)
# --------------------------------------------------------------------------------------------

ArmPose = tuple[float, float, float, float]
"""(shoulder abduction deg, elbow flexion deg, wrist flexion deg, forearm reach 0-1)."""


@dataclass(frozen=True)
class Voice:
    """How a speaker sounds.

    Attributes:
        pitch_hz: base fundamental frequency of unstressed speech.
        syllable_rate: syllables per second inside a phrase.
        formant_scale: vocal-tract scale; formants are multiplied by it (1 male, ~1.15 female).
        level_db: overall loudness offset in dB.
        pause_s: median pause between phrases, seconds.
    """

    pitch_hz: float
    syllable_rate: float
    formant_scale: float
    level_db: float
    pause_s: float


@dataclass(frozen=True)
class Stroke:
    """One gesture stroke of a speaker's vocabulary.

    Attributes:
        right: offsets of the right arm from rest, as an :data:`ArmPose` (reach is additive).
        left: offsets of the left arm from rest.
        right_hand: name of the right hand's shape in :data:`HAND_SHAPES`.
        left_hand: name of the left hand's shape.
    """

    right: ArmPose
    left: ArmPose
    right_hand: str
    left_hand: str


@dataclass(frozen=True)
class SpeakerStyle:
    """Everything that makes one synthetic speaker: voice, gesture style and grounding.

    Attributes:
        name: speaker name.
        role: ``"source"`` or ``"target"``.
        voice: the speaker's :class:`Voice`.
        dominant_arm: ``"right"``, ``"left"`` or ``"both"``; which arm(s) gesture.
        extent: multiplier of every stroke's arm offsets (gesture size).
        gesture_rate: at most this many strokes per second (a refractory of ``1/rate`` s).
        lag_s: the stroke's fastest motion and the beats follow the stressed syllable's
            nucleus by this many seconds (negative: the hand leads the voice).
        orientation_deg: body yaw; squashes the body horizontally and turns the head.
        tilt_deg: shoulder-line roll.
        rest_right: right arm at rest, an :data:`ArmPose`.
        rest_left: left arm at rest.
        rest_curl: finger curl at rest (0 open, 1 fist).
        beat_gain: size of the syllable beats of the gesturing hand(s).
        sway: size of the idle sway.
        strokes: the stroke vocabulary (4-6 strokes).
        grounding: for each of the :data:`NUM_CONTEXT_BINS` acoustic context bins, the index of
            the stroke it fires (see :func:`context_bins`).
    """

    name: str
    role: str
    voice: Voice
    dominant_arm: str
    extent: float
    gesture_rate: float
    lag_s: float
    orientation_deg: float
    tilt_deg: float
    rest_right: ArmPose
    rest_left: ArmPose
    rest_curl: float
    beat_gain: float
    sway: float
    strokes: tuple[Stroke, ...]
    grounding: tuple[int, ...]

    def __post_init__(self) -> None:
        if self.dominant_arm not in ARMS:
            raise ConfigError(f"dominant_arm is {self.dominant_arm!r}; use one of {ARMS}")
        if len(self.grounding) != NUM_CONTEXT_BINS:
            raise ConfigError(f"grounding needs {NUM_CONTEXT_BINS} entries, got {self.grounding}")
        if not self.strokes or not all(0 <= k < len(self.strokes) for k in self.grounding):
            raise ConfigError(f"grounding {self.grounding} indexes outside the stroke vocabulary")
        if self.gesture_rate <= 0:
            raise ConfigError(f"gesture_rate must be positive, got {self.gesture_rate}")

    def to_dict(self) -> dict:
        """The style as plain JSON-compatible values."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, data: dict) -> SpeakerStyle:
        """Rebuild a style written by :meth:`to_dict` (for example from ``corpus.json``)."""
        d = dict(data)
        d["voice"] = Voice(**d["voice"])
        d["strokes"] = tuple(
            Stroke(
                right=tuple(s["right"]),
                left=tuple(s["left"]),
                right_hand=s["right_hand"],
                left_hand=s["left_hand"],
            )
            for s in d["strokes"]
        )
        for key in ("rest_right", "rest_left", "grounding"):
            d[key] = tuple(d[key])
        return cls(**d)


# Archetypes of the named speakers; the seed draws strokes, grounding and small jitters.
_ARCHETYPES: dict[str, dict] = {
    SOURCE_NAME: dict(
        voice=Voice(118.0, 4.4, 1.0, 0.0, 0.45), dominant_arm="both", extent=1.0,
        gesture_rate=0.75, lag_s=0.0, orientation_deg=0.0, tilt_deg=0.0,
        rest_right=(12.0, 100.0, 0.0, 0.65), rest_left=(12.0, 100.0, 0.0, 0.65),
        rest_curl=0.4, beat_gain=1.0, sway=1.0, num_strokes=6,
    ),
    "oliver": dict(
        voice=Voice(108.0, 5.0, 0.97, 1.0, 0.35), dominant_arm="right", extent=1.35,
        gesture_rate=0.9, lag_s=-0.12, orientation_deg=18.0, tilt_deg=2.0,
        rest_right=(10.0, 95.0, 5.0, 0.7), rest_left=(5.0, 15.0, 0.0, 0.95),
        rest_curl=0.35, beat_gain=1.3, sway=1.2, num_strokes=4,
    ),
    "maher": dict(
        voice=Voice(135.0, 4.0, 1.03, -1.0, 0.5), dominant_arm="left", extent=1.15,
        gesture_rate=0.65, lag_s=0.2, orientation_deg=-12.0, tilt_deg=-3.0,
        rest_right=(8.0, 70.0, 0.0, 0.75), rest_left=(8.0, 70.0, 0.0, 0.75),
        rest_curl=0.55, beat_gain=0.8, sway=0.8, num_strokes=6,
    ),
    "chemistry": dict(
        voice=Voice(205.0, 4.6, 1.17, -2.0, 0.4), dominant_arm="both", extent=0.95,
        gesture_rate=1.0, lag_s=0.06, orientation_deg=6.0, tilt_deg=1.0,
        rest_right=(18.0, 125.0, -10.0, 0.55), rest_left=(18.0, 125.0, -10.0, 0.55),
        rest_curl=0.25, beat_gain=1.1, sway=1.0, num_strokes=5,
    ),
    "ytch_prof": dict(
        voice=Voice(98.0, 3.7, 0.95, 2.0, 0.6), dominant_arm="right", extent=1.5,
        gesture_rate=0.6, lag_s=-0.22, orientation_deg=-22.0, tilt_deg=-1.5,
        rest_right=(8.0, 40.0, 0.0, 0.85), rest_left=(6.0, 30.0, 0.0, 0.9),
        rest_curl=0.5, beat_gain=1.3, sway=0.7, num_strokes=4,
    ),
    "lec_evol": dict(
        voice=Voice(160.0, 4.2, 1.1, 0.0, 0.5), dominant_arm="left", extent=1.1,
        gesture_rate=0.7, lag_s=0.12, orientation_deg=12.0, tilt_deg=2.5,
        rest_right=(10.0, 90.0, 0.0, 0.7), rest_left=(14.0, 110.0, 0.0, 0.6),
        rest_curl=0.45, beat_gain=0.9, sway=1.1, num_strokes=5,
    ),
}  # fmt: skip


def _random_archetype(rng: np.random.Generator) -> dict:
    """Archetype of an extra target speaker beyond the named ones."""
    elbow = float(rng.uniform(40, 120))
    rest = (float(rng.uniform(5, 18)), elbow, 0.0, float(rng.uniform(0.6, 0.85)))
    return dict(
        voice=Voice(
            float(rng.uniform(95, 220)), float(rng.uniform(3.6, 5.2)),
            float(rng.uniform(0.95, 1.18)), float(rng.uniform(-2, 2)),
            float(rng.uniform(0.35, 0.6)),
        ),
        dominant_arm=str(rng.choice(ARMS)), extent=float(rng.uniform(0.95, 1.4)),
        gesture_rate=float(rng.uniform(0.55, 1.0)), lag_s=float(rng.uniform(-0.2, 0.2)),
        orientation_deg=float(rng.uniform(-20, 20)), tilt_deg=float(rng.uniform(-3, 3)),
        rest_right=rest, rest_left=rest, rest_curl=float(rng.uniform(0.25, 0.55)),
        beat_gain=float(rng.uniform(0.6, 1.3)), sway=float(rng.uniform(0.7, 1.2)),
        num_strokes=int(rng.integers(4, 7)),
    )  # fmt: skip


def _draw_strokes(
    rng: np.random.Generator, dominant: str, rest: ArmPose, count: int
) -> tuple[Stroke, ...]:
    """A vocabulary of distinct strokes: farthest-point picks among random gesture targets.

    Targets are drawn in the gesture space in front of the chest (shoulder 0-55 deg, elbow
    15-165 deg, wrist +-45 deg, reach 0.4-1) and stored as offsets from the rest pose.
    """
    low = np.array([0.0, 15.0, -45.0, 0.4])
    high = np.array([55.0, 165.0, 45.0, 1.0])
    candidates = rng.uniform(low, high, size=(48, 4))
    scaled = candidates / (high - low)
    chosen = [int(rng.integers(len(candidates)))]
    while len(chosen) < count:
        dist = np.min(np.linalg.norm(scaled[:, None] - scaled[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(dist)))
    shapes = list(HAND_SHAPES)
    hands = rng.permutation(len(shapes))
    rest_arr = np.asarray(rest, dtype=np.float64)
    strokes = []
    for i, c in enumerate(chosen):
        offset = candidates[c] - rest_arr
        main = tuple(float(round(v, 3)) for v in offset)
        if dominant == "both":
            scale = rng.uniform(0.75, 1.0, 4)
            other = tuple(float(round(v, 3)) for v in offset * scale)
        else:
            other = tuple(float(round(v, 3)) for v in (rng.uniform(low, high) - rest_arr) * 0.3)
        main_hand = shapes[hands[i % len(shapes)]]
        other_hand = main_hand if dominant == "both" else "relaxed"
        if dominant == "left":
            strokes.append(Stroke(other, main, other_hand, main_hand))
        else:
            strokes.append(Stroke(main, other, main_hand, other_hand))
    return tuple(strokes)


def make_style(name: str, *, seed: int = 0, role: str = "target") -> SpeakerStyle:
    """The style of one speaker: its archetype plus seeded strokes, grounding and jitter.

    Named speakers (:data:`SOURCE_NAME`, :data:`TARGET_NAMES`) have fixed archetypes (the
    dominant arm, lag sign and voice register stay the same for every seed); any other name
    gets a random archetype drawn from the name and seed.

    Args:
        name: speaker name.
        seed: corpus seed.
        role: ``"source"`` or ``"target"``, recorded in the style.
    """
    key = [int(b) for b in name.encode()]
    rng = np.random.default_rng([seed, GENERATOR_VERSION, 7, *key])
    arch = dict(_ARCHETYPES[name]) if name in _ARCHETYPES else _random_archetype(rng)
    count = arch.pop("num_strokes")

    def jitter(value: float, rel: float = 0.05) -> float:
        return float(round(value * (1 + rel * rng.uniform(-1, 1)), 4))

    v = arch["voice"]
    arch["voice"] = Voice(
        jitter(v.pitch_hz), jitter(v.syllable_rate), jitter(v.formant_scale, 0.02),
        float(round(v.level_db + rng.uniform(-0.5, 0.5), 3)), jitter(v.pause_s),
    )  # fmt: skip
    for key_ in ("extent", "gesture_rate", "beat_gain", "sway"):
        arch[key_] = jitter(arch[key_])
    arch["lag_s"] = float(round(arch["lag_s"] + rng.uniform(-0.02, 0.02), 4))
    rest = arch["rest_left"] if arch["dominant_arm"] == "left" else arch["rest_right"]
    strokes = _draw_strokes(rng, arch["dominant_arm"], rest, count)
    grounding = tuple(int(k) for k in rng.permutation(np.arange(NUM_CONTEXT_BINS) % count))
    return SpeakerStyle(name=name, role=role, strokes=strokes, grounding=grounding, **arch)


# --------------------------------------------------------------------------------------------
# 2. Speech: what is said (events), and how it sounds (waveform)
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# 3. Grounding: which stroke fires on which stressed syllable
# --------------------------------------------------------------------------------------------


def context_bins(events: SpeechEvents) -> np.ndarray:
    """Acoustic context bin of every syllable (-1 for unstressed ones).

    ``bin = 4 * pitch_level + 2 * long + loud`` with pitch level in {low, mid, high} (tertiles
    of the pitch latent), ``long`` and ``loud`` from the signs of the length and loudness
    latents: 12 bins, each equally likely.
    """
    pitch = np.digitize(events.z_pitch, [-_PITCH_TERTILE, _PITCH_TERTILE])
    bins = 4 * pitch + 2 * (events.z_length > 0) + (events.z_loud > 0)
    return np.where(events.stressed, bins, -1).astype(np.int64)


@dataclass(frozen=True)
class StrokePlan:
    """The strokes one speaker performs over a clip.

    Attributes:
        time: moment of each stroke's fastest motion (nucleus centre + lag), seconds.
        stroke: index into the speaker's stroke vocabulary.
        syllable: index of the stressed syllable that fired it.
        hold: how long the stroke is held after its rise, seconds.
        retract: how long the stroke takes to let go after the hold, seconds: the next
            stroke's rise when another stroke follows in the same phrase (the hands move from
            one gesture to the next), the slower retraction to rest at the end of a phrase.
    """

    time: np.ndarray
    stroke: np.ndarray
    syllable: np.ndarray
    hold: np.ndarray
    retract: np.ndarray


def plan_strokes(style: SpeakerStyle, events: SpeechEvents) -> StrokePlan:
    """Fire a stroke on each stressed syllable at least ``1 / gesture_rate`` s after the last.

    The stroke is ``style.grounding[context bin]``. It is held until the next stroke of the
    same phrase rises (the hands pass from one gesture to the next, as speakers do inside a
    phrase), or, for the last stroke of a phrase, until 0.2 s after the phrase's last syllable,
    then it retracts to rest. Deterministic given the events, so the choice and the hold are
    functions of the audio.
    """
    bins = context_bins(events)
    centres = events.nucleus_center
    refractory = 1.0 / style.gesture_rate
    fired: list[int] = []
    last = -np.inf
    for i in np.flatnonzero(events.stressed):
        if centres[i] - last >= refractory:
            fired.append(int(i))
            last = centres[i]
    idx = np.asarray(fired, dtype=np.int64)
    grounding = np.asarray(style.grounding, dtype=np.int64)
    time = centres[idx] + style.lag_s
    phrase = events.phrase[idx]
    ends = events.onset + events.duration
    hold = np.zeros(len(idx))
    retract = np.full(len(idx), _STROKE_RETRACT)
    for k in range(len(idx)):
        if k + 1 < len(idx) and phrase[k + 1] == phrase[k]:
            # Let go exactly while the next stroke rises: the weights of the two sum to one.
            hold[k] = max(0.0, time[k + 1] - time[k] - 2 * _STROKE_RISE)
            retract[k] = 2 * _STROKE_RISE
        else:
            phrase_end = float(ends[events.phrase == phrase[k]].max()) + style.lag_s + 0.2
            hold[k] = max(0.2, phrase_end - time[k] - _STROKE_RISE)
    return StrokePlan(
        time=time,
        stroke=grounding[bins[idx]] if len(idx) else np.zeros(0, np.int64),
        syllable=idx,
        hold=hold,
        retract=retract,
    )


# --------------------------------------------------------------------------------------------
# 4. Body: forward kinematics of a 52-joint skeleton, and the motion of one speaker
# --------------------------------------------------------------------------------------------

UPPER_ARM = 250.0
FOREARM = 215.0
"""Bone lengths in normalized pose units (shoulder-neck = 167), before foreshortening."""

_NECK = np.array([380.0, 300.0])
# Finger geometry in the hand frame (along the hand axis, toward the thumb side):
# base offset of joint 1, spread angle (deg), and the three segment lengths to joints 2-4.
_FINGER_BASE = np.array([[28.0, 28.0], [62.0, 20.0], [58.0, 5.0], [52.0, -10.0], [45.0, -24.0]])
_FINGER_SPREAD = np.deg2rad([45.0, 10.0, 0.0, -8.0, -16.0])
_FINGER_SEGMENTS = np.array(
    [[37.0, 31.0, 26.0], [30.0, 25.0, 21.0], [30.0, 25.0, 20.0], [27.0, 22.0, 17.0],
     [26.0, 15.0, 14.0]]
)  # fmt: skip
_CURL_BEND = np.deg2rad([70.0, 85.0, 65.0])
_STROKE_RISE = 0.16  # half-duration of the stroke's rise, s
_STROKE_RETRACT = 0.6  # retraction duration, s
_BEAT_HALF_WIDTH = 0.18  # half-width of a syllable beat, s


def _direction(angle: np.ndarray, side: float) -> np.ndarray:
    """Image-plane unit vector of a limb ``angle`` rad from straight down, outward positive.

    ``side`` is -1 for the right arm (outward is image left) and +1 for the left arm.
    """
    return np.stack([side * np.sin(angle), np.cos(angle)], axis=-1)


def _arm_chain(
    shoulder: np.ndarray, arm: np.ndarray, curl: np.ndarray, side: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Elbow, wrist and the 21 hand joints of one arm (all ``(T, ., 2)``) by kinematics.

    Args:
        shoulder: ``(T, 2)`` shoulder positions.
        arm: ``(T, 4)`` arm pose (shoulder, elbow, wrist angles in degrees; reach).
        curl: ``(T, 5)`` finger curls.
        side: -1 right arm, +1 left arm.
    """
    a_upper = np.deg2rad(arm[:, 0])
    a_fore = a_upper - np.deg2rad(arm[:, 1])
    a_hand = a_fore - np.deg2rad(arm[:, 2])
    elbow = shoulder + UPPER_ARM * _direction(a_upper, side)
    wrist = elbow + FOREARM * arm[:, 3:4] * _direction(a_fore, side)
    u = _direction(a_hand, side)  # hand axis
    n = side * np.stack([-u[:, 1], u[:, 0]], axis=-1)  # toward the thumb
    root = wrist + 4.0 * u
    # Finger angles in the hand frame: spread, then each joint bends away from the thumb.
    bends = np.cumsum(-curl[:, :, None] * _CURL_BEND, axis=-1) + _FINGER_SPREAD[:, None]
    seg_len = _FINGER_SEGMENTS[None] * (1.0 - 0.45 * curl[:, :, None])
    along = np.cumsum(seg_len * np.cos(bends), axis=-1) + _FINGER_BASE[None, :, :1]
    across = np.cumsum(seg_len * np.sin(bends), axis=-1) + _FINGER_BASE[None, :, 1:]
    along = np.concatenate([np.broadcast_to(_FINGER_BASE[None, :, :1], along[..., :1].shape),
                            along], axis=-1)  # fmt: skip
    across = np.concatenate([np.broadcast_to(_FINGER_BASE[None, :, 1:], across[..., :1].shape),
                             across], axis=-1)  # fmt: skip
    fingers = (
        root[:, None, None]
        + along[..., None] * u[:, None, None]
        + across[..., None] * n[:, None, None]
    )  # (T, 5, 4, 2)
    hand = np.concatenate([root[:, None], fingers.reshape(len(root), 20, 2)], axis=1)
    return elbow, wrist, hand


def skeleton(
    right: np.ndarray,
    left: np.ndarray,
    curl_right: np.ndarray,
    curl_left: np.ndarray,
    *,
    neck: np.ndarray | None = None,
    roll_deg: np.ndarray | float = 0.0,
    yaw_deg: float = 0.0,
    head: np.ndarray | None = None,
) -> np.ndarray:
    """Forward kinematics: arm poses and finger curls → normalized ``(T, 52, 2)`` PATS poses.

    Args:
        right: ``(T, 4)`` right arm :data:`ArmPose` per frame.
        left: ``(T, 4)`` left arm pose.
        curl_right: ``(T, 5)`` right finger curls in [0, 1].
        curl_left: ``(T, 5)`` left finger curls.
        neck: ``(T, 2)`` absolute neck position in pixels; (380, 300) when omitted.
        roll_deg: shoulder-line roll per frame (or one value), degrees.
        yaw_deg: body yaw, degrees; squashes x by ``cos(yaw)`` and turns the head.
        head: ``(T, 2)`` extra offset of the head (nod and turn) in pose units.

    Returns:
        ``(T, 52, 2)`` float32 poses in the PATS ``pose/normalize`` convention.
    """
    right = np.asarray(right, dtype=np.float64)
    num = len(right)
    rel = np.zeros((num, NUM_JOINTS, 2))
    rel[:, 1] = (-167.0, 0.0)
    rel[:, 4] = (167.0, 0.0)
    for side, arm, curl, (s, e, w, h) in (
        (-1.0, right, curl_right, (1, 2, 3, 31)),
        (1.0, np.asarray(left, np.float64), curl_left, (4, 5, 6, 10)),
    ):
        elbow, wrist, hand = _arm_chain(rel[:, s], arm, np.asarray(curl, np.float64), side)
        rel[:, e], rel[:, w], rel[:, h : h + 21] = elbow, wrist, hand
    roll = np.deg2rad(np.broadcast_to(np.asarray(roll_deg, np.float64), (num,)))
    c, s_ = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x, y = rel[..., 0].copy(), rel[..., 1].copy()
    rel[..., 0], rel[..., 1] = c * x - s_ * y, s_ * x + c * y
    yaw = math.radians(yaw_deg)
    rel[..., 0] *= math.cos(yaw)
    nose = np.array([55.0 * math.sin(yaw), -140.0])
    head_off = np.zeros((num, 2)) if head is None else np.asarray(head, np.float64)
    rel[:, 7] = nose + head_off
    rel[:, 8] = rel[:, 7] + (-20.0 * math.cos(yaw), -26.0)
    rel[:, 9] = rel[:, 7] + (20.0 * math.cos(yaw), -26.0)
    neck_abs = np.broadcast_to(_NECK, (num, 2)) if neck is None else np.asarray(neck)
    return normalize(rel + neck_abs[:, None])


def _bump_weights(t: np.ndarray, plan: StrokePlan) -> np.ndarray:
    """``(T, S)`` stroke weights: raised-cosine rise around each stroke time, hold, retract."""
    if len(plan.time) == 0:
        return np.zeros((len(t), 0))
    dt = t[:, None] - plan.time[None]
    rise = np.clip((dt + _STROKE_RISE) / (2 * _STROKE_RISE), 0.0, 1.0)
    w = 0.5 - 0.5 * np.cos(np.pi * rise)
    after = dt - _STROKE_RISE - plan.hold[None]
    retract = np.clip(after / plan.retract[None], 0.0, 1.0)
    return w * (0.5 + 0.5 * np.cos(np.pi * retract))


def _sway(rng: np.random.Generator, t: np.ndarray, channels: int, amplitude: float) -> np.ndarray:
    """``(T, channels)`` slow idle motion: three sinusoids of 0.05-0.4 Hz per channel."""
    freqs = rng.uniform(0.05, 0.4, size=(channels, 3))
    phases = rng.uniform(0, 2 * np.pi, size=(channels, 3))
    amps = rng.uniform(0.3, 1.0, size=(channels, 3))
    amps *= amplitude / np.sqrt((amps**2).sum(axis=1, keepdims=True) / 2)
    return (np.sin(2 * np.pi * t[:, None, None] * freqs + phases) * amps).sum(axis=-1)


def animate(
    style: SpeakerStyle,
    events: SpeechEvents,
    num_frames: int | None = None,
    *,
    seed: int | np.random.Generator = 0,
) -> np.ndarray:
    """The gestures ``style``'s speaker makes to the speech ``events``, at 15 fps.

    Arm poses are the rest pose, plus the blended strokes of :func:`plan_strokes` (each scaled by
    ``extent``; overlapping strokes are averaged), plus syllable beats (elbow and wrist dip by
    ``beat_gain`` times the syllable's amplitude, centred ``lag_s`` after the nucleus), plus idle
    sway. Fingers blend the rest curl with the strokes' hand shapes and drift slowly.
    Any speaker's style can animate any events: the same audio gives each speaker their own
    gestures.

    Args:
        style: the speaker whose gestures to make.
        events: the speech, from :func:`speech_events`.
        num_frames: pose frames; defaults to ``round(events.seconds * 15)``.
        seed: seed (or generator) of the idle sway and keypoint noise.

    Returns:
        ``(num_frames, 52, 2)`` float32 normalized poses.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    num = round(events.seconds * FPS) if num_frames is None else int(num_frames)
    t = np.arange(num) / FPS
    plan = plan_strokes(style, events)
    weights = _bump_weights(t, plan)
    norm = np.maximum(1.0, weights.sum(axis=1, keepdims=True))
    total = np.minimum(1.0, weights.sum(axis=1, keepdims=True))
    strokes = style.strokes
    offsets = np.array([[s.right, s.left] for s in strokes]).reshape(len(strokes), 8)
    offsets *= style.extent
    shapes = np.array(
        [[HAND_SHAPES[s.right_hand], HAND_SHAPES[s.left_hand]] for s in strokes]
    ).reshape(len(strokes), 10)
    chosen = plan.stroke
    arm = np.array([*style.rest_right, *style.rest_left]) + weights @ offsets[chosen] / norm
    curl = style.rest_curl * (1 - total) + weights @ shapes[chosen] / norm

    # Beats: every syllable dips the gesturing hand(s) in proportion to its amplitude.
    amp = 10 ** (events.level_db / 20)
    dt = (t[:, None] - (events.nucleus_center[None] + style.lag_s)) / _BEAT_HALF_WIDTH
    beat = ((0.5 + 0.5 * np.cos(np.pi * np.clip(dt, -1, 1))) * amp[None]).sum(axis=1)
    gain = style.beat_gain * np.array([1.0 if style.dominant_arm != "left" else 0.35,
                                       1.0 if style.dominant_arm != "right" else 0.35])  # fmt: skip
    for k, g in enumerate(gain):
        arm[:, 4 * k + 1] -= 14.0 * g * beat
        arm[:, 4 * k + 2] -= 12.0 * g * beat

    # Idle sway of arms, fingers, torso, neck and head.
    sway = style.sway
    arm += _sway(rng, t, 8, 1.0) * sway * np.array([2.5, 4.0, 5.0, 0.02] * 2)
    curl += _sway(rng, t, 10, 0.08 * sway)
    arm[:, [3, 7]] = np.clip(arm[:, [3, 7]], 0.3, 1.0)
    arm[:, [0, 4]] = np.clip(arm[:, [0, 4]], -30.0, 80.0)
    arm[:, [1, 5]] = np.clip(arm[:, [1, 5]], 0.0, 165.0)
    curl = np.clip(curl, 0.0, 1.0)
    neck = _NECK + _sway(rng, t, 2, 6.0 * sway)
    roll = style.tilt_deg + _sway(rng, t, 1, 1.5 * sway)[:, 0]
    head = _sway(rng, t, 2, 5.0 * sway)
    poses = skeleton(
        arm[:, :4], arm[:, 4:], curl[:, :5], curl[:, 5:],
        neck=neck, roll_deg=roll, yaw_deg=style.orientation_deg, head=head,
    )  # fmt: skip
    noise = rng.normal(0.0, 0.5, size=poses.shape)
    noise[:, 0] = 0.0
    noise[:, 1] = 0.0  # keep |RShoulder - Neck| exactly 167
    return (poses + noise).astype(np.float32)


# --------------------------------------------------------------------------------------------
# 5. Clips, speakers and the corpus
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SynthClip:
    """One synthesized clip with everything it was made from.

    Attributes:
        name: clip name.
        wave: ``(samples,)`` float32 waveform at 16 kHz.
        features: ``(T_a, 64)`` ``log_mel_400`` of ``wave`` (None when not computed).
        poses: ``(T, 52, 2)`` float32 normalized poses at 15 fps.
        events: the syllables both were made from.
    """

    name: str
    wave: np.ndarray
    features: np.ndarray | None
    poses: np.ndarray
    events: SpeechEvents

    def to_clip(self) -> Clip:
        """The clip as an experience :class:`Clip` (features and poses)."""
        if self.features is None:
            raise DataError(f"clip {self.name!r} was synthesized without features")
        return Clip(self.features, self.poses, name=self.name)


def synthesize_clip(
    style: SpeakerStyle,
    seconds: float,
    seed: int | Sequence[int] = 0,
    *,
    name: str = "",
    features: bool = True,
) -> SynthClip:
    """Synthesize one clip of a speaker: speech events, waveform, features and poses.

    Args:
        style: the speaker.
        seconds: duration; rounded to whole pose frames.
        seed: an int or a sequence of ints (entropy of a ``numpy.random.SeedSequence``).
        name: clip name for messages.
        features: compute the ``log_mel_400`` features (skip when only writing files).

    Returns:
        a :class:`SynthClip`; the features are ``audio_features(wave, 16000)``.
    """
    num_frames = round(seconds * FPS)
    if num_frames < WINDOW:
        raise ConfigError(
            f"a clip of {seconds} s has {num_frames} pose frames; need at least {WINDOW} "
            f"({WINDOW / FPS:.2f} s)"
        )
    entropy = [seed] if isinstance(seed, (int, np.integer)) else list(seed)
    r_events, r_audio, r_motion = (
        np.random.default_rng(s) for s in np.random.SeedSequence([int(e) for e in entropy]).spawn(3)
    )
    duration = num_frames / FPS
    events = speech_events(style.voice, duration, r_events)
    wave = render_speech(events, style.voice, r_audio, round(duration * SAMPLE_RATE))
    feats = audio_features(wave, SAMPLE_RATE) if features else None
    poses = animate(style, events, num_frames, seed=r_motion)
    return SynthClip(name=name, wave=wave, features=feats, poses=poses, events=events)


@dataclass(frozen=True)
class ClipSpec:
    """How to regenerate one clip of a speaker: its split, index, duration and seed."""

    split: str
    index: int
    seconds: float
    seed: tuple[int, ...]

    @property
    def stem(self) -> str:
        """File name of the clip without extension (``clip_000``)."""
        return f"clip_{self.index:03d}"


@dataclass(frozen=True)
class SpeakerData:
    """One synthetic speaker: train and disjoint held-out test data, and the style behind them.

    Attributes:
        name: speaker name.
        train: training :class:`Experience` (whole clips).
        test: held-out :class:`Experience`; separately generated clips, never overlapping train.
        style: the :class:`SpeakerStyle` the data was made from.
        clip_specs: one :class:`ClipSpec` per clip, train clips first, to regenerate waveforms.
    """

    name: str
    train: Experience
    test: Experience
    style: SpeakerStyle
    clip_specs: tuple[ClipSpec, ...] = field(default=(), repr=False)

    def specs(self, split: str) -> tuple[ClipSpec, ...]:
        """The clip specs of ``split`` (``"train"`` or ``"test"``), in experience order."""
        if split not in ("train", "test"):
            raise DataError(f"split is {split!r}; use 'train' or 'test'")
        return tuple(c for c in self.clip_specs if c.split == split)

    def synthesize(self, split: str, index: int, *, features: bool = True) -> SynthClip:
        """Regenerate clip ``index`` of ``split`` with its waveform (deterministic)."""
        specs = self.specs(split)
        if not 0 <= index < len(specs):
            raise DataError(f"{self.name!r} has {len(specs)} {split} clips; no clip {index}")
        spec = specs[index]
        return synthesize_clip(
            self.style, spec.seconds, spec.seed, name=self.clip_name(spec), features=features
        )

    def waveforms(self, split: str) -> Iterator[np.ndarray]:
        """The 16 kHz waveforms of ``split``'s clips, regenerated one at a time."""
        for i in range(len(self.specs(split))):
            yield self.synthesize(split, i, features=False).wave

    def clip_name(self, spec: ClipSpec) -> str:
        """Name of a clip in messages: ``<source>/<speaker>/<split>/<stem>``."""
        return f"{self.train.source}/{self.name}/{spec.split}/{spec.stem}"


@dataclass(frozen=True)
class Corpus:
    """The synthetic corpus: one high-resource source speaker and the target speakers.

    Attributes:
        source: the source speaker (pretraining data).
        targets: the target speakers, in learning order.
        seed: the seed it was generated from.
    """

    source: SpeakerData
    targets: tuple[SpeakerData, ...]
    seed: int

    @property
    def speakers(self) -> tuple[SpeakerData, ...]:
        """All speakers, source first."""
        return (self.source, *self.targets)

    @property
    def names(self) -> tuple[str, ...]:
        """All speaker names, source first."""
        return tuple(s.name for s in self.speakers)

    def speaker(self, name: str) -> SpeakerData:
        """The speaker called ``name``.

        Raises:
            UnknownSpeakerError: if there is no such speaker (the message lists the known ones).
        """
        for s in self.speakers:
            if s.name == name:
                return s
        raise UnknownSpeakerError(
            f"speaker {name!r} is not in the synthetic corpus; known: {', '.join(self.names)}"
        )


def _clip_lengths(total_s: float, clip_s: float) -> list[float]:
    """Split ``total_s`` into equal clips of about ``clip_s`` seconds (whole pose frames)."""
    count = max(1, math.ceil(total_s / clip_s - 1e-9))
    return [round(total_s / count * FPS) / FPS] * count


def _speaker_specs(
    seed: int, index: int, train_s: float, test_s: float, clip_s: float
) -> tuple[ClipSpec, ...]:
    """Clip specs of speaker number ``index``: train and test clips with distinct seeds."""
    specs = []
    for code, (split, total) in enumerate((("train", train_s), ("test", test_s))):
        for i, secs in enumerate(_clip_lengths(total, clip_s)):
            specs.append(ClipSpec(split, i, secs, (seed, GENERATOR_VERSION, index, code, i)))
    return tuple(specs)


def _readonly(clip: Clip) -> Clip:
    """Freeze a clip's arrays, so a cached corpus cannot be changed by a caller."""
    clip.audio.flags.writeable = False
    clip.poses.flags.writeable = False
    return clip


def synthesize_speaker(
    style: SpeakerStyle,
    *,
    seed: int = 0,
    index: int = 0,
    train_minutes: float = 12.0,
    test_minutes: float = 2.5,
    clip_seconds: float = 30.0,
) -> SpeakerData:
    """Generate a speaker's train and held-out test clips.

    Args:
        style: the speaker (see :func:`make_style`).
        seed: corpus seed.
        index: the speaker's position in the corpus (0 is the source); part of each clip's seed.
        train_minutes: training data, minutes.
        test_minutes: held-out data, minutes; generated as separate clips.
        clip_seconds: approximate clip length, seconds (at least 64 frames, 4.27 s).

    Returns:
        a :class:`SpeakerData` whose experiences have ``source="synthetic:seed=<seed>"``.
    """
    _check_sizes(train_minutes=train_minutes, test_minutes=test_minutes, clip_seconds=clip_seconds)
    specs = _speaker_specs(seed, index, train_minutes * 60, test_minutes * 60, clip_seconds)
    source = f"synthetic:seed={seed}"
    clips: dict[str, list[Clip]] = {"train": [], "test": []}
    for spec in specs:
        name = f"{source}/{style.name}/{spec.split}/{spec.stem}"
        synth = synthesize_clip(style, spec.seconds, spec.seed, name=name)
        clips[spec.split].append(_readonly(synth.to_clip()))
    return SpeakerData(
        name=style.name,
        train=Experience(style.name, tuple(clips["train"]), source=source),
        test=Experience(style.name, tuple(clips["test"]), source=source),
        style=style,
        clip_specs=specs,
    )


def _check_sizes(**sizes: float) -> None:
    """Raise :class:`ConfigError` for a non-positive size or a clip shorter than a window."""
    for key, value in sizes.items():
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ConfigError(f"{key} must be a positive number, got {value!r}")
    clip = sizes.get("clip_seconds")
    if clip is not None and round(clip * FPS) < WINDOW:
        raise ConfigError(
            f"clip_seconds={clip} is shorter than one {WINDOW}-frame window; use at least "
            f"{math.ceil(WINDOW / FPS * 10) / 10} s"
        )


def speaker_styles(seed: int = 0, num_targets: int = 4) -> tuple[SpeakerStyle, ...]:
    """The styles of the corpus speakers, source first, then ``num_targets`` targets.

    Targets are named by :data:`TARGET_NAMES` in order, then ``speaker_6``, ``speaker_7``, ...
    """
    if not isinstance(num_targets, int) or num_targets < 1:
        raise ConfigError(f"num_targets must be a positive integer, got {num_targets!r}")
    names = [*TARGET_NAMES, *(f"speaker_{i + 1}" for i in range(len(TARGET_NAMES), num_targets))]
    source = make_style(SOURCE_NAME, seed=seed, role="source")
    return (source, *(make_style(n, seed=seed) for n in names[:num_targets]))


def make_corpus(
    seed: int = 0,
    *,
    source_minutes: float = 20.0,
    target_minutes: float = 12.0,
    test_minutes: float = 2.5,
    num_targets: int = 4,
    clip_seconds: float = 30.0,
) -> Corpus:
    """Generate the synthetic corpus (cached in-process: repeated calls are free).

    Args:
        seed: corpus seed; the same seed gives bit-identical data.
        source_minutes: training data of the source speaker, minutes (default 20).
        target_minutes: training data of each target speaker, minutes (default 12, enough for
            the 10-minute subsets of SPEC 7).
        test_minutes: held-out data of every speaker, minutes (default 2.5).
        num_targets: number of target speakers (default 4: oliver, maher, chemistry,
            ytch_prof).
        clip_seconds: approximate length of each clip, seconds (default 30).

    Returns:
        a :class:`Corpus`. Its arrays are read-only (they are shared by the cache).

    Raises:
        ConfigError: on a non-positive size or clips shorter than one 64-frame window.
    """
    _check_sizes(
        source_minutes=source_minutes, target_minutes=target_minutes,
        test_minutes=test_minutes, clip_seconds=clip_seconds,
    )  # fmt: skip
    return _make_corpus(
        int(seed), float(source_minutes), float(target_minutes), float(test_minutes),
        int(num_targets), float(clip_seconds),
    )  # fmt: skip


@functools.lru_cache(maxsize=4)
def _make_corpus(
    seed: int, source_m: float, target_m: float, test_m: float, num_targets: int, clip_s: float
) -> Corpus:
    styles = speaker_styles(seed, num_targets)
    speakers = [
        synthesize_speaker(
            style, seed=seed, index=i, train_minutes=source_m if i == 0 else target_m,
            test_minutes=test_m, clip_seconds=clip_s,
        )
        for i, style in enumerate(styles)
    ]  # fmt: skip
    return Corpus(source=speakers[0], targets=tuple(speakers[1:]), seed=seed)


def corpus_checksum(corpus: Corpus) -> str:
    """SHA-256 of a corpus's data: every speaker's style, clip names, features and poses.

    Two corpora have the same checksum exactly when they hold the same speakers with the same
    styles and bit-identical clips, in the same order. The tests pin it for small
    configurations, so that a change that alters the generated data (which must bump
    :data:`GENERATOR_VERSION`) cannot go unnoticed; the waveforms are not part of it (the
    features are computed from them).

    Args:
        corpus: a :class:`Corpus`, e.g. from :func:`make_corpus`.

    Returns:
        the hex digest.
    """
    digest = hashlib.sha256()
    for spk in corpus.speakers:
        head = {"name": spk.name, "source": spk.train.source, "style": spk.style.to_dict()}
        digest.update(json.dumps(head, sort_keys=True).encode())
        for exp in (spk.train, spk.test):
            for clip in exp.clips:
                digest.update(clip.name.encode())
                _hash_array(digest, clip.audio)
                _hash_array(digest, clip.poses)
    return digest.hexdigest()


def _hash_array(digest: Any, array: np.ndarray) -> None:
    """Feed an array's dtype, shape and bytes to a hashlib digest."""
    array = np.ascontiguousarray(array)
    digest.update(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())


# --------------------------------------------------------------------------------------------
# 6. Writing the corpus in the speaker-folder format of SPEC 9
# --------------------------------------------------------------------------------------------


def write_corpus(
    corpus: Corpus | int,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    **sizes: float,
) -> Path:
    """Write the corpus as ``<out>/<speaker>/{train,test}/clip_NNN.{wav,npz}`` plus corpus.json.

    Each ``.wav`` is 16 kHz mono 32-bit float (so its features read back bit-identical), each
    ``.npz`` holds ``poses`` ((T, 52, 2) float32) and ``fps`` (15). ``corpus.json`` records the
    seed, sizes and every speaker's style. The folder is written next to ``out_dir`` and renamed
    into place, so a failed write leaves nothing half-done.

    Args:
        corpus: a :class:`Corpus`, or a seed to generate one with ``sizes``.
        out_dir: destination folder; must not exist or be empty unless ``overwrite``.
        overwrite: replace an existing non-empty ``out_dir``.
        **sizes: keyword arguments of :func:`make_corpus` when ``corpus`` is a seed.

    Returns:
        the path of the written folder.

    Raises:
        DataError: if ``out_dir`` exists and is not empty (and ``overwrite`` is False).
        ConfigError: on bad sizes, or sizes given together with a :class:`Corpus`.
    """
    import soundfile as sf

    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise DataError(
            f"{str(out)!r} already exists and is not empty; choose another folder or pass "
            "overwrite=True (--overwrite)"
        )
    if isinstance(corpus, Corpus):
        if sizes:
            raise ConfigError(f"sizes {sorted(sizes)} only apply when corpus is a seed")
    elif isinstance(corpus, (int, np.integer)):
        corpus = make_corpus(int(corpus), **sizes)
    else:
        raise ConfigError(f"corpus must be a Corpus or an int seed, got {type(corpus).__name__}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        meta_speakers = {}
        for spk in corpus.speakers:
            for split, exp in (("train", spk.train), ("test", spk.test)):
                folder = tmp / spk.name / split
                folder.mkdir(parents=True)
                for i, (spec, clip) in enumerate(zip(spk.specs(split), exp.clips, strict=True)):
                    synth = spk.synthesize(split, i, features=False)
                    sf.write(folder / f"{spec.stem}.wav", synth.wave, SAMPLE_RATE, "FLOAT")
                    np.savez(folder / f"{spec.stem}.npz", poses=clip.poses, fps=np.int64(FPS))
            meta_speakers[spk.name] = {
                "role": spk.style.role,
                "style": spk.style.to_dict(),
                "train": {"clips": len(spk.train.clips), "seconds": spk.train.duration},
                "test": {"clips": len(spk.test.clips), "seconds": spk.test.duration},
            }
        meta = {
            "format_version": FORMAT_VERSION,
            "generator": "personalize.synthetic",
            "generator_version": GENERATOR_VERSION,
            "seed": corpus.seed,
            "sample_rate": SAMPLE_RATE,
            "fps": FPS,
            "source": corpus.source.name,
            "targets": [t.name for t in corpus.targets],
            "speakers": meta_speakers,
        }
        (tmp / "corpus.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        if out.exists():
            if out.is_dir():
                shutil.rmtree(out)
            else:
                out.unlink()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


__all__ = [
    "ARMS",
    "FORMAT_VERSION",
    "GENERATOR_VERSION",
    "HAND_SHAPES",
    "NUM_CONTEXT_BINS",
    "SOURCE_NAME",
    "TARGET_NAMES",
    "ClipSpec",
    "Corpus",
    "SpeakerData",
    "SpeakerStyle",
    "SpeechEvents",
    "Stroke",
    "StrokePlan",
    "SynthClip",
    "Voice",
    "animate",
    "context_bins",
    "corpus_checksum",
    "energy_envelope",
    "make_corpus",
    "make_style",
    "plan_strokes",
    "render_speech",
    "skeleton",
    "speaker_styles",
    "speech_events",
    "synthesize_clip",
    "synthesize_speaker",
    "write_corpus",
]
