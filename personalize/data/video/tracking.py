"""One person over time, and the gaps in what the detector saw of them.

Pure numpy, no video or MediaPipe: the pieces are tested on hand-made arrays.

- :func:`select_person` links per-frame detections into tracks by position and size and keeps
  the track that is most central, largest and longest;
- :func:`runs` and :func:`fill_gaps` find the stretches where something was not seen and fill
  the short ones by linear interpolation in time, refusing (naming the stretch) where a gap is
  too long to invent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MAX_JUMP = 0.6
"""Largest move of a track between two analysed frames, in units of the person's size."""

MAX_SCALE_CHANGE = 1.6
"""Largest ratio between a track's size and a new detection's size."""


@dataclass(frozen=True)
class Selection:
    """The result of :func:`select_person`.

    Attributes:
        chosen: ``(T,)`` index of the kept detection in each frame, -1 where the kept person
            was not detected.
        tracks: number of person tracks seen.
        other_detections: detections that belonged to other tracks (someone else in view, or
            the detector jumping to someone else).
    """

    chosen: np.ndarray
    tracks: int
    other_detections: int


def select_person(
    detections: Sequence[np.ndarray],
    frame_size: tuple[int, int],
    *,
    max_jump: float = MAX_JUMP,
    max_scale_change: float = MAX_SCALE_CHANGE,
    max_missing: int = 15,
) -> Selection:
    """Link detections into tracks and keep one person: most central, largest, longest.

    A detection joins the track whose last position is nearest, if it moved less than
    ``max_jump`` times the person's size and changed size by less than ``max_scale_change``
    since then (tracks unseen for more than ``max_missing`` frames are closed); otherwise it
    starts a new track. Each track scores the sum over its frames of ``size / height`` times
    ``centrality`` (1 at the centre of the frame, 0 at a corner), so a person who is in view
    longer, larger and nearer the centre wins; the score is not a per-frame choice, so the
    kept person does not flicker between two people.

    Args:
        detections: per frame, a ``(k, 3)`` array of ``center_x, center_y, size`` in pixels
            (``k = 0`` where nobody was detected).
        frame_size: ``(width, height)`` of the frames in pixels.

    Returns:
        the :class:`Selection`.
    """
    width, height = frame_size
    centre = np.array([width / 2, height / 2])
    half_diag = float(np.hypot(width, height)) / 2
    tracks: list[dict] = []  # last center, last size, last frame, score, members
    member_of: list[list[int]] = []
    for t, dets in enumerate(detections):
        dets = np.asarray(dets, dtype=np.float64).reshape(-1, 3)
        labels = [-1] * len(dets)
        taken: set[int] = set()
        open_tracks = [i for i, tr in enumerate(tracks) if t - tr["frame"] <= max_missing]
        pairs = []
        for d, (cx, cy, size) in enumerate(dets):
            for i in open_tracks:
                tr = tracks[i]
                dist = float(np.hypot(cx - tr["center"][0], cy - tr["center"][1]))
                ratio = max(size, tr["size"]) / max(min(size, tr["size"]), 1e-9)
                if dist <= max_jump * max(size, tr["size"]) and ratio <= max_scale_change:
                    pairs.append((dist, d, i))
        for _dist, d, i in sorted(pairs):  # greedy, nearest pairs first
            if labels[d] == -1 and i not in taken:
                labels[d] = i
                taken.add(i)
        for d, (cx, cy, size) in enumerate(dets):
            if labels[d] == -1:
                tracks.append({"score": 0.0, "frame": t, "center": (cx, cy), "size": size})
                labels[d] = len(tracks) - 1
            tr = tracks[labels[d]]
            centrality = 1.0 - min(1.0, float(np.hypot(cx - centre[0], cy - centre[1])) / half_diag)
            tr.update(frame=t, center=(cx, cy), size=size)
            tr["score"] += size / height * centrality
        member_of.append(labels)
    chosen = np.full(len(detections), -1, dtype=np.int64)
    if not tracks:
        return Selection(chosen, 0, 0)
    best = int(np.argmax([tr["score"] for tr in tracks]))
    others = 0
    for t, labels in enumerate(member_of):
        for d, label in enumerate(labels):
            if label == best:
                chosen[t] = d
            else:
                others += 1
    return Selection(chosen, len(tracks), others)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` index ranges where the boolean ``mask`` is True, in order."""
    m = np.asarray(mask, dtype=bool)
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()
    return list(zip(starts, stops, strict=True))


class GapTooLong(Exception):
    """A stretch ``[start, stop)`` of frames with nothing seen is longer than allowed."""

    def __init__(self, start: int, stop: int) -> None:
        super().__init__(start, stop)
        self.start, self.stop = start, stop


def fill_gaps(values: np.ndarray, seen: np.ndarray, max_gap: int) -> np.ndarray:
    """Fill the frames not ``seen`` by linear interpolation between the seen ones around them.

    Args:
        values: ``(T, ...)`` array; what unseen frames hold is ignored.
        seen: ``(T,)`` bool; at least one True.
        max_gap: the longest run of unseen frames that may be filled. Runs at the start or end
            take the nearest seen value, and count against ``max_gap`` the same way.

    Returns:
        a float64 copy of ``values`` with every unseen frame filled.

    Raises:
        GapTooLong: the first run of unseen frames longer than ``max_gap``.
        ValueError: nothing is seen at all.
    """
    seen = np.asarray(seen, dtype=bool)
    if not seen.any():
        raise ValueError("nothing seen")
    for start, stop in runs(~seen):
        if stop - start > max_gap:
            raise GapTooLong(start, stop)
    out = np.array(values, dtype=np.float64)
    if seen.all():
        return out
    t = np.arange(len(seen), dtype=np.float64)
    flat = out.reshape(len(out), -1)
    for k in range(flat.shape[1]):
        flat[~seen, k] = np.interp(t[~seen], t[seen], flat[seen, k])
    return flat.reshape(out.shape)
