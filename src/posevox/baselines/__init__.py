"""Model-free baselines: what a user without posevox's networks would run, behind one
interface (:class:`PoseMethod`: ``predict(points_xyzrgb_c, T_c2b) -> Prediction``, as
:class:`posevox.runtime.Estimator` has), so that a benchmark runs them and posevox alike.

* :class:`CentroidPCA`: centroid and principal axis of the points above the bench.
* :class:`TemplateRegistration`: FPFH + RANSAC global registration to a reference fused from
  labelled training views, refined by point-to-plane ICP.
* :class:`MultiStartICP`: ICP alone from 12 yaws at the centroid, the best fitness kept.

None uses a CAD model: the reference comes from the same labelled views the networks train on.

    views = training_views("data/mug")
    methods = fit_baselines(views)                      # {"pca": ..., "template": ..., "icp": ...}
    pose = methods["template"].predict(points_xyzrgb_c, T_c2b)
"""

from __future__ import annotations

from posevox.baselines.pca import CentroidPCA, principal_axis
from posevox.baselines.registration import (
    MultiStartICP,
    RegistrationConfig,
    TemplateRegistration,
    reference_from_views,
)
from posevox.baselines.views import PoseMethod, TrainingViews, segment_cloud, training_views

__all__ = [
    "CentroidPCA",
    "MultiStartICP",
    "PoseMethod",
    "RegistrationConfig",
    "TemplateRegistration",
    "TrainingViews",
    "fit_baselines",
    "principal_axis",
    "reference_from_views",
    "segment_cloud",
    "training_views",
]


def fit_baselines(
    views: TrainingViews, cfg: RegistrationConfig | None = None
) -> dict[str, PoseMethod]:
    """The three baselines fitted on labelled views: ``pca``, ``template`` and ``icp`` (the
    last two share one reference fused from the views)."""
    ref = reference_from_views(views)
    return {
        "pca": CentroidPCA.fit(views),
        "template": TemplateRegistration(ref, views.workspace, views.segment, cfg),
        "icp": MultiStartICP(ref, views.workspace, views.segment, cfg),
    }
