"""The model bundle: generator, discriminator, style encoder, pose modes and statistics.

Saved diffusers-style: ``config.json`` (the pydantic :class:`ModelConfig`), weights in
``model.safetensors`` and normalization statistics in ``stats.safetensors``. Loading goes
config → build → tensors, names missing, unexpected and wrong-shape keys, and never unpickles.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from personalize.data.poses import PoseStats
from personalize.errors import AgentStorageError
from personalize.model.config import ModelConfig
from personalize.model.critics import Discriminator, StyleEncoder
from personalize.model.generator import Generator

WEIGHTS_NAME = "model.safetensors"
STATS_NAME = "stats.safetensors"
CONFIG_NAME = "config.json"


def default_device() -> torch.device:
    """CUDA when present, otherwise the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class GestureModel(nn.Module):
    """Everything a strategy trains or reads: G, D, P and the k-means pose-mode centers."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.generator = Generator(config)
        self.discriminator = Discriminator(config)
        self.style_encoder = StyleEncoder(config)
        feat = 2 * config.pose_dim + 1
        self.register_buffer("mode_centers", torch.zeros(config.num_modes, feat))

    @property
    def num_speakers(self) -> int:
        """Rows of the style table."""
        return self.generator.style.num_embeddings

    def add_speaker(self, init: str | int = "mean") -> int:
        """Add a style row (and a style-encoder class); returns the new row index."""
        row = self.generator.add_speaker(init)
        self.style_encoder.add_speaker()
        self.config = self.generator.config
        return row

    @property
    def device(self) -> torch.device:
        return self.mode_centers.device

    def clone(self) -> GestureModel:
        """A deep copy with its own parameters (for frozen previous generators)."""
        twin = GestureModel(self.config).to(self.device)
        twin.load_state_dict(self.state_dict())
        return twin

    # -- persistence -----------------------------------------------------------------------
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """Contiguous CPU copies of every parameter and buffer, for safetensors."""
        return {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}

    def save_pretrained(self, directory: str | Path, stats: PoseStats | None = None) -> Path:
        """Write ``config.json``, ``model.safetensors`` (and ``stats.safetensors``)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / CONFIG_NAME).write_text(
            json.dumps(self.config.model_dump(mode="json"), indent=2, sort_keys=True)
        )
        save_file(self.state_tensors(), str(directory / WEIGHTS_NAME))
        if stats is not None:
            save_stats(stats, directory / STATS_NAME)
        return directory

    @classmethod
    def from_config_and_tensors(
        cls, config: ModelConfig, tensors: dict[str, torch.Tensor], source: str = "tensors"
    ) -> GestureModel:
        """Build from a config and load ``tensors`` strictly, naming any bad keys."""
        model = cls(config)
        expected = model.state_dict()
        missing = sorted(set(expected) - set(tensors))
        unexpected = sorted(set(tensors) - set(expected))
        wrong = sorted(
            k for k in set(expected) & set(tensors) if expected[k].shape != tensors[k].shape
        )
        if missing or unexpected or wrong:
            parts = []
            if missing:
                parts.append(f"missing {missing[:5]}")
            if unexpected:
                parts.append(f"unexpected {unexpected[:5]}")
            if wrong:
                parts.append(
                    "wrong shape "
                    + ", ".join(
                        f"{k} {tuple(tensors[k].shape)} != {tuple(expected[k].shape)}"
                        for k in wrong[:5]
                    )
                )
            detail = "; ".join(parts)
            raise AgentStorageError(f"weights in {source} do not fit the config: {detail}")
        model.load_state_dict(tensors)
        return model.eval()

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, device: str | torch.device | None = None
    ) -> tuple[GestureModel, PoseStats | None]:
        """Load a model saved with :meth:`save_pretrained`; returns it in eval mode."""
        directory = Path(directory)
        config = load_config(directory / CONFIG_NAME)
        weights = directory / WEIGHTS_NAME
        if not weights.is_file():
            raise AgentStorageError(f"{weights} is missing")
        try:
            tensors = load_file(str(weights))
        except Exception as err:  # noqa: BLE001 - safetensors raises several types
            raise AgentStorageError(f"{weights} is corrupt: {err}") from None
        model = cls.from_config_and_tensors(config, tensors, str(weights))
        stats_path = directory / STATS_NAME
        stats = load_stats(stats_path) if stats_path.is_file() else None
        return model.to(device or default_device()), stats


def load_config(path: Path) -> ModelConfig:
    """Read and validate a ``config.json``."""
    if not path.is_file():
        raise AgentStorageError(f"{path} is missing")
    try:
        return ModelConfig.model_validate_json(path.read_text())
    except ValueError as err:
        raise AgentStorageError(f"{path} is not a valid model config: {err}") from None


def save_stats(stats: PoseStats, path: Path) -> None:
    """Pose statistics as safetensors."""
    save_file(
        {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in stats.to_tensors().items()},
        str(path),
    )


def load_stats(path: Path) -> PoseStats:
    """Read pose statistics written by :func:`save_stats`."""
    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001
        raise AgentStorageError(f"{path} is corrupt: {err}") from None
    return PoseStats.from_tensors({k: v.numpy() for k, v in tensors.items()})
