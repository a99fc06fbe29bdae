"""Run time: a trained run as a cloud-to-pose call (:class:`Estimator`), answering as an
:class:`InferenceConfig` says (the per-frame re-levelling of the bench, :func:`level_frame`;
the refinement against the run's reference cloud, :class:`RefineConfig`; ...)."""

from posevox.runtime.config import InferenceConfig
from posevox.runtime.estimator import Estimator, Prediction
from posevox.runtime.level import LevelCorrection, bench_correction, level_box, level_frame
from posevox.runtime.pipeline import StageMaps
from posevox.runtime.refine import RefineConfig, Refiner

__all__ = [
    "Estimator",
    "InferenceConfig",
    "LevelCorrection",
    "Prediction",
    "RefineConfig",
    "Refiner",
    "StageMaps",
    "bench_correction",
    "level_box",
    "level_frame",
]
