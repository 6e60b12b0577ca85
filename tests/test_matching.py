"""Motion matching (personalize.matching): hand-computed snaps, blends and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from personalize.data.audio import N_MELS, audio_frames_for
from personalize.data.experience import Clip, Experience
from personalize.data.poses import MASKED_JOINTS, MODEL_JOINTS, as_flat
from personalize.errors import ConfigError, DataError, PoseError
from personalize.matching import DEFAULT_AUDIO_WEIGHT, MotionLibrary, frame_audio, match_motion

MODEL = list(MODEL_JOINTS)


def constant(value: float, frames: int) -> np.ndarray:
    """``frames`` identical poses whose every coordinate is ``value``."""
    return np.full((frames, 52, 2), value, dtype=np.float32)


def test_the_library_holds_every_stretch_of_every_long_enough_clip():
    rng = np.random.default_rng(0)
    clips = [rng.normal(size=(t, 52, 2)).astype(np.float32) for t in (12, 3, 5)]
    library = MotionLibrary.from_poses(clips, segment=4, speaker="oliver")
    assert len(library) == (12 - 4 + 1) + 0 + (5 - 4 + 1)  # the 3-frame clip has no stretch
    assert library.segments.shape == (11, 4, 48, 2) and library.segments.dtype == np.float32
    np.testing.assert_array_equal(library.segments[2], clips[0][2:6, MODEL])
    np.testing.assert_array_equal(
        library.segments[9], clips[2][0:4, MODEL]
    )  # no cross-clip stretch
    assert library.speaker == "oliver"
    flat = MotionLibrary.from_poses([as_flat(clips[0])], segment=4)  # the PATS (T, 104) layout
    np.testing.assert_allclose(flat.segments, library.segments[:9])


def test_a_recorded_stretch_is_returned_as_it_was():
    rng = np.random.default_rng(1)
    clip = rng.normal(size=(40, 52, 2)).astype(np.float32)
    library = MotionLibrary.from_poses([clip], segment=6)
    generated = clip[7:30].copy()
    generated[:, list(MASKED_JOINTS)] = 0.0  # the generator's neck, nose and eyes
    out = match_motion(generated, library)
    np.testing.assert_allclose(out[:, MODEL], clip[7:30, MODEL], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(out[:, list(MASKED_JOINTS)], 0.0)  # kept as given


def test_overlapping_matches_blend_under_hann_weights():
    # Two recordings, one still at 0 and one still at 1; segments of 4 frames at a hop of 2.
    library = MotionLibrary.from_poses([constant(0.0, 4), constant(1.0, 4)], segment=4)
    generated = np.concatenate([constant(0.1, 3), constant(0.9, 3)])  # 6 frames
    out = match_motion(generated, library)[:, MODEL, 0]
    # segment 0 (frames 0-3: 0.1, 0.1, 0.1, 0.9) snaps to the 0s, segment 1 (frames 2-5) to the
    # 1s. Weights sin^2(pi k / 5), k = 1..4: 0.3455, 0.9045, 0.9045, 0.3455. Frame 2 takes
    # segment 0's third weight and segment 1's first: (0.9045 * 0 + 0.3455 * 1) / 1.25.
    w1, w2 = np.sin(np.pi / 5) ** 2, np.sin(2 * np.pi / 5) ** 2
    expected = [0.0, 0.0, w1 / (w1 + w2), w2 / (w1 + w2), 1.0, 1.0]
    np.testing.assert_allclose(out, np.repeat(np.array(expected)[:, None], 48, axis=1), atol=1e-6)
    assert expected[2] == pytest.approx(0.2764, abs=1e-4)


def test_the_last_segment_is_aligned_to_the_end():
    library = MotionLibrary.from_poses([constant(0.0, 4), constant(1.0, 4)], segment=4)
    generated = np.concatenate([constant(0.0, 4), constant(1.0, 3)])  # 7 frames: starts 0, 2, 3
    out = match_motion(generated, library)[:, MODEL, 0]
    assert out[-1] == pytest.approx(1.0) and out[0] == pytest.approx(0.0)


def test_a_batch_is_matched_window_by_window():
    rng = np.random.default_rng(2)
    library = MotionLibrary.from_poses([rng.normal(size=(50, 52, 2))], segment=8)
    batch = rng.normal(size=(3, 20, 52, 2)).astype(np.float32)
    out = match_motion(batch, library)
    assert out.shape == batch.shape and out.dtype == np.float32
    for i in range(3):
        np.testing.assert_array_equal(out[i], match_motion(batch[i], library))


def test_bad_input_is_refused_with_a_message_naming_it():
    rng = np.random.default_rng(3)
    with pytest.raises(ConfigError, match="segment must be an integer >= 2"):
        MotionLibrary.from_poses([rng.normal(size=(20, 52, 2))], segment=1)
    with pytest.raises(DataError, match="at least 10 frames; the longest of 2 has 6"):
        MotionLibrary.from_poses([rng.normal(size=(6, 52, 2)), rng.normal(size=(4, 52, 2))])
    nan = rng.normal(size=(20, 52, 2))
    nan[5, 3] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        MotionLibrary.from_poses([nan])
    library = MotionLibrary.from_poses([rng.normal(size=(20, 52, 2))], segment=8)
    with pytest.raises(DataError, match="needs at least 8 frames, got 5"):
        match_motion(rng.normal(size=(5, 52, 2)), library)
    with pytest.raises(PoseError, match="NaN"):
        match_motion(nan, library)
    with pytest.raises(PoseError, match="shape"):
        match_motion(rng.normal(size=(20, 51, 2)), library)


def test_generate_snaps_to_the_library_and_refuses_another_speakers(tiny_agent, tiny_corpus):
    features = tiny_corpus.source.test.clips[0].audio
    own = MotionLibrary.from_experience(tiny_corpus.source.train, segment=6)
    assert own.speaker == "lec_cosmic"
    plain = tiny_agent.generate(features=features, speaker="lec_cosmic")
    snapped = tiny_agent.generate(features=features, speaker="lec_cosmic", motion_library=own)
    np.testing.assert_array_equal(snapped, match_motion(plain, own, audio=features))
    assert not np.allclose(snapped, plain)
    target = tiny_corpus.targets[0]
    theirs = MotionLibrary.from_experience(target.train, segment=6)
    with pytest.raises(ConfigError, match=f"recordings of '{target.name}', not of 'lec_cosmic'"):
        tiny_agent.generate(features=features, speaker="lec_cosmic", motion_library=theirs)


def test_evaluate_scores_the_matched_poses_and_leaves_the_baselines_alone(tiny_agent, tiny_corpus):
    from personalize.evaluation import evaluation_windows, score_windows
    from personalize.inference import generate_for_windows

    source, test = tiny_corpus.source, tiny_corpus.source.test
    own = MotionLibrary.from_experience(source.train, segment=6)
    windows = evaluation_windows(test)
    row = tiny_agent.registry.get("lec_cosmic").row
    pred = generate_for_windows(tiny_agent.model, tiny_agent.stats, windows, row)
    expected = score_windows(
        match_motion(pred, own, audio=windows.audio), windows, tiny_agent.stats
    )
    matched = tiny_agent.evaluate(test, speaker="lec_cosmic", motion_library=own)
    assert matched == pytest.approx(expected, nan_ok=True)
    assert matched["fid"] != pytest.approx(tiny_agent.evaluate(test, speaker="lec_cosmic")["fid"])
    table = tiny_agent.evaluate(test, speaker="lec_cosmic", baselines=source.train,
                                motion_library=own)  # fmt: skip
    plain = tiny_agent.evaluate(test, speaker="lec_cosmic", baselines=source.train)
    assert table["model"] == pytest.approx(expected, nan_ok=True)
    assert table["median"] == pytest.approx(plain["median"], nan_ok=True)
    theirs = MotionLibrary.from_experience(tiny_corpus.targets[0].train, segment=6)
    with pytest.raises(ConfigError, match="not of 'lec_cosmic'"):
        tiny_agent.evaluate(test, speaker="lec_cosmic", motion_library=theirs)


def test_a_library_checks_whose_recordings_it_holds():
    clip = np.zeros((12, 52, 2), np.float32)
    MotionLibrary.from_poses([clip], segment=4, speaker="maher").check_speaker("maher")
    MotionLibrary.from_poses([clip], segment=4).check_speaker("anyone")  # speaker unknown
    with pytest.raises(ConfigError, match="recordings of 'maher', not of 'oliver'"):
        MotionLibrary.from_poses([clip], segment=4, speaker="maher").check_speaker("oliver")


# ----------------------------------------------------------------------------- speech in the cost


def still_clip(pose: float, loudness: float, frames: int = 12) -> Clip:
    """A clip that holds one pose over speech whose every band is ``loudness``."""
    audio = np.full((audio_frames_for(frames), N_MELS), loudness, dtype=np.float32)
    return Clip(audio, constant(pose, frames))


def test_frame_audio_averages_each_pose_frames_share_of_the_speech():
    audio = np.arange(7, dtype=np.float64)[:, None] * np.ones((1, N_MELS))
    # 7 audio frames over 3 pose frames: edges round(0, 2.33, 4.67, 7) = 0, 2, 5, 7
    np.testing.assert_allclose(frame_audio(audio, 3)[:, 0], [0.5, 3.0, 5.5])
    # more pose frames than audio frames: every pose frame still gets one audio frame
    np.testing.assert_allclose(frame_audio(audio[:2], 4)[:, 0], [0.0, 0.0, 1.0, 1.0])


def test_frame_audio_of_an_evaluation_window_is_the_retrieval_pooling():
    from personalize.baselines import _pooled
    from personalize.data.experience import AUDIO_WINDOW, WINDOW

    rng = np.random.default_rng(4)
    audio = rng.normal(size=(AUDIO_WINDOW, N_MELS))
    np.testing.assert_allclose(frame_audio(audio, WINDOW), _pooled(audio, np.array([0]))[0])


def test_speech_picks_between_stretches_that_move_alike():
    # Two recordings: still at 0 over loud speech (+1) and still at 0.2 over quiet speech (-1).
    # Per band the speech has mean 0 and std 1, and the poses a per-coordinate variance of 0.01.
    speaker = Experience("maher", (still_clip(0.0, 1.0), still_clip(0.2, -1.0)))
    query, quiet = constant(0.09, 12), np.full((audio_frames_for(12), N_MELS), -1.0)
    # poses alone: 0.09 is nearer 0 than 0.2
    poses_only = MotionLibrary.from_experience(speaker, segment=4, audio_weight=0.0)
    assert poses_only.audio is None
    np.testing.assert_allclose(match_motion(query, poses_only)[:, MODEL], 0.0)
    np.testing.assert_array_equal(match_motion(query, poses_only, audio=quiet),
                                  match_motion(query, poses_only))  # fmt: skip
    # with speech at w = 1: cost to the loud stretch 0.09²/0.01 + 1 * (1 - -1)² = 4.81, to the
    # quiet one 0.11²/0.01 + 0 = 1.21
    weighed = MotionLibrary.from_experience(speaker, segment=4, audio_weight=1.0)
    assert weighed.audio.shape == (2 * 9, 4, N_MELS)
    np.testing.assert_allclose(weighed.audio_mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(weighed.audio_std, 1.0)
    np.testing.assert_allclose(match_motion(query, weighed, audio=quiet)[:, MODEL], 0.2, atol=1e-6)
    # at w = 0.05 the speech term (0.2) no longer outweighs the poses' (0.81 against 1.21)
    light = MotionLibrary.from_experience(speaker, segment=4, audio_weight=0.05)
    np.testing.assert_allclose(match_motion(query, light, audio=quiet)[:, MODEL], 0.0, atol=1e-6)
    batch = np.stack([query, constant(0.15, 12)])  # 0.15: 2.25 to the loud one, 4.25 to 0.2
    loud = np.full((2, audio_frames_for(12), N_MELS), 1.0)
    out = match_motion(batch, weighed, audio=loud)  # loud speech pulls both windows to 0
    np.testing.assert_allclose(out[:, :, MODEL], 0.0, atol=1e-6)
    assert weighed.summary() == {"segment": 4, "candidates": 18, "audio_weight": 1.0}


def test_speech_matching_refuses_missing_or_bad_speech():
    speaker = Experience("maher", (still_clip(0.0, 1.0), still_clip(0.2, -1.0)))
    weighed = MotionLibrary.from_experience(speaker, segment=4)
    assert weighed.audio_weight == DEFAULT_AUDIO_WEIGHT > 0  # the default weighs speech
    query = constant(0.1, 12)
    with pytest.raises(ConfigError, match="pass the audio features the poses were generated"):
        match_motion(query, weighed)
    with pytest.raises(DataError, match=r"expected \(2, T_a, 64\) for 2 pose sequences"):
        match_motion(np.stack([query, query]), weighed, audio=np.zeros((80, N_MELS)))
    bad = np.zeros((80, N_MELS))
    bad[3, 5] = np.nan
    with pytest.raises(DataError, match="NaN"):
        match_motion(query, weighed, audio=bad)
    with pytest.raises(ConfigError, match="audio weight must be a number >= 0"):
        MotionLibrary.from_experience(speaker, segment=4, audio_weight=-1.0)
    with pytest.raises(DataError, match="needs the speech of its stretches"):
        MotionLibrary(weighed.segments, 4, audio_weight=0.5)  # poses only, yet weighs speech
