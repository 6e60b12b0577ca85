"""2D body and hand landmarks of video frames with MediaPipe Holistic, offline on the CPU.

``mediapipe==0.10.14`` carries the models Holistic needs inside its wheel (pose detection, the
"full" pose landmark model, hand landmarks and the hand re-crop model), so nothing is downloaded
at run time. Only ``model_complexity=1`` is shipped: the lite (0) and heavy (2) pose models would
be fetched from the internet, which this module never lets happen (it checks the model file is
there before building the graph).

Holistic follows one person from frame to frame and returns at most one person per frame;
:mod:`~personalize.data.video.tracking` links these detections over time and keeps one person.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.video.decode import INSTALL_HINT, VideoDependencyError
from personalize.data.video.mapping import HAND_LANDMARKS, POSE_LANDMARKS

MODEL_COMPLEXITY = 1
"""The pose model shipped in the mediapipe 0.10.14 wheel (``pose_landmark_full.tflite``)."""

_SHIPPED_MODEL = Path("modules") / "pose_landmark" / "pose_landmark_full.tflite"


def require_mediapipe() -> Any:
    """Import MediaPipe (its ``solutions`` API) or explain how to install it."""
    try:
        import mediapipe as mp
        from mediapipe.python.solutions import holistic  # noqa: F401
    except ImportError as err:
        raise VideoDependencyError(
            f"extracting poses from video needs MediaPipe 0.10.14 ({err}); install it with: "
            f"{INSTALL_HINT}"
        ) from None
    except Exception as err:  # noqa: BLE001 - e.g. a protobuf or numpy ABI mismatch
        raise VideoDependencyError(
            f"MediaPipe is installed but does not import ({type(err).__name__}: {err}); "
            f"reinstall the pinned versions with: {INSTALL_HINT}"
        ) from None
    model = Path(mp.__file__).parent / _SHIPPED_MODEL
    if not model.is_file():
        raise VideoDependencyError(
            f"this MediaPipe ({getattr(mp, '__version__', '?')}) does not ship the pose model "
            f"{_SHIPPED_MODEL} and would download it; install the pinned one with: {INSTALL_HINT}"
        )
    return mp


@dataclass
class FrameLandmarks:
    """Landmarks of one frame, in pixels; None where not found.

    Attributes:
        pose: ``(33, 2)`` pose landmarks.
        visibility: ``(33,)`` MediaPipe visibility of each pose landmark.
        left_hand, right_hand: ``(21, 2)`` hand landmarks (the person's own left and right).
    """

    pose: np.ndarray | None = None
    visibility: np.ndarray | None = None
    left_hand: np.ndarray | None = None
    right_hand: np.ndarray | None = None


def _points(landmarks: Any, count: int, width: int, height: int) -> np.ndarray | None:
    if landmarks is None:
        return None
    pts = np.array([(p.x * width, p.y * height) for p in landmarks.landmark], dtype=np.float64)
    return pts if pts.shape == (count, 2) else None


class HolisticLandmarker:
    """MediaPipe Holistic in video mode (tracking between frames); use as a context manager.

    Args:
        min_detection_confidence: the pose detector's threshold for finding a person.
        min_tracking_confidence: below this, Holistic re-detects instead of tracking.
    """

    def __init__(
        self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5
    ) -> None:
        mp = require_mediapipe()
        self._graph = mp.solutions.holistic.Holistic(
            static_image_mode=False,
            model_complexity=MODEL_COMPLEXITY,
            smooth_landmarks=True,
            refine_face_landmarks=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def __call__(self, rgb: np.ndarray) -> FrameLandmarks:
        """Landmarks of one ``(H, W, 3)`` uint8 RGB frame."""
        height, width = rgb.shape[:2]
        result = self._graph.process(np.ascontiguousarray(rgb))
        pose = _points(result.pose_landmarks, POSE_LANDMARKS, width, height)
        if pose is None:
            return FrameLandmarks()
        vis = np.array([p.visibility for p in result.pose_landmarks.landmark], dtype=np.float64)
        return FrameLandmarks(
            pose=pose,
            visibility=vis,
            left_hand=_points(result.left_hand_landmarks, HAND_LANDMARKS, width, height),
            right_hand=_points(result.right_hand_landmarks, HAND_LANDMARKS, width, height),
        )

    def close(self) -> None:
        self._graph.close()

    def __enter__(self) -> HolisticLandmarker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PoseLandmarker(HolisticLandmarker):
    """MediaPipe Pose alone: the body without the hand and face models Holistic also runs.

    Hands then always come from the pose model's coarse hand points (position and direction of
    each hand, no finger motion); for a quick look or a long video on a slow machine.
    """

    def __init__(
        self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5
    ) -> None:
        mp = require_mediapipe()
        self._graph = mp.solutions.pose.Pose(
            static_image_mode=False,
            model_complexity=MODEL_COMPLEXITY,
            smooth_landmarks=True,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
        )

    def __call__(self, rgb: np.ndarray) -> FrameLandmarks:
        height, width = rgb.shape[:2]
        result = self._graph.process(np.ascontiguousarray(rgb))
        pose = _points(result.pose_landmarks, POSE_LANDMARKS, width, height)
        if pose is None:
            return FrameLandmarks()
        vis = np.array([p.visibility for p in result.pose_landmarks.landmark], dtype=np.float64)
        return FrameLandmarks(pose=pose, visibility=vis)


LANDMARKERS = {"holistic": HolisticLandmarker, "pose": PoseLandmarker}
"""``extract_video(landmarker=...)``: body and hands (default), or the body alone."""
