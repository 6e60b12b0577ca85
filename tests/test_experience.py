"""Tests of experiences: windows, low-resource subsets and time-disjoint splits (SPEC 2.5).

The data here carries its own provenance: the neck x coordinate of every pose frame (kept
absolute by the pose layout) and audio feature 0 of every audio frame hold
``clip * 1e5 + frame index``, so any window can be traced back to the frames it was cut from.
"""

from __future__ import annotations

import numpy as np
import pytest

from personalize.data.audio import audio_frames_for
from personalize.data.experience import (
    AUDIO_WINDOW,
    HOP,
    WINDOW,
    Clip,
    Experience,
    Windows,
    audio_span,
    concat_windows,
)
from personalize.errors import DataError, PoseError

CLIP_ID = 100_000


def traced_clip(clip: int, frames: int, text_dim: int = 0) -> Clip:
    """A clip whose pose and audio frames carry ``clip * 1e5 + index`` as their identity."""
    rng = np.random.default_rng(clip)
    poses = rng.normal(0, 50, (frames, 52, 2)).astype(np.float32)
    poses[:, 0, 0] = clip * CLIP_ID + np.arange(frames)
    n_audio = audio_frames_for(frames)
    audio = rng.normal(-5, 1, (n_audio, 64)).astype(np.float32)
    audio[:, 0] = clip * CLIP_ID + np.arange(n_audio)
    text = None
    if text_dim:
        text = rng.normal(0, 1, (frames, text_dim)).astype(np.float32)
        text[:, 0] = clip * CLIP_ID + np.arange(frames)
    return Clip(audio, poses, text, name=f"clip{clip}")


def traced_experience(*frames: int, speaker: str = "ann", text_dim: int = 0) -> Experience:
    clips = tuple(traced_clip(i, n, text_dim) for i, n in enumerate(frames))
    return Experience(speaker, clips, source="test")


def frame_ids(windows: Windows) -> np.ndarray:
    """``(N, 64)`` original identities of every pose frame of every window."""
    return windows.poses[:, :, 0, 0].astype(np.int64)


def covered(experience: Experience) -> set[int]:
    return {int(i) for c in experience.clips for i in c.poses[:, 0, 0]}


def test_constants():
    assert (WINDOW, HOP, AUDIO_WINDOW) == (64, 5, 427)


def test_windows_hop_5_and_aligned_audio():
    exp = traced_experience(200)
    w = exp.windows()
    n = (200 - 64) // 5 + 1
    assert len(w) == exp.num_windows() == n == 28
    assert w.audio.shape == (n, 427, 64) and w.poses.shape == (n, 64, 52, 2) and w.text is None
    ids = frame_ids(w)
    np.testing.assert_array_equal(ids, np.arange(n)[:, None] * 5 + np.arange(64))
    # The audio span of window i starts at pose frame 5 i, i.e. audio frame round(5 i * 100/15).
    starts = w.audio[:, 0, 0].astype(np.int64)
    np.testing.assert_array_equal(starts, np.round(np.arange(n) * 5 * 100 / 15).astype(int))
    assert np.all(np.diff(w.audio[:, :, 0], axis=1) == 1)  # contiguous audio frames
    assert w.nbytes == w.audio.nbytes + w.poses.nbytes


def test_windows_with_other_length_and_hop():
    exp = traced_experience(200)
    w = exp.windows(length=32, hop=32)
    assert len(w) == 6 and w.audio.shape[1] == audio_frames_for(32)
    np.testing.assert_array_equal(frame_ids(w)[:, 0], np.arange(6) * 32)


def test_windows_never_cross_clips():
    exp = traced_experience(100, 70, 63)
    w = exp.windows()
    assert len(w) == 8 + 2  # (100-64)//5+1 and (70-64)//5+1; the 63-frame clip has none
    clip_of = frame_ids(w) // CLIP_ID
    assert np.all(clip_of == clip_of[:, :1])  # one clip per window
    assert exp.num_frames == 233 and exp.duration == pytest.approx(233 / 15)


def test_text_windows_follow_poses():
    exp = traced_experience(120, text_dim=8)
    assert exp.has_text and exp.text_dim == 8
    w = exp.windows()
    assert w.text.shape == (len(w), 64, 8)
    np.testing.assert_array_equal(w.text[:, :, 0].astype(np.int64), frame_ids(w))


def test_audio_span_edge_pads():
    audio = np.arange(20 * 64, dtype=np.float32).reshape(20, 64)
    span = audio_span(audio, 0, 64)
    assert span.shape == (427, 64)
    np.testing.assert_array_equal(span[:20], audio)
    np.testing.assert_array_equal(span[20:], np.repeat(audio[-1:], 407, axis=0))


def test_subset_two_minutes_is_28_windows_and_deterministic():
    exp = traced_experience(*[450] * 10)  # 10 clips of 30 s: 70 chunks of 64 frames
    sub = exp.subset(minutes=2, seed=0)
    assert sub.num_frames == 28 * 64 and sub.num_windows(hop=WINDOW) == 28
    assert sub.duration == pytest.approx(28 * 64 / 15)  # ≈ 119.5 s
    again = exp.subset(minutes=2, seed=0)
    assert [c.name for c in again.clips] == [c.name for c in sub.clips]
    for a, b in zip(again.clips, sub.clips, strict=True):
        np.testing.assert_array_equal(a.poses, b.poses)
        np.testing.assert_array_equal(a.audio, b.audio)
    other = exp.subset(minutes=2, seed=1)
    assert covered(other) != covered(sub)
    assert exp.subset(minutes=0.5, seed=0).num_frames == 7 * 64
    assert sub.speaker == "ann" and sub.source == "test"


