"""Tests of the synthetic corpus (SPEC 2.6): determinism, sizes, structure, files."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest
import soundfile as sf

from personalize import synthetic
from personalize.data.audio import audio_features
from personalize.data.poses import FPS, LWRIST, RSHOULDER, RWRIST, SHOULDER_WIDTH
from personalize.errors import ConfigError, DataError, UnknownSpeakerError

SMALL = dict(source_minutes=4.0, target_minutes=2.5, test_minutes=1.0)  # as conftest.TINY_CORPUS
TINY = dict(source_minutes=0.5, target_minutes=0.5, test_minutes=0.5, num_targets=1)

# Pinned checksums of generator version 2 (computed before synthetic.py became a package, so
# they prove the split kept the data bit-identical). A change that alters them alters the data:
# bump GENERATOR_VERSION and update them in the same commit.
PINNED_GENERATOR_VERSION = 2
SMALL_SHA256 = "2768869696785203a243752d02bd26d2fb8118aa6810883258e748626998d32f"
SMALL_FEATURES = (-46373719.6624, 317135670.193)  # (sum, sum of squares), rel. tolerance
TINY_SEED1_SHA256 = "644803da22be7392aadf57c8b760f51f4fa86673e75bd48582741e85e5f6f037"
SMALL_SOURCE_TEST_WAVES_SHA256 = "95c162d825ebbf6483021cba94a0805dae1e524113480b2db5379a516c4c2532"
STYLES_SEED3_SHA256 = "84c11010179fd222921570c7cd7d29301617c77a8241196cf4be2e2ccb9d5fd1"
# speaker_6: its waveform and poses bit for bit, its features to a relative tolerance
SPEAKER_6_CLIP_SHA256 = "5fb0c4ca946559dbc62b2591bf7299bd7c253aabaeff658ff17d7cf5951abbf6"
SPEAKER_6_FEATURES_SUM = -325819.4933
# make_corpus(seed=0), the default corpus: about 20 s to generate, so checked only on request
# (PERSONALIZE_CHECK_DEFAULT_CORPUS=1) to keep CI time flat.
DEFAULT_SHA256 = "e9e63d52880a29a2561c3ee1f1903b784ffaa40057c35901d9bb300fdf5ce78b"
DEFAULT_FEATURES = (-196810471.248, 1347523794.486)


@pytest.fixture(scope="module")
def corpus() -> synthetic.Corpus:
    return synthetic.make_corpus(seed=0, **SMALL)


def _sha256_of_arrays(*arrays: np.ndarray) -> str:
    digest = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def _wrists(style: synthetic.SpeakerStyle) -> list[int]:
    return {"right": [RWRIST], "left": [LWRIST], "both": [RWRIST, LWRIST]}[style.dominant_arm]


def _lag_correlation(clips, wrists: list[int], lag_frames: int) -> float:
    """Correlation of wrist speed at t with the energy envelope at t - lag."""
    a, b = [], []
    for clip in clips:
        pose = clip.poses[:, wrists]
        speed = np.linalg.norm(pose[2:] - pose[:-2], axis=-1).mean(-1)
        energy = synthetic.energy_envelope(clip.audio, clip.num_frames)[1:-1]
        if lag_frames >= 0:
            a.append(speed[lag_frames:])
            b.append(energy[: len(energy) - lag_frames])
        else:
            a.append(speed[:lag_frames])
            b.append(energy[-lag_frames:])
    return float(np.corrcoef(np.concatenate(a), np.concatenate(b))[0, 1])


# -- determinism -------------------------------------------------------------------------------


def test_same_seed_gives_identical_clips() -> None:
    style = synthetic.make_style("maher", seed=3)
    assert style == synthetic.make_style("maher", seed=3)
    one = synthetic.synthesize_clip(style, 8.0, (3, 1))
    two = synthetic.synthesize_clip(style, 8.0, (3, 1))
    np.testing.assert_array_equal(one.wave, two.wave)
    np.testing.assert_array_equal(one.features, two.features)
    np.testing.assert_array_equal(one.poses, two.poses)


def test_different_seed_gives_different_data(corpus: synthetic.Corpus) -> None:
    other = synthetic.make_corpus(seed=1, **TINY)
    assert other.seed == 1 and other.source.train.source == "synthetic:seed=1"
    a, b = corpus.source.train.clips[0], other.source.train.clips[0]
    assert a.audio.shape == b.audio.shape
    assert not np.allclose(a.audio, b.audio)
    assert not np.allclose(a.poses, b.poses)
    assert corpus.source.style.grounding != other.source.style.grounding


def test_corpus_data_matches_the_pinned_checksums(corpus: synthetic.Corpus) -> None:
    assert synthetic.GENERATOR_VERSION == PINNED_GENERATOR_VERSION, "update the pinned checksums"
    # Poses, styles and names bit for bit; the features (librosa's mel projection is a BLAS
    # product, whose summation order follows the thread count) to a relative 1e-9.
    assert synthetic.corpus_checksum(corpus) == SMALL_SHA256
    assert synthetic.features_fingerprint(corpus) == pytest.approx(SMALL_FEATURES, rel=1e-9)
    assert synthetic.corpus_checksum(synthetic.make_corpus(seed=1, **TINY)) == TINY_SEED1_SHA256
    waves = list(corpus.source.waveforms("test"))
    assert _sha256_of_arrays(*waves) == SMALL_SOURCE_TEST_WAVES_SHA256
    # Extra targets beyond the named ones get a random archetype: pin it too.
    styles = synthetic.speaker_styles(seed=3, num_targets=6)
    dumped = json.dumps([s.to_dict() for s in styles], sort_keys=True).encode()
    assert hashlib.sha256(dumped).hexdigest() == STYLES_SEED3_SHA256
    clip = synthetic.synthesize_clip(styles[-1], 8.0, (3, 1))
    assert styles[-1].name == "speaker_6"
    assert _sha256_of_arrays(clip.wave, clip.poses) == SPEAKER_6_CLIP_SHA256
    assert float(clip.features.astype(np.float64).sum()) == pytest.approx(
        SPEAKER_6_FEATURES_SUM, rel=1e-9
    )


def test_checksum_sees_every_change(corpus: synthetic.Corpus) -> None:
    """One changed value, one reordered clip or one changed style changes the checksum."""
    import dataclasses

    spk = corpus.targets[0]
    clips = list(spk.train.clips)
    poses = clips[0].poses.copy()
    poses[3, 7, 1] += np.float32(1e-3)
    clips[0] = dataclasses.replace(clips[0], poses=poses)
    changed = dataclasses.replace(spk, train=dataclasses.replace(spk.train, clips=tuple(clips)))
    swapped = dataclasses.replace(
        spk, train=dataclasses.replace(spk.train, clips=spk.train.clips[::-1])
    )
    restyled = dataclasses.replace(spk, style=dataclasses.replace(spk.style, lag_s=0.0))
    sums = {synthetic.corpus_checksum(corpus)}
    for other in (changed, swapped, restyled):
        variant = dataclasses.replace(corpus, targets=(other, *corpus.targets[1:]))
        sums.add(synthetic.corpus_checksum(variant))
    assert len(sums) == 4


@pytest.mark.skipif(
    os.environ.get("PERSONALIZE_CHECK_DEFAULT_CORPUS") != "1",
    reason="the default corpus takes ~20 s; set PERSONALIZE_CHECK_DEFAULT_CORPUS=1",
)
def test_default_corpus_matches_the_pinned_checksum() -> None:
    corpus = synthetic.make_corpus(seed=0)
    assert synthetic.corpus_checksum(corpus) == DEFAULT_SHA256
    assert synthetic.features_fingerprint(corpus) == pytest.approx(DEFAULT_FEATURES, rel=1e-9)


def test_speaker_is_regenerated_identically(corpus: synthetic.Corpus) -> None:
    spk = corpus.targets[1]
    again = synthetic.synthesize_speaker(
        spk.style, seed=0, index=2, train_minutes=2.5, test_minutes=1.0
    )
    for x, y in zip(spk.train.clips + spk.test.clips, again.train.clips + again.test.clips,
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(x.audio, y.audio)
        np.testing.assert_array_equal(x.poses, y.poses)


def test_make_corpus_is_cached_and_read_only(corpus: synthetic.Corpus) -> None:
    assert synthetic.make_corpus(seed=0, **SMALL) is corpus
    clip = corpus.source.train.clips[0]
    with pytest.raises(ValueError):
        clip.poses[0, 0, 0] = 0.0


def test_corpus_cache_is_explicit(monkeypatch: pytest.MonkeyPatch) -> None:
    """cache=False bypasses the cache; clear_corpus_cache empties it (on a private cache here,
    so that the other test modules keep their cached corpora)."""
    import functools

    from personalize.synthetic import corpus as corpus_module

    private = functools.lru_cache(maxsize=synthetic.CORPUS_CACHE_SIZE)(
        corpus_module._generate_corpus
    )
    monkeypatch.setattr(corpus_module, "_cached_corpus", private)
    cached = synthetic.make_corpus(seed=1, **TINY)
    assert synthetic.make_corpus(seed=1, **TINY) is cached
    fresh = synthetic.make_corpus(seed=1, **TINY, cache=False)
    assert fresh is not cached and private.cache_info().currsize == 1
    assert synthetic.corpus_checksum(fresh) == synthetic.corpus_checksum(cached)
    assert not fresh.source.train.clips[0].poses.flags.writeable
    synthetic.clear_corpus_cache()
    assert private.cache_info().currsize == 0
    assert synthetic.make_corpus(seed=1, **TINY) is not cached


# -- sizes and layout --------------------------------------------------------------------------


def test_sizes_names_and_source(corpus: synthetic.Corpus) -> None:
    assert corpus.source.name == synthetic.SOURCE_NAME == "lec_cosmic"
    assert [t.name for t in corpus.targets] == ["oliver", "maher", "chemistry", "ytch_prof"]
    assert corpus.names == ("lec_cosmic", "oliver", "maher", "chemistry", "ytch_prof")
    assert corpus.source.train.duration == pytest.approx(240.0)
    for spk in corpus.targets:
        assert spk.train.duration == pytest.approx(150.0)
        assert len(spk.train.clips) == 5
    for spk in corpus.speakers:
        assert spk.test.duration == pytest.approx(60.0)
        assert spk.train.source == spk.test.source == "synthetic:seed=0"
        assert spk.style.role == ("source" if spk is corpus.source else "target")
        for clip in spk.train.clips + spk.test.clips:
            assert clip.audio.shape[1] == 64
            assert abs(len(clip.audio) / 100 - clip.num_frames / FPS) < 0.05
    # 2.5 minutes of 30 s clips hold 35 whole windows: enough for a 2-minute subset (28).
    assert len(corpus.targets[0].train.subset(minutes=2, seed=0).chunks()) == 28


def test_more_targets_and_speaker_lookup() -> None:
    names = [s.name for s in synthetic.speaker_styles(seed=0, num_targets=7)]
    assert names == [
        "lec_cosmic", "oliver", "maher", "chemistry", "ytch_prof", "lec_evol", "speaker_6",
        "speaker_7",
    ]  # fmt: skip
    assert len(set(names)) == len(names)


def test_unknown_speaker_and_bad_sizes(corpus: synthetic.Corpus) -> None:
    assert corpus.speaker("maher") is corpus.targets[1]
    with pytest.raises(UnknownSpeakerError, match="oliver"):
        corpus.speaker("nobody")
    with pytest.raises(ConfigError, match="clip_seconds"):
        synthetic.make_corpus(seed=0, clip_seconds=2.0)
    with pytest.raises(ConfigError, match="target_minutes"):
        synthetic.make_corpus(seed=0, target_minutes=0)
    with pytest.raises(ConfigError, match="num_targets"):
        synthetic.speaker_styles(seed=0, num_targets=0)


def test_train_and_test_are_disjoint(corpus: synthetic.Corpus) -> None:
    for spk in corpus.speakers:
        train_seeds = {s.seed for s in spk.specs("train")}
        test_seeds = {s.seed for s in spk.specs("test")}
        assert not train_seeds & test_seeds
        train_windows = {c.poses[i : i + 8].tobytes() for c in spk.train.clips
                         for i in range(0, c.num_frames - 8, 8)}  # fmt: skip
        for clip in spk.test.clips:
            for i in range(0, clip.num_frames - 8, 8):
                assert clip.poses[i : i + 8].tobytes() not in train_windows


def test_poses_are_normalized_and_plausible(corpus: synthetic.Corpus) -> None:
    for spk in corpus.speakers:
        poses = spk.train.all_poses()
        assert poses.shape[1:] == (52, 2) and poses.dtype == np.float32
        np.testing.assert_allclose(
            np.linalg.norm(poses[:, RSHOULDER], axis=-1), SHOULDER_WIDTH, atol=1e-3
        )
        neck = poses[:, 0]
        assert np.all(np.abs(neck - [380, 300]).max(axis=0) < 25)
        upper = np.linalg.norm(poses[:, 2] - poses[:, 1], axis=-1)
        assert 150 < upper.mean() < 320  # upper arm about 1.5 shoulder widths
        fingers = poses[:, 32:52]
        assert fingers.std(axis=0).mean() > 3  # fingers move


# -- structure: the audio, the grounding, the timing --------------------------------------------


def test_audio_is_speech_like() -> None:
    style = synthetic.make_style("chemistry", seed=0)
    clip = synthetic.synthesize_clip(style, 20.0, (0, 9))
    ev = clip.events
    energy = synthetic.energy_envelope(clip.features, len(clip.poses))
    frame = np.round(ev.nucleus_center * FPS).astype(int)
    speech = energy[frame].mean()
    talking = np.zeros(len(energy), bool)
    for on, dur in zip(ev.onset, ev.duration, strict=True):
        talking[int(on * FPS) : int(np.ceil((on + dur) * FPS)) + 2] = True
    assert (~talking).sum() > 10  # there are pauses
    assert speech > energy[~talking].mean() + 1.0
    assert energy[frame[ev.stressed]].mean() > energy[frame[~ev.stressed]].mean()
    assert 2.5 < len(ev) / 20 < 6  # syllables per second
    # The pitch contour is higher on stressed syllables and falls over the phrase.
    assert ev.f0_start[ev.stressed].mean() > 1.1 * ev.f0_start[~ev.stressed].mean()
    assert np.abs(clip.wave).max() < 1.0


def test_same_audio_different_speakers_different_gestures() -> None:
    oliver = synthetic.make_style("oliver", seed=0)
    maher = synthetic.make_style("maher", seed=0)
    assert oliver.grounding != maher.grounding
    clip = synthetic.synthesize_clip(oliver, 60.0, (0, 5))
    a = synthetic.animate(oliver, clip.events, len(clip.poses), seed=1)
    b = synthetic.animate(maher, clip.events, len(clip.poses), seed=1)
    gap = np.linalg.norm(a[:, [RWRIST, LWRIST]] - b[:, [RWRIST, LWRIST]], axis=-1).mean()
    assert gap > 60.0
    # Each speaker fires strokes chosen by the acoustic context through its own table.
    bins = synthetic.context_bins(clip.events)
    for style in (oliver, maher):
        plan = synthetic.plan_strokes(style, clip.events)
        assert len(plan.time) >= 20
        expected = np.asarray(style.grounding)[bins[plan.syllable]]
        np.testing.assert_array_equal(plan.stroke, expected)
        np.testing.assert_allclose(
            plan.time, clip.events.nucleus_center[plan.syllable] + style.lag_s
        )


def test_stroke_choice_depends_on_acoustic_context() -> None:
    """Wrist positions at stroke apex cluster by stroke; the context decides the stroke."""
    style = synthetic.make_style("oliver", seed=0)
    clip = synthetic.synthesize_clip(style, 120.0, (0, 6))
    plan = synthetic.plan_strokes(style, clip.events)
    bins = synthetic.context_bins(clip.events)[plan.syllable]
    assert len(set(bins.tolist())) >= 8  # many contexts occur
    assert len(set(plan.stroke.tolist())) == len(style.strokes)
    apex = np.round((plan.time + 0.25) * FPS).astype(int)
    keep = apex < len(clip.poses)
    wrist = clip.poses[apex[keep], RWRIST]
    labels = plan.stroke[keep]
    means = np.stack([wrist[labels == k].mean(0) for k in np.unique(labels)])
    within = np.mean([np.linalg.norm(wrist[labels == k] - wrist[labels == k].mean(0), axis=-1)
                      .mean() for k in np.unique(labels)])  # fmt: skip
    between = np.linalg.norm(means[:, None] - means[None], axis=-1)
    assert between[np.triu_indices(len(means), 1)].min() > within


def test_gestures_follow_audio_energy_at_the_speakers_lag(corpus: synthetic.Corpus) -> None:
    for spk in corpus.speakers:
        wrists = _wrists(spk.style)
        lag = round(spk.style.lag_s * FPS)
        at_lag = _lag_correlation(spk.train.clips, wrists, lag)
        assert at_lag > 0.1, (spk.name, at_lag)  # strokes held through phrases dilute it (v2)
        curve = [_lag_correlation(spk.train.clips, wrists, k) for k in range(-10, 11)]
        peak = (int(np.argmax(curve)) - 10) / FPS
        assert abs(peak - spk.style.lag_s) <= 0.15, (spk.name, peak, spk.style.lag_s)
        far = _lag_correlation(spk.train.clips, wrists, lag + 9)
        assert at_lag > far + 0.1


def test_speakers_differ_in_style(corpus: synthetic.Corpus) -> None:
    styles = {s.name: s.style for s in corpus.speakers}
    assert {s.dominant_arm for s in styles.values()} == {"right", "left", "both"}
    assert len({round(s.lag_s, 2) for s in styles.values()}) == len(styles)
    # The dominant arm moves more than the other one.
    for spk in corpus.speakers:
        poses = spk.train.all_poses()
        move_r = np.linalg.norm(np.diff(poses[:, RWRIST], axis=0), axis=-1).mean()
        move_l = np.linalg.norm(np.diff(poses[:, LWRIST], axis=0), axis=-1).mean()
        if spk.style.dominant_arm == "right":
            assert move_r > 1.5 * move_l
        elif spk.style.dominant_arm == "left":
            assert move_l > 1.5 * move_r


def test_style_round_trips_through_json() -> None:
    for style in synthetic.speaker_styles(seed=2, num_targets=6):
        data = json.loads(json.dumps(style.to_dict()))
        assert synthetic.SpeakerStyle.from_dict(data) == style


# -- files ------------------------------------------------------------------------------------


def test_write_corpus_writes_the_speaker_folder_format(corpus, tmp_path) -> None:
    out = synthetic.write_corpus(corpus, tmp_path / "synth")
    meta = json.loads((out / "corpus.json").read_text())
    assert meta["seed"] == 0 and meta["source"] == "lec_cosmic"
    assert meta["targets"] == ["oliver", "maher", "chemistry", "ytch_prof"]
    assert set(meta["speakers"]) == set(corpus.names)
    for spk in corpus.speakers:
        for split, exp in (("train", spk.train), ("test", spk.test)):
            wavs = sorted((out / spk.name / split).glob("*.wav"))
            npzs = sorted((out / spk.name / split).glob("*.npz"))
            assert len(wavs) == len(npzs) == len(exp.clips)
            assert [w.stem for w in wavs] == [n.stem for n in npzs]
    # A written clip reads back to exactly the experience's features and poses.
    clip = corpus.targets[2].test.clips[1]
    stem = out / "chemistry" / "test" / "clip_001"
    wave, rate = sf.read(f"{stem}.wav", dtype="float32")
    assert rate == 16000
    np.testing.assert_allclose(audio_features(wave, rate), clip.audio, atol=1e-5)
    np.testing.assert_allclose(audio_features(f"{stem}.wav"), clip.audio, atol=1e-5)
    with np.load(f"{stem}.npz") as data:
        np.testing.assert_array_equal(data["poses"], clip.poses)
        assert int(data["fps"]) == 15
    style = synthetic.SpeakerStyle.from_dict(meta["speakers"]["chemistry"]["style"])
    assert style == corpus.targets[2].style
    with pytest.raises(DataError, match="not empty"):
        synthetic.write_corpus(corpus, out)
    assert synthetic.write_corpus(corpus, out, overwrite=True) == out
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left


def test_failed_write_leaves_the_old_folder(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    tiny = synthetic.make_corpus(seed=1, **TINY)
    out = synthetic.write_corpus(tiny, tmp_path / "synth")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", fail)
    with pytest.raises(OSError, match="disk full"):
        synthetic.write_corpus(tiny, out, overwrite=True)
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert [p.name for p in tmp_path.iterdir()] == ["synth"]  # no temp folder left
