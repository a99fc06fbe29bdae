"""Training and evaluation of the two-stage estimator."""

from posevox.training.config import (
    PRESETS,
    AugmentConfig,
    StageConfig,
    TrainConfig,
    VoxelConfig,
    preset_config,
)
from posevox.training.evaluate import evaluate
from posevox.training.reference import fuse_reference
from posevox.training.train import train

__all__ = [
    "PRESETS",
    "AugmentConfig",
    "StageConfig",
    "TrainConfig",
    "VoxelConfig",
    "evaluate",
    "fuse_reference",
    "preset_config",
    "train",
]
