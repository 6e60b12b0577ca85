"""The quality report of one extraction: how much of the person the detector actually saw."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class VideoQuality(BaseModel):
    """What was seen of the speaker in one video, for the user to judge the extraction by.

    Counts are of analysed frames (every ``stride``-th decoded frame, at ``analysis_fps``);
    confidences are of the output pose frames at 15 fps. Printed by ``personalize extract`` and
    stored with the speaker's registry entry.
    """

    model_config = ConfigDict(extra="forbid")

    video: str
    """The video file."""
    width: int
    height: int
    video_fps: float
    """The video stream's frame rate."""
    analysis_fps: float
    """Rate of the frames run through the landmark model (video_fps / stride)."""
    analysed_frames: int
    pose_frames: int
    """Output pose frames at 15 fps."""
    start_s: float
    """Video time of the first output frame (after trimming the stretch before the person)."""
    end_s: float
    """Video time just after the last output frame."""
    frames_with_body: int
    """Analysed frames in which the kept person's body was detected."""
    frames_with_left_hand: int
    frames_with_right_hand: int
    filled_body_frames: int
    """Frames inside the kept span where the body was missing and interpolated."""
    longest_gap_frames: int
    """Longest run of analysed frames without the body inside the kept span."""
    longest_gap_s: float
    hand_from_body_frames_left: int
    """Analysed frames whose left hand was laid out from the pose model's coarse hand points
    (the hand model missed it for longer than a short gap): wrist and direction, no fingers."""
    hand_from_body_frames_right: int
    mean_confidence: float
    """Mean per-joint confidence over the output frames and all 52 joints."""
    mean_body_confidence: float
    """The same over the 10 body joints (neck, arms, nose, eyes)."""
    people_tracks: int
    """Person tracks the detector's detections formed (1 when only one person was followed)."""
    other_detections: int
    """Detections that belonged to someone other than the kept person (dropped as gaps)."""

    def summary(self) -> str:
        """A few human-readable lines (what the CLI prints)."""

        def pct(n: int) -> str:
            return f"{100 * n / max(self.analysed_frames, 1):.0f}%"

        lines = [
            f"{self.video}: {self.pose_frames} pose frames at 15 fps "
            f"({self.end_s - self.start_s:.1f} s, from {self.start_s:.2f} s); "
            f"{self.analysed_frames} frames analysed at {self.analysis_fps:.1f} fps",
            f"  body in {self.frames_with_body} frames ({pct(self.frames_with_body)}), left hand "
            f"in {self.frames_with_left_hand} ({pct(self.frames_with_left_hand)}), right hand in "
            f"{self.frames_with_right_hand} ({pct(self.frames_with_right_hand)})",
            f"  longest gap {self.longest_gap_frames} frames ({self.longest_gap_s:.2f} s), "
            f"{self.filled_body_frames} filled; mean confidence {self.mean_confidence:.2f} "
            f"(body {self.mean_body_confidence:.2f})",
        ]
        if self.hand_from_body_frames_left or self.hand_from_body_frames_right:
            lines.append(
                f"  hands laid out from the body model (no finger motion) in "
                f"{self.hand_from_body_frames_left} left / {self.hand_from_body_frames_right} "
                "right frames"
            )
        if self.people_tracks > 1:
            lines.append(
                f"  {self.people_tracks} person tracks seen; kept the most central, largest one "
                f"({self.other_detections} detections of others dropped)"
            )
        return "\n".join(lines)
