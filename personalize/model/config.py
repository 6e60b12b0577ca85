"""Model configuration and size presets (SPEC 3).

The config is the constructor: every architectural choice of :class:`GestureModel` is a field
here, it is saved as JSON next to the weights, and loading rebuilds the model from it alone.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from personalize.data.experience import AUDIO_WINDOW, WINDOW
from personalize.data.poses import MODEL_DIM
from personalize.errors import ConfigError

CONFIG_VERSION = 1

MAX_WIDTH = 1024
"""Largest channel count or feature size a config may ask for (the paper preset uses 256).

Configs are read from agent manifests on disk, so every size is bounded before a model is
built: a corrupt or hostile manifest is refused instead of allocating hundreds of gigabytes."""

MAX_SPEAKERS = 10_000
"""Most rows a style table may have."""

Width = Annotated[int, Field(ge=1, le=MAX_WIDTH)]


class ModelConfig(BaseModel):
    """Architecture of the crossmodal generator, its discriminator and its style encoder.

    Attributes mirror the published Mix-StAGE-style model; the ``cpu`` preset shrinks the
    widths so that training and adaptation are practical on two CPU cores.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    format_version: int = CONFIG_VERSION
    preset: str = "custom"
    pose_dim: int = Field(MODEL_DIM, ge=1, le=MAX_WIDTH)
    window: int = Field(WINDOW, ge=2, le=MAX_WIDTH)
    audio_window: int = Field(AUDIO_WINDOW, ge=2, le=16 * MAX_WIDTH)
    n_mels: int = Field(64, ge=1, le=MAX_WIDTH)
    audio_channels: list[Width] = Field(
        default_factory=lambda: [16, 32, 64], min_length=1, max_length=8
    )
    """Channels of the 2D audio-encoder blocks; each block halves time and mel axes."""
    hidden: Width = 64
    """Channels of the U-Net and of the encoder output."""
    unet_levels: int = Field(3, ge=1, le=10)
    """Down/up levels of the 1D U-Net; the window must be divisible by 2**levels."""
    style_dim: int = Field(8, ge=1, le=MAX_WIDTH)
    num_speakers: int = Field(1, ge=1, le=MAX_SPEAKERS)
    """Rows of the style-embedding table (grows as speakers are added)."""
    num_modes: int = Field(8, ge=1, le=256)
    """M: pose modes of the cluster classifier and sub-generators of the decoder."""
    mixture: Literal["soft", "hard"] = "soft"
    """How generation mixes the M sub-generators per frame: H's softmax (``soft``, the
    default of configs saved before issue 11) or H's most likely mode alone (``hard``,
    Mix-StAGE's inference and the presets' choice: a soft mixture of specialized
    sub-generators averages their poses into a mean pose)."""
    mixture_smoothing: int = Field(1, ge=1, le=63)
    """Frames over which a ``hard`` mixture's one-hot weights are averaged (1: none; the
    presets use 5, a third of a second), so that mode switches cross-fade."""
    decoder_channels: Width = 16
    """Channels per sub-generator in each grouped decoder block."""
    decoder_blocks: int = Field(4, ge=1, le=32)
    text_dim: int = Field(0, ge=0, le=MAX_WIDTH)
    """Size of optional frame-aligned text features (0: audio only)."""
    noise_dim: int = Field(16, ge=0, le=MAX_WIDTH)
    """Size of the per-window noise input (MineGAN mines it)."""
    disc_channels: list[Width] = Field(
        default_factory=lambda: [64, 128], min_length=1, max_length=8
    )
    style_encoder_channels: Width = 64
    kind: Literal["gesture-gan"] = "gesture-gan"

    @field_validator("unet_levels")
    @classmethod
    def _levels_fit_window(cls, v: int, info) -> int:
        window = info.data.get("window", WINDOW)
        if v < 1 or window % (2**v):
            raise ValueError(f"unet_levels={v}: window {window} must be divisible by 2**levels")
        return v

    def with_speakers(self, num_speakers: int) -> ModelConfig:
        """The same architecture with a style table of ``num_speakers`` rows."""
        return self.model_copy(update={"num_speakers": num_speakers})


PRESETS: dict[str, dict] = {
    # Small enough that pretraining takes minutes and adaptation seconds on 2 CPU cores.
    "cpu": dict(
        audio_channels=[16, 32, 64],
        hidden=96,
        unet_levels=3,
        style_dim=8,
        num_modes=8,
        decoder_channels=16,
        mixture="hard",
        mixture_smoothing=5,
        noise_dim=16,
        disc_channels=[64, 128],
        style_encoder_channels=64,
    ),
    # The published sizes: 256 channels, a 5-level U-Net, 10-d style, M = 8.
    "paper": dict(
        audio_channels=[64, 128, 256, 256],
        hidden=256,
        unet_levels=5,
        style_dim=10,
        num_modes=8,
        decoder_channels=64,
        mixture="hard",
        mixture_smoothing=5,
        noise_dim=100,
        disc_channels=[256, 256],
        style_encoder_channels=256,
    ),
}


def preset_config(name: str, **overrides) -> ModelConfig:
    """The :class:`ModelConfig` of a named preset (``cpu`` or ``paper``), with overrides.

    Raises:
        ConfigError: for an unknown preset name or an invalid override.
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    try:
        return ModelConfig(preset=name, **{**PRESETS[name], **overrides})
    except ValueError as err:
        raise ConfigError(f"invalid model config for preset {name!r}: {err}") from None
