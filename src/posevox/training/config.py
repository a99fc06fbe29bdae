"""The named training presets (plain objects) over the run config of :mod:`posevox.runs.config`.

:func:`preset_config` returns the ``paper`` or the ``fast`` config. The config classes live in
:mod:`posevox.runs.config` (the runtime loads them too); they are re-exported here.
"""

from __future__ import annotations

from dataclasses import replace

from posevox.errors import ConfigError
from posevox.runs.config import (
    PRESETS,
    AugmentConfig,
    LevelConfig,
    NegativesConfig,
    StageConfig,
    TrainConfig,
    VoxelConfig,
)

__all__ = [
    "PRESETS",
    "AugmentConfig",
    "LevelConfig",
    "NegativesConfig",
    "StageConfig",
    "TrainConfig",
    "VoxelConfig",
    "preset_config",
]


# What a real camera does to an object that the lab's scan does not (issue 16, measured on real
# YCB-Video frames by bench/real_frames.py, docs/sim-to-real.md): the object sits a few mm
# lower or higher against the fitted table and leans a degree or two, its size differs from its
# scan by a few per cent, and things in front hide part of it. These are the `robust` recipe's
# augmentations, the one that measured best on the real frames (5 of 9 views within 1 cm and
# 10 deg against 3 of 9, every body centre within 1 cm); it costs on the lab's own test splits
# (docs/sim-to-real.md has both). Changing the colours' saturation and gain as well (the
# `colour` recipe) measured worse on the real frames and on the lab, and is left out.
REAL_AUGMENT = AugmentConfig(object_scale=0.05, object_lift_m=0.012, object_tilt_deg=3.0,
                             occluder_prob=0.3)


# The object raised or lowered by up to 3 mm against the bench in every training sample: a
# real object stands a millimetre or two off its scan's frame (a foot, a warped base, a mat,
# the bench's fit), and the physics cell rests its objects 0.6 mm above the lab's. Without it
# the YCB pitcher's run, right on all its test samples, flipped 5 of 60 placements raised
# 3 mm, 3 of them above its threshold; with it none, and its cell error fell from 0.179 to
# 0.116 cm (bench/cell_vs_lab.py, docs/grasping.md).
FAST_AUGMENT = AugmentConfig(object_lift_m=0.003)


def preset_config(name: str, *, seed: int = 0, epochs: int | None = None) -> TrainConfig:
    """The named preset ("fast", "paper" or "real"); ``epochs`` overrides both stages' epochs.

    ``real`` is ``fast`` with the augmentations :data:`REAL_AUGMENT`, for a run meant for a
    real camera (trained on the lab at that camera's calibration).
    """
    if name == "paper":
        stage = StageConfig(
            net="paper",
            width=1.0,
            epochs=100,
            batch_size=50,
            lr=1e-5,
            betas=(0.9, 0.999),
            eps=1e-8,
            weight_decay=0.0,
            schedule="constant",
        )
        cfg = TrainConfig(
            preset="paper",
            seed=seed,
            voxel=VoxelConfig(
                crop_box_m=(0.30, 0.30, 0.40), crop_shape_xyz=(60, 60, 80), count_mode="occupancy"
            ),
            stage1=stage,
            stage2=stage,
            # The paper names no augmentation; stage-2 crops still need the stage-1 jitter.
            augment=AugmentConfig(
                colour_gain=0.0,
                colour_offset=0.0,
                dropout_max=0.0,
                xyz_noise_m=0.0,
                shift_m=0.0,
                rotate_stage1=False,
                rotate_stage2=False,
            ),
            # the paper's workspace trusts the base frame as calibrated
            level=LevelConfig(enabled=False),
            refine_passes=0,
        )
    elif name in ("fast", "real"):
        cfg = TrainConfig(
            preset=name,
            seed=seed,
            voxel=VoxelConfig(crop_box_m=None, crop_shape_xyz=(60, 60, 40), count_mode="log_count"),
            stage1=StageConfig(net="fast", width=16, epochs=12, batch_size=32, lr=2e-3),
            stage2=StageConfig(net="fast", width=16, epochs=25, batch_size=32, lr=2e-3),
            augment=REAL_AUGMENT if name == "real" else FAST_AUGMENT,
            level=LevelConfig(),
            refine_passes=2,
        )
    else:
        raise ConfigError(f"preset must be one of {PRESETS}, got {name!r}")
    if epochs is not None:
        if epochs < 1:
            raise ConfigError(f"epochs must be >= 1, got {epochs}")
        cfg = replace(
            cfg,
            stage1=replace(cfg.stage1, epochs=epochs),
            stage2=replace(cfg.stage2, epochs=epochs),
        )
    return cfg
