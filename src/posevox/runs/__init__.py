"""A run folder: its config, weights and stats, shared by training (which writes it) and the
runtime (which loads it)."""

from posevox.runs.config import PRESETS, AugmentConfig, StageConfig, TrainConfig, VoxelConfig
from posevox.runs.folder import (
    DEFAULT_THRESHOLD,
    REFERENCE_FILE,
    RUN_FILES,
    RunFolder,
    build_nets,
    set_aside_run,
)
from posevox.runs.weights import load_weights, save_weights

__all__ = [
    "DEFAULT_THRESHOLD",
    "PRESETS",
    "REFERENCE_FILE",
    "RUN_FILES",
    "AugmentConfig",
    "RunFolder",
    "StageConfig",
    "TrainConfig",
    "VoxelConfig",
    "build_nets",
    "load_weights",
    "save_weights",
    "set_aside_run",
]
