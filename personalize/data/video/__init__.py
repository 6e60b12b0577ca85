"""Video in: a speaker's poses and speech from a video file, without OpenPose (issue 12).

``load_video(path) -> Experience`` and its lower-level :func:`extract_video`, which also returns
per-joint confidences, absolute pixel keypoints and a :class:`VideoQuality` report. Needs the
optional ``video`` extra (``pip install "personalize[video]"``: PyAV and MediaPipe 0.10.14,
whose wheel carries its models); both are imported only when a video is read, so importing
this package is cheap and a missing extra is one :class:`VideoDependencyError` saying what to
install.
"""

from personalize.data.video.decode import VideoDependencyError, VideoInfo, probe
from personalize.data.video.pipeline import (
    MAX_GAP_S,
    VideoExtraction,
    extract_video,
    load_video,
    track_person,
)
from personalize.data.video.quality import VideoQuality

__all__ = [
    "MAX_GAP_S",
    "VideoDependencyError",
    "VideoExtraction",
    "VideoInfo",
    "VideoQuality",
    "extract_video",
    "load_video",
    "probe",
    "track_person",
]
