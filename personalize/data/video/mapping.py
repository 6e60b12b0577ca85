"""MediaPipe Holistic landmarks → the 52 PATS joints, in pixels, with a confidence per joint.

MediaPipe's pose model has 33 landmarks (BlazePose order: 0 nose, 2/5 left/right eye,
11/12 left/right shoulder, 13/14 elbows, 15/16 wrists, 17-22 the pinky, index and thumb points
of each hand, 23/24 hips, ...); its hand model has 21 landmarks in the same order OpenPose's hand
model uses (wrist, then thumb, index, middle, ring and little finger, base to tip). Left and
right are the person's own, as in OpenPose.

The mapping goes through OpenPose's BODY_25 numbering (:data:`MEDIAPIPE_TO_BODY25`), so that the
PATS tables of :mod:`personalize.data.openpose` are the single place that says which body point
is which PATS joint. BODY_25's neck (1) is not a MediaPipe landmark: it is the midpoint of the
shoulders, with the smaller of their two visibilities as its confidence.
"""

from __future__ import annotations

import numpy as np

from personalize.data.openpose import BODY_MAPS, LEFT_HAND_JOINTS, RIGHT_HAND_JOINTS
from personalize.data.poses import NUM_JOINTS

POSE_LANDMARKS = 33
HAND_LANDMARKS = 21

MP_NOSE, MP_LEFT_EYE, MP_RIGHT_EYE = 0, 2, 5
MP_LEFT_SHOULDER, MP_RIGHT_SHOULDER = 11, 12
MP_LEFT_WRIST, MP_RIGHT_WRIST = 15, 16
MP_LEFT_PINKY, MP_RIGHT_PINKY = 17, 18
MP_LEFT_INDEX, MP_RIGHT_INDEX = 19, 20
MP_LEFT_THUMB, MP_RIGHT_THUMB = 21, 22
MP_LEFT_HIP, MP_RIGHT_HIP = 23, 24

MEDIAPIPE_TO_BODY25: dict[int, int] = {
    0: 0,  # nose
    12: 2, 14: 3, 16: 4,  # right shoulder, elbow, wrist
    11: 5, 13: 6, 15: 7,  # left shoulder, elbow, wrist
    24: 9, 26: 10, 28: 11,  # right hip, knee, ankle
    23: 12, 25: 13, 27: 14,  # left hip, knee, ankle
    5: 15, 2: 16,  # right eye, left eye
    8: 17, 7: 18,  # right ear, left ear
    31: 19, 29: 21,  # left foot index (big toe), left heel
    32: 22, 30: 24,  # right foot index (big toe), right heel
}  # fmt: skip
"""MediaPipe pose landmark → OpenPose BODY_25 keypoint (neck 1 and mid-hip 8 are derived)."""

BODY25_NECK, BODY25_MIDHIP = 1, 8

PATS_FROM_MEDIAPIPE: dict[int, int] = {
    joint: next(mp for mp, b in MEDIAPIPE_TO_BODY25.items() if b == body)
    for joint, body in BODY_MAPS[25].items()
    if body != BODY25_NECK
}
"""PATS body joint → MediaPipe pose landmark (the neck, PATS joint 0, is derived)."""


def body25_from_mediapipe(xy: np.ndarray, visibility: np.ndarray) -> np.ndarray:
    """``(33, 2)`` MediaPipe pose landmarks → ``(25, 3)`` BODY_25 ``x, y, confidence``.

    Keypoints MediaPipe has no landmark for (the small toes) are ``0, 0, 0``, as OpenPose writes
    an undetected point. The neck and mid-hip are the midpoints of the shoulders and hips.
    """
    out = np.zeros((25, 3))
    for mp, body in MEDIAPIPE_TO_BODY25.items():
        out[body] = [xy[mp, 0], xy[mp, 1], visibility[mp]]
    for body, (a, b) in ((BODY25_NECK, (MP_LEFT_SHOULDER, MP_RIGHT_SHOULDER)),
                         (BODY25_MIDHIP, (MP_LEFT_HIP, MP_RIGHT_HIP))):  # fmt: skip
        out[body, :2] = (xy[a] + xy[b]) / 2
        out[body, 2] = min(visibility[a], visibility[b])
    return out


