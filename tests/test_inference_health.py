"""Generation never returns non-finite poses: a diverged model raises instead (issue 15)."""

import numpy as np
import pytest
import torch

from personalize.data.poses import PoseStats
from personalize.errors import DivergenceError
from personalize.inference import generate_sequence
from personalize.model import GestureModel, preset_config


def _model_and_stats():
    torch.manual_seed(0)
    model = GestureModel(preset_config("cpu"))
    rng = np.random.default_rng(0)
    stats = PoseStats.fit(rng.normal(scale=30, size=(50, 52, 2)).astype(np.float32))
    return model, stats


def test_finite_model_generates_finite_poses():
    model, stats = _model_and_stats()
    poses = generate_sequence(model, stats, np.zeros((300, 64), np.float32), 0)
    assert poses.shape == (45, 52, 2) and np.isfinite(poses).all()


def test_diverged_weights_raise_instead_of_returning_nan():
    model, stats = _model_and_stats()
    with torch.no_grad():
        next(model.generator.parameters()).fill_(float("nan"))
    with pytest.raises(DivergenceError, match="diverged"):
        generate_sequence(model, stats, np.zeros((300, 64), np.float32), 0)
