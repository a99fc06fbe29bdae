"""calibrate plane: a known plane recovered, real captures fitted, bad input refused."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from posevox.calibration import (
    base_frame_on_plane,
    calibrate_plane,
    intrinsics_from_organised,
    load_calibration,
)
from posevox.cli.main import main
from posevox.errors import CalibrationError, InputError
from posevox.frames import apply_T, invert, transform_error
from posevox.lab import Lab, LabConfig, NoiseConfig
from posevox.sensing.camera import points_from_depth
from posevox.sensing.files import read_cloud, write_ply
from posevox.sensing.images import read_rgbd_npz

SHARED = Path(os.environ.get("POSEVOX_SHARED") or Path(__file__).resolve().parents[2].parent
               / "shared")
REALSENSE = SHARED / "real" / "realsense_tabletop"
KINECT = SHARED / "real" / "kinect_pcd"


@pytest.fixture(scope="module")
def bench_frames() -> dict[str, tuple[Lab, np.ndarray]]:
    """The lab's bench with a mug on it, exact and through the Xtion's structured light."""
    out = {}
    for name, cfg in (
        ("exact", LabConfig(object="mug", noise=NoiseConfig.off())),
        ("xtion", LabConfig.for_camera("xtion", object="mug")),
    ):
        lab = Lab(cfg, nthreads=1)
        s = lab.sample(np.random.default_rng(3))
        pts = points_from_depth(s.depth_exact_m if name == "exact" else s.depth_m,
                                s.intrinsics)[:, :3]
        out[name] = (lab, pts)
    return out


@pytest.mark.parametrize("name", ["exact", "xtion"])
def test_known_plane_is_recovered(bench_frames: dict, name: str) -> None:
    lab, pts = bench_frames[name]
    T_b2c = invert(lab.T_c2b)
    origin_c, x_c = apply_T(T_b2c, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    # The floor beyond the bench is farther than 1.5 m: cut it away.
    res = calibrate_plane(pts, origin_c=origin_c, x_towards_c=x_c, max_range_m=1.5)
    shift_m, turn_deg = transform_error(res.T_c2b, lab.T_c2b)
    tol_m, tol_deg = (1e-4, 0.01) if name == "exact" else (0.002, 0.2)
    assert shift_m < tol_m and turn_deg < tol_deg
    # Height and tilt, what the estimator needs most: the bench points at z = 0.
    bench = apply_T(res.T_c2b, pts[np.isfinite(pts[:, 0])])
    on = np.abs(bench[:, 2]) < 0.01
    assert abs(float(np.median(bench[on, 2]))) < tol_m
    assert res.residuals_json()["plane_rms_m"] < (1e-5 if name == "exact" else 0.003)
    assert res.offset_m == pytest.approx(float(lab.T_c2b[2, 3]), abs=tol_m)


def test_default_origin_centres_the_workspace_where_the_camera_looks(bench_frames: dict) -> None:
    lab, pts = bench_frames["exact"]
    # The lab's camera looks at the bench centre (0.5, 0.25) with image x along base x: the
    # documented default gives its own T_c2b back.
    res = calibrate_plane(pts, max_range_m=1.5)
    shift_m, turn_deg = transform_error(res.T_c2b, lab.T_c2b)
    assert shift_m < 1e-4 and turn_deg < 0.01
    # Pixels instead of points, where the cloud's intrinsics are known.
    T_b2c = invert(lab.T_c2b)
    uv = []
    for p in apply_T(T_b2c, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])):
        uv.append([lab.intrinsics.fx * p[0] / p[2] + lab.intrinsics.cx,
                   lab.intrinsics.fy * p[1] / p[2] + lab.intrinsics.cy])
    by_px = calibrate_plane(pts, origin_px=uv[0], x_towards_px=uv[1], max_range_m=1.5,
                            intrinsics=lab.intrinsics)
    assert transform_error(by_px.T_c2b, lab.T_c2b)[0] < 1e-4


def test_organised_cloud_gives_its_intrinsics(bench_frames: dict) -> None:
    lab, pts = bench_frames["exact"]
    intr = intrinsics_from_organised(pts, (lab.intrinsics.height, lab.intrinsics.width))
    assert intr is not None
    for k in ("fx", "fy", "cx", "cy"):
        assert getattr(intr, k) == pytest.approx(getattr(lab.intrinsics, k), abs=1e-3)
    shuffled = np.random.default_rng(0).permutation(pts)
    assert intrinsics_from_organised(shuffled, (lab.intrinsics.height,
                                                lab.intrinsics.width)) is None


def test_no_plane_and_degenerate_axes_are_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(CalibrationError, match="cube: the largest plane holds"):
        calibrate_plane(rng.uniform(-1, 1, (20000, 3)) + np.array([0, 0, 3]), distance_m=0.0005,
                        where="cube")
    with pytest.raises(CalibrationError, match="few: 10 finite points"):
        calibrate_plane(rng.uniform(-1, 1, (10, 3)), where="few")
    with pytest.raises(CalibrationError, match="within 1 mm of the origin"):
        base_frame_on_plane([0, -1, -1], 1.0, origin_c=[0, 0, 1.0], x_towards_c=[0, 0, 1.0])
    with pytest.raises(CalibrationError, match="does not meet the plane in front"):
        base_frame_on_plane([0, -1.0, 0.0], 1.0)  # a plane parallel to the optical axis
    with pytest.raises(InputError, match="needs the cloud's intrinsics"):
        calibrate_plane(rng.uniform(-1, 1, (1000, 3)) * [1, 1, 0] + [0, 0, 1],
                        origin_px=[3, 4])


def test_cli_plane_writes_the_calibration(tmp_path: Path, bench_frames: dict,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    lab, pts = bench_frames["exact"]
    cloud = tmp_path / "table.ply"
    P = np.concatenate([pts, np.full((len(pts), 3), 0.5)], axis=1).astype(np.float32)
    write_ply(cloud, P, shape=(lab.intrinsics.height, lab.intrinsics.width))
    out = tmp_path / "calib.yaml"
    rc = main(["calibrate", "plane", str(cloud), "--out", str(out), "--max-range-m", "1.5"])
    assert rc == 0
    assert "T_c2b from a plane of" in capsys.readouterr().out
    calib = load_calibration(out)
    assert calib.T_c2b is not None and transform_error(calib.T_c2b, lab.T_c2b)[0] < 1e-4
    assert calib.intrinsics is not None and calib.intrinsics.fx == pytest.approx(365.456, 1e-4)
    assert calib.residuals["plane_inliers"] > 10000
    rc = main(["calibrate", "plane", str(cloud), "--out", str(out), "--x-axis-to", "1", "0", "1"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err == "posevox calibrate: error: an x axis point needs the origin too (--origin or " \
                  "--origin-px)"
    rc = main(["calibrate", "plane", str(tmp_path / "none.pcd"), "--out", str(out)])
    assert rc == 2 and "none.pcd" in capsys.readouterr().err


@pytest.mark.skipif(not REALSENSE.is_dir(), reason="../shared/real/realsense_tabletop is absent")
@pytest.mark.parametrize("name", ["mustard", "blue_mug", "pepper"])
def test_real_realsense_table(name: str) -> None:
    frame = read_rgbd_npz(REALSENSE / f"{name}.npz")
    res = calibrate_plane(frame.cloud().xyz_m, intrinsics=frame.intrinsics, where=name)
    assert res.residuals_json()["plane_rms_m"] < 0.002  # a real table, D4xx noise at ~0.5 m
    assert res.inliers > 0.5 * res.n_points
    assert 0.2 < res.offset_m < 1.0 and 30 < res.tilt_deg < 80
    obj = apply_T(res.T_c2b, frame.arrays["object_points_cam_m"].astype(np.float64))
    # The segmented object stands on the fitted table: above it, not below, never floating.
    assert np.percentile(obj[:, 2], 5) > -0.004 and np.percentile(obj[:, 2], 1) < 0.02
    assert obj[:, 2].max() < 0.3


@pytest.mark.skipif(not KINECT.is_dir(), reason="../shared/real/kinect_pcd is absent")
@pytest.mark.parametrize("name", ["milk_cartoon_all_small_clorox.pcd",
                                  "frame_20121214T142255.814212.pcd"])
def test_real_kinect_table(name: str) -> None:
    cloud = read_cloud(KINECT / name)
    assert cloud.shape is not None
    intr = intrinsics_from_organised(cloud.xyz_m, cloud.shape)
    assert intr is not None and intr.fx == pytest.approx(525.0, abs=0.01)
    res = calibrate_plane(cloud.xyz_m, intrinsics=intr, where=name)
    assert res.residuals_json()["plane_rms_m"] < 0.003  # 1.8-2.0 mm: Kinect v1 depth steps
    assert res.inliers > 0.5 * res.n_points and 0.3 < res.offset_m < 1.0