def coarse_hand(wrist: np.ndarray, pinky: np.ndarray, index: np.ndarray, thumb: np.ndarray):
    """A 21-point hand in OpenPose order from the pose model's four coarse hand points.

    Used where the hand model found no hand for longer than a short gap: the fingers are laid
    out flat, pointing from the wrist through the knuckle line the pose model sees (index and
    pinky points; middle and ring in between), the thumb through the thumb point. The result
    follows the wrist and the hand's direction but has no finger motion; its joints carry
    confidence 0.

    Args:
        wrist, pinky, index, thumb: ``(..., 2)`` pixel positions.

    Returns:
        ``(..., 21, 2)`` hand points.
    """
    wrist, pinky, index, thumb = (np.asarray(p, dtype=np.float64) for p in (wrist, pinky, index,
                                                                           thumb))  # fmt: skip
    knuckles = [index + (pinky - index) * f for f in (0.0, 1 / 3, 2 / 3, 1.0)]
    points = [wrist]
    for k in (0.4, 0.65, 0.85, 1.0):  # thumb: base (CMC) to tip
        points.append(wrist + (thumb - wrist) * k)
    for knuckle in knuckles:  # index, middle, ring, little: knuckle to tip
        for k in (1.0, 1.35, 1.6, 1.8):
            points.append(wrist + (knuckle - wrist) * k)
    return np.stack(points, axis=-2)


def pats_from_mediapipe(
    pose_xy: np.ndarray,
    pose_visibility: np.ndarray,
    left_hand: np.ndarray,
    right_hand: np.ndarray,
    left_conf: np.ndarray | None = None,
    right_conf: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Map MediaPipe landmarks of T frames onto the 52 PATS joints.

    Args:
        pose_xy: ``(T, 33, 2)`` pose landmarks in pixels.
        pose_visibility: ``(T, 33)`` MediaPipe visibility of each landmark, in ``[0, 1]``.
        left_hand, right_hand: ``(T, 21, 2)`` hand landmarks in pixels (already gap-filled).
        left_conf, right_conf: ``(T,)`` confidence of each frame's hand (1 where the hand model
            found it, 0 where it was filled); 1 everywhere when omitted.

    Returns:
        ``(T, 52, 2)`` absolute PATS keypoints in pixels and ``(T, 52)`` confidences.
    """
    xy = np.asarray(pose_xy, dtype=np.float64)
    vis = np.clip(np.asarray(pose_visibility, dtype=np.float64), 0.0, 1.0)
    n = len(xy)
    joints = np.zeros((n, NUM_JOINTS, 2))
    conf = np.zeros((n, NUM_JOINTS))
    joints[:, 0] = (xy[:, MP_LEFT_SHOULDER] + xy[:, MP_RIGHT_SHOULDER]) / 2
    conf[:, 0] = np.minimum(vis[:, MP_LEFT_SHOULDER], vis[:, MP_RIGHT_SHOULDER])
    for joint, mp in PATS_FROM_MEDIAPIPE.items():
        joints[:, joint], conf[:, joint] = xy[:, mp], vis[:, mp]
    for hand, hand_conf, idx in ((left_hand, left_conf, LEFT_HAND_JOINTS),
                                 (right_hand, right_conf, RIGHT_HAND_JOINTS)):  # fmt: skip
        joints[:, list(idx)] = hand
        conf[:, list(idx)] = 1.0 if hand_conf is None else np.asarray(hand_conf)[:, None]
    return joints, conf


def assign_hands(
    left: np.ndarray | None, right: np.ndarray | None, pose_xy: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Put each detected hand on the side whose pose wrist it is nearest to.

    Holistic labels hands by the pose wrist it cropped them around, so this almost never
    changes anything; it guards against a hand found at the other wrist (arms crossed, a hand
    of someone else) being drawn at the wrong arm. With two hands nearer the same wrist the
    labels are kept.

    Args:
        left, right: ``(21, 2)`` hand landmarks in pixels, or None where not found.
        pose_xy: ``(33, 2)`` pose landmarks in pixels.
    """
    wrists = {"left": pose_xy[MP_LEFT_WRIST], "right": pose_xy[MP_RIGHT_WRIST]}

    def side(hand: np.ndarray) -> str:
        d = {s: float(np.linalg.norm(hand[0] - w)) for s, w in wrists.items()}
        return min(d, key=d.get)

    if left is not None and right is not None:
        if side(left) == "right" and side(right) == "left":
            return right, left
        return left, right
    if left is not None and side(left) == "right":
        return None, left
    if right is not None and side(right) == "left":
        return right, None
    return left, right
