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

The package is split by concern: :mod:`~personalize.synthetic.styles` (who speaks),
:mod:`~personalize.synthetic.speech` (syllables and waveform),
:mod:`~personalize.synthetic.gestures` (which stroke fires when),
:mod:`~personalize.synthetic.body` (skeleton and motion), :mod:`~personalize.synthetic.corpus`
(clips, speakers, the corpus and its cache) and :mod:`~personalize.synthetic.files` (writing
it to disk). Every public name is importable from ``personalize.synthetic``.

``make_corpus`` keeps the last :data:`CORPUS_CACHE_SIZE` corpora it generated in memory, so
that the tests, benchmarks and CLI calls of one process that ask for the same corpus share one
copy (its arrays are read-only for that reason); pass ``cache=False`` for a private copy, and
call :func:`clear_corpus_cache` to free the memory.
"""

from personalize.synthetic.body import FOREARM, UPPER_ARM, animate, skeleton
from personalize.synthetic.corpus import (
    CORPUS_CACHE_SIZE,
    ClipSpec,
    Corpus,
    SpeakerData,
    SynthClip,
    clear_corpus_cache,
    corpus_checksum,
    corpus_from_styles,
    features_fingerprint,
    make_corpus,
    synthesize_clip,
    synthesize_speaker,
)
from personalize.synthetic.files import FORMAT_VERSION, write_corpus
from personalize.synthetic.gestures import StrokePlan, context_bins, plan_strokes
from personalize.synthetic.speech import (
    SpeechEvents,
    energy_envelope,
    render_speech,
    speech_events,
)
from personalize.synthetic.styles import (
    ARMS,
    GENERATOR_VERSION,
    HAND_SHAPES,
    NUM_CONTEXT_BINS,
    SOURCE_NAME,
    TARGET_NAMES,
    ArmPose,
    SpeakerStyle,
    Stroke,
    Voice,
    make_style,
    speaker_styles,
)

__all__ = [
    "ARMS",
    "CORPUS_CACHE_SIZE",
    "FOREARM",
    "FORMAT_VERSION",
    "GENERATOR_VERSION",
    "HAND_SHAPES",
    "NUM_CONTEXT_BINS",
    "SOURCE_NAME",
    "TARGET_NAMES",
    "UPPER_ARM",
    "ArmPose",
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
    "clear_corpus_cache",
    "context_bins",
    "corpus_checksum",
    "corpus_from_styles",
    "features_fingerprint",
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
