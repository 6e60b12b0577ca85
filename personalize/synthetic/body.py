"""The body: forward kinematics of a 52-joint PATS skeleton and the motion of one speaker.

:func:`skeleton` turns arm angles and finger curls into normalized ``(T, 52, 2)`` poses;
:func:`animate` makes a speaker's gestures to speech events: the rest pose, the planned strokes
(:func:`~personalize.synthetic.gestures.plan_strokes`), syllable beats and idle sway.
"""

from __future__ import annotations

import math

import numpy as np

from personalize.data.poses import FPS, NUM_JOINTS, normalize
from personalize.synthetic.gestures import _STROKE_RISE, StrokePlan, plan_strokes
from personalize.synthetic.speech import SpeechEvents
from personalize.synthetic.styles import HAND_SHAPES, SpeakerStyle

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
