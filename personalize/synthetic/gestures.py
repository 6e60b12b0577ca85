"""Grounding: which stroke of a speaker's vocabulary fires on which stressed syllable, and when.

A stressed syllable's acoustic context (:func:`context_bins`) picks a stroke through the
speaker's grounding table; :func:`plan_strokes` applies the speaker's gesture rate and lag and
decides how long each stroke is held. The plan is a pure function of the speech events, so the
gesture choice is learnable from the audio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from personalize.synthetic.speech import SpeechEvents
from personalize.synthetic.styles import SpeakerStyle

_PITCH_TERTILE = 0.4307  # standard-normal tertile boundary
_STROKE_RISE = 0.16  # half-duration of the stroke's rise, s
_STROKE_RETRACT = 0.6  # retraction duration, s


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
