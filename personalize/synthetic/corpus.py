"""Clips, speakers and the corpus: generating the data from the styles, and its cache.

:func:`synthesize_clip` makes one clip (events, waveform, features, poses) from a seed;
:func:`synthesize_speaker` makes a speaker's train and held-out test clips; :func:`make_corpus`
makes the whole corpus and keeps the last few in an explicit in-process cache
(:func:`clear_corpus_cache`). :func:`corpus_checksum` fingerprints a corpus's data, which the
tests pin so that a refactor cannot change the data unnoticed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from personalize.data.audio import SAMPLE_RATE, audio_features
from personalize.data.experience import WINDOW, Clip, Experience
from personalize.data.poses import FPS
from personalize.errors import ConfigError, DataError, UnknownSpeakerError
from personalize.synthetic.body import animate
from personalize.synthetic.speech import SpeechEvents, render_speech, speech_events
from personalize.synthetic.styles import GENERATOR_VERSION, SpeakerStyle, speaker_styles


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


CORPUS_CACHE_SIZE = 4
"""How many corpora :func:`make_corpus` keeps in memory (least recently used dropped first)."""


def make_corpus(
    seed: int = 0,
    *,
    source_minutes: float = 20.0,
    target_minutes: float = 12.0,
    test_minutes: float = 2.5,
    num_targets: int = 4,
    clip_seconds: float = 30.0,
    cache: bool = True,
) -> Corpus:
    """Generate the synthetic corpus, by default through an in-process cache.

    Generating the default corpus takes seconds (about 20 s on one core), and the tests,
    benchmarks and CLI commands of one process ask for the same few corpora again and again.
    So, with ``cache=True`` (the default), the last :data:`CORPUS_CACHE_SIZE` corpora are kept
    in memory, keyed by these arguments, and a repeated call returns the same object. The
    default corpus takes about 150 MB of memory; free the cache with
    :func:`clear_corpus_cache`, or pass ``cache=False`` to generate a private copy that is not
    stored (bit-identical to the cached one).

    Args:
        seed: corpus seed; the same seed gives bit-identical data.
        source_minutes: training data of the source speaker, minutes (default 20).
        target_minutes: training data of each target speaker, minutes (default 12, enough for
            the 10-minute subsets of SPEC 7).
        test_minutes: held-out data of every speaker, minutes (default 2.5).
        num_targets: number of target speakers (default 4: oliver, maher, chemistry,
            ytch_prof).
        clip_seconds: approximate length of each clip, seconds (default 30).
        cache: look the corpus up in (and add it to) the in-process cache; default True.

    Returns:
        a :class:`Corpus`. Its arrays are read-only (a cached corpus is shared by every caller).

    Raises:
        ConfigError: on a non-positive size or clips shorter than one 64-frame window.
    """
    _check_sizes(
        source_minutes=source_minutes, target_minutes=target_minutes,
        test_minutes=test_minutes, clip_seconds=clip_seconds,
    )  # fmt: skip
    key = (
        int(seed), float(source_minutes), float(target_minutes), float(test_minutes),
        int(num_targets), float(clip_seconds),
    )  # fmt: skip
    return _cached_corpus(*key) if cache else _generate_corpus(*key)


def clear_corpus_cache() -> None:
    """Drop every corpus :func:`make_corpus` keeps in memory (the next call regenerates)."""
    _cached_corpus.cache_clear()


def corpus_from_styles(
    styles: Sequence[SpeakerStyle],
    seed: int = 0,
    *,
    source_minutes: float = 20.0,
    target_minutes: float = 12.0,
    test_minutes: float = 2.5,
    clip_seconds: float = 30.0,
) -> Corpus:
    """A corpus of explicitly given speakers, generated exactly as :func:`make_corpus` does.

    :func:`make_corpus` is this function on :func:`speaker_styles`; passing other styles (for
    example speakers calibrated against real statistics, as ``bench/check_corpus.py`` does)
    gives a corpus with the same structure, API and seeding. Not cached.

    Args:
        styles: the source speaker's style first, then the targets' in learning order.
        seed: corpus seed (clip seeds are ``(seed, GENERATOR_VERSION, index, split, clip)``).
        source_minutes: training data of the source speaker, minutes.
        target_minutes: training data of each target speaker, minutes.
        test_minutes: held-out data of every speaker, minutes.
        clip_seconds: approximate length of each clip, seconds.

    Raises:
        ConfigError: with fewer than two styles, or on a non-positive size.
    """
    if len(styles) < 2:
        raise ConfigError(f"a corpus needs a source and at least one target; got {len(styles)}")
    _check_sizes(
        source_minutes=source_minutes, target_minutes=target_minutes,
        test_minutes=test_minutes, clip_seconds=clip_seconds,
    )  # fmt: skip
    speakers = [
        synthesize_speaker(
            style, seed=seed, index=i, train_minutes=source_minutes if i == 0 else target_minutes,
            test_minutes=test_minutes, clip_seconds=clip_seconds,
        )
        for i, style in enumerate(styles)
    ]  # fmt: skip
    return Corpus(source=speakers[0], targets=tuple(speakers[1:]), seed=seed)


def _generate_corpus(
    seed: int, source_m: float, target_m: float, test_m: float, num_targets: int, clip_s: float
) -> Corpus:
    return corpus_from_styles(
        speaker_styles(seed, num_targets), seed, source_minutes=source_m,
        target_minutes=target_m, test_minutes=test_m, clip_seconds=clip_s,
    )  # fmt: skip


_cached_corpus = functools.lru_cache(maxsize=CORPUS_CACHE_SIZE)(_generate_corpus)
"""The cache behind :func:`make_corpus` (``functools.lru_cache`` of :func:`_generate_corpus`)."""


def corpus_checksum(corpus: Corpus, *, features: bool = False) -> str:
    """SHA-256 of a corpus's data: every speaker's style, clip names and poses.

    Two corpora have the same checksum exactly when they hold the same speakers with the same
    styles and bit-identical poses, in the same order. The tests pin it for small
    configurations, so that a change that alters the generated data (which must bump
    :data:`GENERATOR_VERSION`) cannot go unnoticed.

    The audio features are left out by default: they are librosa's log-mel of the waveforms,
    and its mel projection is a BLAS matrix product whose summation order depends on the
    number of threads, so the features agree across thread counts to about 1e-11 (relative),
    not bit for bit. :func:`features_fingerprint` checks them with a tolerance;
    ``features=True`` hashes them too (bitwise, for one thread count).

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
                if features:
                    _hash_array(digest, clip.audio)
                _hash_array(digest, clip.poses)
    return digest.hexdigest()


def features_fingerprint(corpus: Corpus) -> tuple[float, float]:
    """(sum, sum of squares) of every audio feature of the corpus, in float64.

    Compared with a relative tolerance (see :func:`corpus_checksum` for why not bitwise)."""
    total = squares = 0.0
    for spk in corpus.speakers:
        for exp in (spk.train, spk.test):
            for clip in exp.clips:
                audio = clip.audio.astype(np.float64)
                total += float(audio.sum())
                squares += float(np.square(audio).sum())
    return total, squares


def _hash_array(digest: Any, array: np.ndarray) -> None:
    """Feed an array's dtype, shape and bytes to a hashlib digest."""
    array = np.ascontiguousarray(array)
    digest.update(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
