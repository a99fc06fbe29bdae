"""Run time: a trained run as a cloud-to-pose call (:class:`Estimator`)."""

from posevox.runtime.estimator import Estimator, Prediction

__all__ = ["Estimator", "Prediction"]
