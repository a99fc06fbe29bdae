"""Each baseline recovers a known pose on an easy lab scene (exact depth, an asymmetric mallet);
the segmentation finds the bench plane and the object's cluster."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_scenes import lab, mallet, write_lab_dataset

from posevox.baselines import (
    CentroidPCA,
    MultiStartICP,
    TemplateRegistration,
    principal_axis,
    reference_from_views,
    segment_cloud,
    training_views,
)
from posevox.data import Dataset
from posevox.errors import DatasetError
from posevox.frames import angle_diff_deg
from posevox.geometry import SegmentConfig, bench_plane
from posevox.workspace import Workspace

# easy views: the bar broadside to the camera (which looks along +y), the head at either end
TEST_POSES = [(0.55, 0.27, 20.0), (0.35, 0.22, 165.0)]


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("bl")
    the_lab = lab(mallet(base / "mallet.ply"))
    rng = np.random.default_rng(3)
    train = [(float(rng.uniform(0.25, 0.75)), float(rng.uniform(0.15, 0.35)), 15.0 * k)
             for k in range(24)]
    return write_lab_dataset(base / "data", the_lab, train + TEST_POSES,
                             ["train"] * len(train) + ["test"] * len(TEST_POSES))


def test_bench_plane_and_object_cluster(scene: Path) -> None:
    ds = Dataset.open(scene)
    i = ds.split_indices("test", seed=0)[0]
    assert ds.info.workspace is not None
    seg = segment_cloud(ds.load_cloud(i).points, ds.info.T_c2b, ds.info.workspace,
                        SegmentConfig())
    # the lab's bench top is z = 0, seen with exact depth
    assert seg.plane.tilt_deg < 0.2 and abs(seg.plane.offset_m) < 0.002
    x, y, _ = TEST_POSES[0]
    c = seg.points_b[:, :2].mean(axis=0)
    assert np.hypot(c[0] - x, c[1] - y) < 0.06 and seg.points_b[:, 2].min() > 0.009
    # a tilted plane is found as tilted
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(0, 1, 2000), rng.uniform(0, 0.5, 2000), np.zeros(2000)])
    P[:, 2] = 0.01 * P[:, 0]
    plane = bench_plane(P, Workspace((0.0, 0.0, 0.05), (1.0, 0.5, 0.4)))
    assert abs(plane.tilt_deg - np.degrees(np.arctan(0.01))) < 0.05


def test_principal_axis_points_to_the_heavier_side() -> None:
    rng = np.random.default_rng(1)
    bar = rng.uniform([-0.1, -0.01], [0.1, 0.01], (500, 2))
    lump = rng.uniform([0.06, -0.03], [0.1, 0.03], (500, 2))  # the +x end is heavier
    a = np.radians(30.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    ang, elong, _ = principal_axis(np.vstack([bar, lump]) @ R.T)
    assert abs(angle_diff_deg(ang, 30.0)) < 3.0 and elong > 0.5


def _check(method: object, scene: Path, tol_m: float, tol_deg: float) -> None:
    ds = Dataset.open(scene)
    for i, (x, y, yaw) in zip(ds.split_indices("test", seed=0), TEST_POSES):
        p = method.predict(ds.load_cloud(i).points, ds.info.T_c2b)  # type: ignore[attr-defined]
        assert p.found, p.reason
        assert np.hypot(p.x_m - x, p.y_m - y) < tol_m, (p, x, y)
        assert abs(angle_diff_deg(p.yaw_deg, yaw)) < tol_deg, (p, yaw)
        assert p.ms["total"] > 0


def test_centroid_pca_recovers_the_pose(scene: Path) -> None:
    pca = CentroidPCA.fit(training_views(scene, progress=False))
    # views along the bar hide it behind the head, and the heavier side can flip there
    assert pca.side_agreement > 0.8
    # the axis of a partial view leans towards whatever of the head is seen: coarse, not flipped
    _check(pca, scene, 0.015, 12.0)


def test_registration_baselines_recover_the_pose(scene: Path) -> None:
    views = training_views(scene, progress=False)
    ref = reference_from_views(views)
    _check(TemplateRegistration(ref, views.workspace), scene, 0.004, 2.0)
    _check(MultiStartICP(ref, views.workspace), scene, 0.004, 2.0)


def test_an_empty_split_is_refused(scene: Path) -> None:
    with pytest.raises(DatasetError, match="val"):
        training_views(scene, "val", progress=False)
