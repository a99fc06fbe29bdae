"""Run time: a trained run as a cloud-to-pose call (:class:`Estimator`), optionally refined
against the run's reference cloud (:class:`RefineConfig`)."""

from posevox.runtime.estimator import Estimator, Prediction
from posevox.runtime.refine import RefineConfig, Refiner

__all__ = ["Estimator", "Prediction", "RefineConfig", "Refiner"]