def test_subset_chunks_are_the_frames_the_subset_holds():
    exp = traced_experience(*[450] * 10)
    chunks = exp.subset_chunks(minutes=2, seed=4)
    assert len(chunks) == 28 and len(set(chunks)) == 28
    drawn = np.concatenate([exp.clips[c].poses[s : s + WINDOW] for c, s in sorted(chunks)])
    held = np.concatenate([clip.poses for clip in exp.subset(minutes=2, seed=4).clips])
    np.testing.assert_array_equal(drawn, held)


def test_subset_of_ten_minutes_is_140_windows():
    exp = traced_experience(*[64 * 15] * 10)  # 150 chunks
    assert exp.subset(minutes=10, seed=3).num_windows(hop=WINDOW) == 140


def test_subset_keeps_audio_aligned_with_poses():
    exp = traced_experience(*[450] * 4)
    sub = exp.subset(minutes=1, seed=2)
    for clip in sub.clips:
        first = int(clip.poses[0, 0, 0])
        c, f = divmod(first, CLIP_ID)
        assert int(clip.audio[0, 0]) == c * CLIP_ID + round(f * 100 / 15)
        assert np.all(np.diff(clip.poses[:, 0, 0]) == 1)  # merged runs are contiguous
    # Adjacent chunks merge: windows at hop 5 may then span two chunks, never a gap.
    ids = frame_ids(sub.windows())
    assert np.all(np.diff(ids, axis=1) == 1)


def test_subset_errors():
    exp = traced_experience(450, 450)  # 14 chunks: 1 minute
    with pytest.raises(DataError, match="has 14 windows"):
        exp.subset(minutes=2)
    with pytest.raises(DataError, match="positive"):
        exp.subset(minutes=0)


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_split_never_overlaps_in_time(seed):
    exp = traced_experience(450, 300, 700, 90)
    train, test = exp.split(0.2, seed=seed)
    assert covered(train).isdisjoint(covered(test))
    # Every hop-5 training window and every evaluation window: disjoint frame sets.
    train_frames = set(frame_ids(train.windows()).ravel().tolist())
    test_frames = set(frame_ids(test.windows(hop=WINDOW)).ravel().tolist())
    assert train_frames.isdisjoint(test_frames)
    assert train_frames | test_frames <= covered(exp)
    chunks = len(exp.chunks())
    assert test.num_frames == round(chunks * 0.2) * 64
    assert train.num_frames + test.num_frames == chunks * 64
    again_train, again_test = exp.split(0.2, seed=seed)
    assert covered(again_test) == covered(test)


def test_split_of_a_subset_stays_disjoint_and_inside_it():
    exp = traced_experience(*[450] * 10)
    sub = exp.subset(minutes=2, seed=0)
    train, test = sub.split(0.2, seed=0)
    assert covered(train).isdisjoint(covered(test))
    assert covered(train) | covered(test) == covered(sub)
    assert test.num_windows(hop=WINDOW) == 6 and train.num_windows(hop=WINDOW) == 22


def test_split_errors():
    with pytest.raises(DataError, match="too short to split"):
        traced_experience(100).split(0.2)
    with pytest.raises(DataError, match=r"\(0, 1\)"):
        traced_experience(300).split(1.0)
    with pytest.raises(DataError, match="no clip of 64 frames"):
        traced_experience(63, 40).windows()


def test_clip_validation():
    good = traced_clip(0, 100)
    with pytest.raises(DataError, match="disagree in duration"):
        Clip(good.audio[:300], good.poses, name="short-audio")
    with pytest.raises(DataError, match="expected \\(T_a, 64\\)"):
        Clip(good.audio[:, :32], good.poses)
    bad_audio = good.audio.copy()
    bad_audio[3, 3] = np.nan
    with pytest.raises(DataError, match="NaN"):
        Clip(bad_audio, good.poses)
    bad_poses = good.poses.copy()
    bad_poses[7, 2, 1] = np.inf
    with pytest.raises(PoseError, match="frame 7"):
        Clip(good.audio, bad_poses, name="x")
    with pytest.raises(DataError, match="text features"):
        Clip(good.audio, good.poses, text=np.zeros((99, 4)))
    with pytest.raises(PoseError):
        Clip(good.audio[:0], good.poses[:0])


def test_clip_accepts_flat_pats_poses_and_crops():
    good = traced_clip(0, 100)
    flat = np.swapaxes(good.poses, 1, 2).reshape(100, 104)
    clip = Clip(good.audio, flat, name="flat")
    np.testing.assert_array_equal(clip.poses, good.poses)
    part = clip.crop(30, 94)
    assert part.num_frames == 64 and part.name == "flat[30:94]"
    assert int(part.audio[0, 0]) == 200 and len(part.audio) == 427


def test_experience_validation_and_helpers():
    with pytest.raises(DataError, match="mixes clips"):
        Experience("ann", (traced_clip(0, 80), traced_clip(1, 80, text_dim=4)))
    a, b = traced_experience(80), traced_experience(90, speaker="bob")
    with pytest.raises(DataError, match="cannot join"):
        a.concat(b)
    both = a.concat(traced_experience(90))
    assert len(both.clips) == 2 and both.num_frames == 170
    assert both.all_poses().shape == (170, 52, 2)
    assert Experience("empty").all_poses().shape == (0, 52, 2)
    single = Experience.from_arrays("cat", a.clips[0].audio, a.clips[0].poses)
    assert single.speaker == "cat" and single.num_frames == 80 and "cat" in repr(single)


def test_concat_windows():
    a = traced_experience(100, text_dim=3).windows()
    b = traced_experience(80, text_dim=3).windows()
    both = concat_windows([a, b])
    assert len(both) == len(a) + len(b) and both.text.shape[0] == len(both)
    no_text = concat_windows([a, traced_experience(80).windows()])
    assert no_text.text is None
