"""The config of a run (frozen dataclasses, saved as ``RUN/config.json`` beside the weights).

Both training (which writes a run) and the runtime (which loads one) read these; the named presets
that fill them are in :mod:`posevox.training.config`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from posevox.errors import ConfigError
from posevox.voxels import COUNT_MODES
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = [
    "PRESETS",
    "TRAINABLE",
    "AugmentConfig",
    "FewShotConfig",
    "StageConfig",
    "TrainConfig",
    "VoxelConfig",
]

PRESETS = ("fast", "paper")
TRAINABLE = ("all", "norm_head", "head")


@dataclass(frozen=True)
class VoxelConfig:
    """The two voxel grids.

    Attributes:
        workspace_shape_xyz: stage-1 cells along x, y, z over the workspace (paper: 100, 50, 40).
        crop_box_m: the stage-2 box (x, y, z metres) centred on the stage-1 estimate; None means
            sized from the object at training time (then written here in the saved config).
        crop_shape_xyz: stage-2 cells along x, y, z (paper: 60, 60, 80), fixed whatever the box.
        count_mode: channel 0 of every cell, "occupancy", "log_count" or "rel_count" (see
            posevox.voxels.COUNT_MODES).
    """

    workspace_shape_xyz: tuple[int, int, int] = (100, 50, 40)
    crop_box_m: tuple[float, float, float] | None = (0.30, 0.30, 0.40)
    crop_shape_xyz: tuple[int, int, int] = (60, 60, 80)
    count_mode: str = "occupancy"

    def __post_init__(self) -> None:
        if self.count_mode not in COUNT_MODES:
            raise ConfigError(
                f"voxel: count_mode must be one of {COUNT_MODES}, got {self.count_mode!r}"
            )
        for name in ("workspace_shape_xyz", "crop_shape_xyz"):
            v = getattr(self, name)
            if len(v) != 3 or not all(isinstance(n, int) and n > 0 for n in v):
                raise ConfigError(f"voxel: {name} must be three positive integers, got {v}")
        if self.crop_box_m is not None and (
            len(self.crop_box_m) != 3 or not all(s > 0 for s in self.crop_box_m)
        ):
            raise ConfigError(
                f"voxel: crop_box_m must be three positive sizes or null, got {self.crop_box_m}"
            )


@dataclass(frozen=True)
class StageConfig:
    """One stage's network and optimiser.

    Attributes:
        net: "paper" or "fast" (see posevox.nets).
        width: channel width (fast: base channels; paper: AlexNet channel scale).
        epochs: training epochs.
        batch_size: samples per step (per process under torchrun).
        lr, betas, eps, weight_decay: Adam (the paper: 1e-5, (0.9, 0.999), 1e-8, 0).
        schedule: "constant" (the paper) or "cosine" (decay to 0 over the epochs).
    """

    net: str = "fast"
    width: float = 16
    epochs: int = 30
    batch_size: int = 32
    lr: float = 2e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    schedule: str = "cosine"

    def __post_init__(self) -> None:
        if self.net not in ("paper", "fast"):
            raise ConfigError(f"stage: net must be 'paper' or 'fast', got {self.net!r}")
        for name in ("epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"stage: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "eps", "width"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"stage: {name} must be positive, got {getattr(self, name)}")
        if not self.weight_decay >= 0:
            raise ConfigError(f"stage: weight_decay must be >= 0, got {self.weight_decay}")
        if self.schedule not in ("constant", "cosine"):
            raise ConfigError(
                f"stage: schedule must be 'constant' or 'cosine', got {self.schedule!r}"
            )


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentations (none at validation and test).

    Attributes:
        colour_gain: per-sample, per-channel colour gain drawn from 1 +- this (other cameras and
            lighting white-balance differently).
        colour_offset: per-sample brightness offset drawn from +- this.
        dropout_max: each sample drops a random share in [0, dropout_max] of its points (sparser
            sensors, farther cameras, markers' voids).
        xyz_noise_m: Gaussian noise on every coordinate (depth noise of other sensors).
        shift_m: stage 1 only: the whole cloud shifted by up to +- this in x and y, label shifted
            too, the object kept inside the workspace (few samples cover the bench unevenly).
        rotate_stage1: stage 1 only: rotate the scene about the object's vertical axis (x, y
            unchanged), so that position is learnt whatever the yaw.
        rotate_stage2: stage 2 only: rotate the scene about the object's vertical axis by a
            uniform angle, yaw label rotated accordingly (72 sectors from 600 samples leave about
            8 samples per sector; this shows every sector every epoch).
        jitter_scale: stage 2 crop centres are the true position plus Gaussian noise of
            jitter_scale x stage 1's validation RMS error per axis ...
        jitter_min_m, jitter_max_m: ... clipped to [jitter_min_m, jitter_max_m].
    """

    colour_gain: float = 0.15
    colour_offset: float = 0.08
    dropout_max: float = 0.4
    xyz_noise_m: float = 0.002
    shift_m: float = 0.25
    rotate_stage1: bool = True
    rotate_stage2: bool = True
    jitter_scale: float = 1.5
    jitter_min_m: float = 0.005
    jitter_max_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("colour_gain", "colour_offset", "xyz_noise_m", "shift_m", "jitter_scale"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"augment: {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_max < 1.0:
            raise ConfigError(f"augment: dropout_max must be in [0, 1), got {self.dropout_max}")
        if not (0 <= self.jitter_min_m <= self.jitter_max_m):
            raise ConfigError(
                f"augment: jitter_min_m must be in [0, jitter_max_m], got {self.jitter_min_m} "
                f"and jitter_max_m {self.jitter_max_m}"
            )


@dataclass(frozen=True)
class FewShotConfig:
    """How a run learns from few labels: dataset weights and a parent run to start from (see
    :mod:`posevox.training.fewshot`, where the choices are measured).

    Attributes:
        weights: each dataset's sampling weight, in the order the datasets were given: dataset d
            makes ``weights[d] / sum(weights)`` of every epoch's draws. None: every sample once
            per epoch (the datasets concatenated), as an ordinary run.
        parent_run: the run folder whose weights training starts from (fine-tuning), or None.
        trainable: what is trained: "all" layers, "norm_head" (BatchNorm scales and offsets and
            the output heads; convolutions and linear layers frozen) or "head" (the output heads
            only). BatchNorm statistics follow the training batches in every mode.
        stages: the stages trained; an untrained stage keeps the parent's weights.
        epoch_draws: every epoch draws at least this many samples (with ``weights``, or a tiny
            dataset: ten labels make no epoch worth validating).
        keep: "best" (the epoch best on validation) or "last" (the schedule's end: a validation
            split of a few real labels selects noise).
    """

    weights: tuple[float, ...] | None = None
    parent_run: str | None = None
    trainable: str = "all"
    stages: tuple[int, ...] = (1, 2)
    epoch_draws: int = 0
    keep: str = "best"

    def __post_init__(self) -> None:
        if self.weights is not None and (
            not self.weights or any(not (w >= 0) for w in self.weights) or sum(self.weights) <= 0
        ):
            raise ConfigError(f"fewshot: weights must be >= 0 with a positive sum: {self.weights}")
        if self.trainable not in TRAINABLE:
            raise ConfigError(f"fewshot: trainable must be one of {TRAINABLE}: {self.trainable!r}")
        if not self.stages or not set(self.stages) <= {1, 2}:
            raise ConfigError(f"fewshot: stages must be 1, 2 or both, got {self.stages}")
        if self.epoch_draws < 0 or self.keep not in ("best", "last"):
            raise ConfigError(f"fewshot: epoch_draws >= 0 and keep 'best' or 'last': {self}")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved as RUN/config.json).

    Attributes:
        preset: the preset this config came from.
        seed: the seed of every random draw (same seed, same data -> same weights on CPU).
        workspace: the base-frame box of stage 1 (taken from the dataset where it has one).
        voxel, stage1, stage2, augment: see the classes.
        refine_passes: stage-2 passes at run time; each re-crops at the refined position (fast).
        num_threads: torch CPU threads. One by default: on a shared 2-core machine two threads
            ran a stage-1 step 4x slower than one while another process held a core (OpenMP
            threads spin-wait for the busy core; 1.28 s against 0.32 s measured), and one thread
            leaves the second core to the data pipeline or to other work.
        min_points: fewer points in the workspace than this -> confidence 0.
        fewshot: dataset weights and fine-tuning from a parent run; None for an ordinary run.
    """

    preset: str = "fast"
    seed: int = 0
    workspace: Workspace = field(default_factory=lambda: DEFAULT_WORKSPACE)
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    stage1: StageConfig = field(default_factory=StageConfig)
    stage2: StageConfig = field(default_factory=StageConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    refine_passes: int = 1
    num_threads: int = 1
    min_points: int = 20
    fewshot: FewShotConfig | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(f"train: preset must be one of {PRESETS}, got {self.preset!r}")
        for name, low in (("seed", 0), ("refine_passes", 0), ("num_threads", 1),
                          ("min_points", 1)):
            if getattr(self, name) < low:
                raise ConfigError(f"train: {name} must be >= {low}, got {getattr(self, name)}")
