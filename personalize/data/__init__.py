"""The data layer: audio features, poses, experiences and the on-disk formats (SPEC 2)."""

from personalize.data.audio import AUDIO_FPS, audio_features, load_waveform
from personalize.data.experience import (
    AUDIO_WINDOW,
    HOP,
    WINDOW,
    Clip,
    Experience,
    Windows,
    concat_windows,
)
from personalize.data.layout import data_layout, find_split, is_pats_root, load_speaker_data
from personalize.data.openpose import load_openpose
from personalize.data.pats import list_pats_intervals, list_pats_speakers, load_pats
from personalize.data.poses import FPS, JOINT_NAMES, PARENTS, PoseStats, save_poses_file
from personalize.data.speaker_dir import list_speakers, load_poses_file, load_speaker_dir

__all__ = [
    "AUDIO_FPS",
    "AUDIO_WINDOW",
    "FPS",
    "HOP",
    "JOINT_NAMES",
    "PARENTS",
    "WINDOW",
    "Clip",
    "Experience",
    "PoseStats",
    "Windows",
    "audio_features",
    "concat_windows",
    "data_layout",
    "find_split",
    "is_pats_root",
    "list_pats_intervals",
    "list_pats_speakers",
    "list_speakers",
    "load_openpose",
    "load_pats",
    "load_poses_file",
    "load_speaker_data",
    "load_speaker_dir",
    "load_waveform",
    "save_poses_file",
]
