"""The config of a run (frozen dataclasses, saved as ``RUN/config.json`` beside the weights).

Both training (which writes a run) and the runtime (which loads one) read these; the named presets
that fill them are in :mod:`posevox.training.config`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from posevox.errors import ConfigError
from posevox.voxels import COUNT_MODES
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = [
    "POSITIONS",
    "PRESETS",
    "TRAINABLE",
    "AugmentConfig",
    "FewShotConfig",
    "LevelConfig",
    "NegativesConfig",
    "StageConfig",
    "TrainConfig",
    "VoxelConfig",
]

PRESETS = ("fast", "paper", "real")
POSITIONS = ("auto", "origin", "axis")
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
        colour_saturation: per-sample saturation factor drawn from 1 +- this (each point's
            colour moved away from or towards its own grey): real cameras saturate more or less
            than the lab's scan colours (the real YCB-Video mustard's mean blue is a third of
            its lab twin's in scene 0002 and the same in scene 0001, red the same in both;
            issue 16, measured with the re-sampled scan colours). 0 leaves saturation alone.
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
        rotate_stage2_deg: that angle is drawn from +- this (180: any). Rotating the scene about
            the object moves the camera around it: beyond the spread of directions the camera
            sees objects from over the workspace, the crop shows a side the camera cannot see
            at that yaw (docs/few-shot.md measures what a narrower draw does).
        jitter_scale: stage 2 crop centres are the true position plus Gaussian noise of
            jitter_scale x stage 1's validation RMS error per axis ...
        jitter_min_m, jitter_max_m: ... clipped to [jitter_min_m, jitter_max_m].
        plane_dz_m, plane_tilt_deg: the bench plane's error against the base frame: the
            scene (labels with it) moved so that the bench lies at a height drawn from +-
            plane_dz_m and tilted by up to plane_tilt_deg about a horizontal axis of random
            direction through a random point of the workspace's middle half; a real base frame
            is a few millimetres and degrees off (a table-plane fit, a MoCap ground plane, a
            warped board, a camera mount that moved), which the nets otherwise see as the
            object's slice above the floor moving (issue 7: 1 cm moved stage 1 by 8.7 cm).
        plane_prob: share of samples given a plane error (the others keep the calibrated one).
        bench_band_m: the cached points reach this far below z = 0, so that a raised or tilted
            bench enters the workspace as it would in a real frame (0: only the workspace).
        bench_max_points: the bench band below the workspace floor is cached at most this many
            points per sample (every k-th); the points it lifts into the workspace are copied
            k times (jittered 3 mm sideways), so that the bench keeps its density.
        ray_noise_m: depth noise along each point's camera ray, sigma = s x depth^2 (depth in
            m along the optical axis, from the dataset's T_c2b), s drawn per sample in [0, this]:
            the axial noise of structured light and stereo grows with the square of the range
            (Khoshelham and Elberink 2012, Sensors 12), which the Kinect v2 lab does not have.
        ray_quant_m, ray_quant_prob: with probability ray_quant_prob a sample's depth is
            quantised in disparity, depth step ray_quant_m x depth^2 (random phase): the
            staircase of structured-light depth (Kinect v1 / Xtion: about 3 mm at 1 m).
        occluder_prob: share of samples given a synthetic occluder (0: off): a vertical board
            standing between the camera and the object, slid sideways by a random amount, that
            hides the points behind it from the camera and shows its own face (where the
            sample's camera position is known). The lab's scenes have nothing in front of the
            object; real tables do.
        object_scale: the object differs from its scan: its points (those within the object's
            radius of the label, above the bench) scaled about the label by factors drawn from
            1 +- this, horizontally and vertically apart (real products come in sizes a few
            per cent apart: a real cracker box 19.4 cm tall against its 21.3 cm scan; issue 16).
        object_lift_m: those points raised or lowered by up to +- this against the bench (an
            object standing on a cloth or a lip, a depth bias between the object and the table
            behind it; the real YCB-Video objects sit 5-10 mm below their fitted table).
        object_tilt_deg: those points tilted by up to this about a horizontal axis of random
            direction through the label on the bench (a real object leans a degree or two: the
            YCB-Video annotations tilt 1-3 degrees; upright-trained runs moved by centimetres).
        object_prob: share of samples given the object change (scale, lift and tilt).
    """

    colour_gain: float = 0.15
    colour_offset: float = 0.08
    colour_saturation: float = 0.0
    dropout_max: float = 0.4
    xyz_noise_m: float = 0.002
    shift_m: float = 0.25
    rotate_stage1: bool = True
    rotate_stage2: bool = True
    rotate_stage2_deg: float = 180.0
    jitter_scale: float = 1.5
    jitter_min_m: float = 0.005
    jitter_max_m: float = 0.05
    plane_dz_m: float = 0.0
    plane_tilt_deg: float = 0.0
    plane_prob: float = 1.0
    bench_band_m: float = 0.0
    bench_max_points: int = 6000
    ray_noise_m: float = 0.0
    ray_quant_m: float = 0.0
    ray_quant_prob: float = 0.5
    occluder_prob: float = 0.0
    object_scale: float = 0.0
    object_lift_m: float = 0.0
    object_tilt_deg: float = 0.0
    object_prob: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.colour_saturation < 1.0:
            raise ConfigError(f"augment: colour_saturation must be in [0, 1), got "
                              f"{self.colour_saturation}")
        for name in ("colour_gain", "colour_offset", "xyz_noise_m", "shift_m", "jitter_scale",
                     "plane_dz_m", "plane_tilt_deg", "bench_band_m", "ray_noise_m",
                     "ray_quant_m", "object_lift_m", "object_tilt_deg"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"augment: {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_max < 1.0:
            raise ConfigError(f"augment: dropout_max must be in [0, 1), got {self.dropout_max}")
        if not 0.0 <= self.object_scale < 0.5:
            raise ConfigError(f"augment: object_scale must be in [0, 0.5), got "
                              f"{self.object_scale}")
        for name in ("plane_prob", "ray_quant_prob", "occluder_prob", "object_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"augment: {name} must be in [0, 1], got {getattr(self, name)}")
        if not self.plane_tilt_deg < 30.0:
            raise ConfigError(f"augment: plane_tilt_deg must be < 30, got {self.plane_tilt_deg}")
        if not 0.0 <= self.rotate_stage2_deg <= 180.0:
            raise ConfigError(
                f"augment: rotate_stage2_deg must be in [0, 180], got {self.rotate_stage2_deg}"
            )
        if self.bench_max_points < 1:
            raise ConfigError(
                f"augment: bench_max_points must be >= 1, got {self.bench_max_points}"
            )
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
class LevelConfig:
    """Re-levelling of each frame (:mod:`posevox.runtime.level`): the bench plane fitted near
    z = 0 and laid back on it before voxelising, in training (each cached sample) and at run
    time.

    Attributes:
        enabled: fit and correct; False leaves every frame as its ``T_c2b`` puts it.
        band_m: the bench is looked for within this height of z = 0 (base frame): the largest
            height error plus tilt times the footprint's reach that is to be corrected.
        inlier_m: a point within this distance of a plane is one of its inliers (a few sigma
            of the depth noise on the bench).
        max_tilt_deg, max_dz_m: a plane tilted or raised more is not corrected (the
            calibration is wrong by more than re-levelling should hide) and the frame gets no
            pose (:attr:`posevox.runtime.level.LevelCorrection.calibration_off`). 10 degrees:
            a camera mount measured by hand can be 8 degrees off (issue 16). 10 cm (5 before
            issue 29): a ``T_c2b`` turned 6 degrees about the base frame's y axis at its origin
            puts the bench 5.3 cm off under the workspace centre (0.5 m away), 8 degrees 7 cm;
            the fit recovers both to 0.1 mm. At run time the larger of the run's bounds and
            these defaults hold (:func:`posevox.runtime.level.runtime_level`).
        widen: where the plane found leaves the band inside the footprint (a steep or high
            bench), it is fitted again on the points within ``band_m`` of that plane, so that
            the bench's far end takes part (with only the band around z = 0, a 6 degree tilt
            about y lost the far end and the fit; issue 16).
        max_points: band points used for the fit (a fixed stride over them).
        iterations: RANSAC hypotheses.
        min_inliers: fewer band points, or inliers (scaled to the subsample), refuse the fit.
        min_spread_m: the inliers' spread (standard deviation along their narrowest
            horizontal direction) below which the tilt is not measurable.
    """

    enabled: bool = True
    band_m: float = 0.06
    inlier_m: float = 0.006
    max_tilt_deg: float = 10.0
    max_dz_m: float = 0.10
    max_points: int = 3000
    iterations: int = 64
    min_inliers: int = 300
    min_spread_m: float = 0.05
    widen: bool = True

    def __post_init__(self) -> None:
        if not (0 < self.inlier_m < self.band_m and 0 < self.max_tilt_deg < 45
                and self.max_dz_m > 0 and self.min_spread_m >= 0):
            raise ConfigError(
                f"level: need 0 < inlier_m < band_m, 0 < max_tilt_deg < 45, max_dz_m > 0, "
                f"min_spread_m >= 0: {self}"
            )
        if self.max_points < 10 or self.iterations < 1 or self.min_inliers < 3:
            raise ConfigError(
                f"level: max_points >= 10, iterations >= 1, min_inliers >= 3: {self}"
            )


@dataclass(frozen=True)
class NegativesConfig:
    """Learning "nothing here / not my object" (the fast preset's stage 1).

    Attributes:
        null_logit: stage 1 gets a learnt null answer, the probability that the object is not
            in the scene (a logit from the whole map), trained on scenes without the object; the
            confidence is multiplied by (1 - that). Without it the heatmap's softmax always
            has a peak, and an empty or cluttered scene gets one too.
        synthetic_share: share of stage-1 training samples turned into scenes without the
            object by removing its points (those within the object's radius of the label,
            above the bench): every cluttered training scene also teaches "clutter alone is
            not the object". Scenes without the object in the dataset (``present`` = 0) are
            used as they are.
        object_radius_m: the radius removed; None measures it on the training samples
            (:func:`posevox.training.samples.object_radius`).
    """

    null_logit: bool = False
    synthetic_share: float = 0.0
    object_radius_m: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.synthetic_share < 1.0:
            raise ConfigError(f"negatives: synthetic_share must be in [0, 1): {self}")
        if self.synthetic_share > 0 and not self.null_logit:
            raise ConfigError("negatives: synthetic_share needs null_logit (an answer for them)")
        if self.object_radius_m is not None and not 0.01 <= self.object_radius_m <= 0.5:
            raise ConfigError(f"negatives: object_radius_m must be 0.01-0.5 m or null: {self}")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved as RUN/config.json).

    Attributes:
        preset: the preset this config came from.
        seed: the seed of every random draw (same seed, same data -> same weights on CPU).
        workspace: the base-frame box of stage 1 (taken from the dataset where it has one).
        voxel, stage1, stage2, augment: see the classes.
        level: re-levelling of every frame, at training (each cached sample, labels moved
            with it) and at run time (:class:`~posevox.runtime.Estimator`'s default); a config
            written before it existed loads with the default.
        negatives: the null answer and the scenes without the object it learns from.
        refine_passes: stage-2 passes at run time; each re-crops at the refined position (fast).
        num_threads: torch CPU threads. One by default: on a shared 2-core machine two threads
            ran a stage-1 step 4x slower than one while another process held a core (OpenMP
            threads spin-wait for the busy core; 1.28 s against 0.32 s measured), and one thread
            leaves the second core to the data pipeline or to other work.
        min_points: fewer points in the workspace than this -> confidence 0.
        fewshot: dataset weights and fine-tuning from a parent run; None for an ordinary run.
        position: what the networks learn to find: ``"origin"``, the object frame's origin
            (the paper); ``"axis"``, the vertical axis of a body of revolution (a can), whose
            yaw no camera sees, so that an origin off that axis would move with it
            (:mod:`posevox.geometry.symmetry`); ``"auto"``: the axis where the object fused
            from the training views is a body of revolution, else the origin. Training
            resolves it (config.json says which); a run saved before it existed reads
            ``"auto"`` and found the origin. Answers always give the origin (from the axis and
            the yaw) and ``Prediction.centre_xy_m`` the axis.
        axis_o_m: (x, y) of that axis in the object frame (metres), where ``position`` is
            ``"axis"``; found by training (from the fused views) unless given.
    """

    preset: str = "fast"
    seed: int = 0
    workspace: Workspace = field(default_factory=lambda: DEFAULT_WORKSPACE)
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    stage1: StageConfig = field(default_factory=StageConfig)
    stage2: StageConfig = field(default_factory=StageConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    level: LevelConfig = field(default_factory=LevelConfig)
    negatives: NegativesConfig = field(default_factory=NegativesConfig)
    refine_passes: int = 1
    num_threads: int = 1
    min_points: int = 20
    fewshot: FewShotConfig | None = None
    position: str = "auto"
    axis_o_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(f"train: preset must be one of {PRESETS}, got {self.preset!r}")
        if self.negatives.null_logit and self.stage1.net != "fast":
            raise ConfigError(
                "train: negatives.null_logit needs the fast stage-1 net (the paper's regresses "
                "x, y and has no answer for an empty scene)"
            )
        if self.position not in POSITIONS:
            raise ConfigError(f"train: position must be one of {POSITIONS}, got "
                              f"{self.position!r}")
        if self.axis_o_m is not None and (
                len(self.axis_o_m) != 2 or not all(math.isfinite(v) and abs(v) <= 1.0
                                                   for v in self.axis_o_m)):
            raise ConfigError(f"train: axis_o_m must be two finite metres (|v| <= 1), got "
                              f"{self.axis_o_m!r}")
        for name, low in (("seed", 0), ("refine_passes", 0), ("num_threads", 1),
                          ("min_points", 1)):
            if getattr(self, name) < low:
                raise ConfigError(f"train: {name} must be >= {low}, got {getattr(self, name)}")
