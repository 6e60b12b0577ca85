"""The Mix-StAGE-style crossmodal GAN used as source model (SPEC 3)."""

from personalize.model.config import PRESETS, ModelConfig, preset_config
from personalize.model.critics import Discriminator, StyleEncoder, velocities
from personalize.model.generator import Context, Generator
from personalize.model.gesture_model import GestureModel, default_device
from personalize.model.modes import align_modes, assign_modes, fit_modes, mode_features

__all__ = [
    "PRESETS",
    "Context",
    "Discriminator",
    "GestureModel",
    "Generator",
    "ModelConfig",
    "StyleEncoder",
    "align_modes",
    "assign_modes",
    "default_device",
    "fit_modes",
    "mode_features",
    "preset_config",
    "velocities",
]
