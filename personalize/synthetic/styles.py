"""Who speaks: the voice, gesture style and grounding table of each synthetic speaker.

A :class:`SpeakerStyle` is everything that makes one speaker of the corpus different from the
others, as plain JSON-compatible values (it is written to ``corpus.json``). The named speakers
(:data:`SOURCE_NAME`, :data:`TARGET_NAMES`) have fixed archetypes; :func:`make_style` adds the
seeded strokes, grounding table and small jitters, and :func:`speaker_styles` lists the styles
of a whole corpus.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from personalize.errors import ConfigError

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


def speaker_styles(seed: int = 0, num_targets: int = 4) -> tuple[SpeakerStyle, ...]:
    """The styles of the corpus speakers, source first, then ``num_targets`` targets.

    Targets are named by :data:`TARGET_NAMES` in order, then ``speaker_6``, ``speaker_7``, ...
    """
    if not isinstance(num_targets, int) or num_targets < 1:
        raise ConfigError(f"num_targets must be a positive integer, got {num_targets!r}")
    names = [*TARGET_NAMES, *(f"speaker_{i + 1}" for i in range(len(TARGET_NAMES), num_targets))]
    source = make_style(SOURCE_NAME, seed=seed, role="source")
    return (source, *(make_style(n, seed=seed) for n in names[:num_targets]))
