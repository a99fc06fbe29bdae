"""bench/other_renderer.py, the independent dataset writer: exact geometry, read by posevox."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import other_renderer as orr
from posevox.data import Dataset


def _box(half: float = 0.05, height: float = 0.1) -> orr.Scan:
    V = np.array([[x, y, z] for z in (0.0, height) for y in (-half, half) for x in (-half, half)])
    F = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    C = np.tile([0.9, 0.1, 0.1], (8, 1))
    return orr.Scan(V.astype(float), F, C, "box")


def _cam() -> orr.Camera:
    return orr.D435(orr.look_at_T_c2b([0.5, -0.2, 0.6], [0.5, 0.25, 0.0]))


def _base(depth: np.ndarray, cam: orr.Camera) -> tuple[np.ndarray, np.ndarray]:
    xyz, rgb = orr.cloud_from_depth(depth, np.zeros((*depth.shape, 3), np.uint8), cam)
    T = cam.T()
    return xyz @ T[:3, :3].T + T[:3, 3], rgb


def test_exact_render_lies_on_table_or_box() -> None:
    cam, box = _cam(), _box()
    depth, rgb, mask = orr.render(box, orr.T_o2b_of(0.5, 0.25, 30.0), cam,
                                  np.random.default_rng(0))
    assert depth.shape == (480, 640) and rgb.shape == (480, 640, 3) and mask.sum() > 2000
    P, _ = _base(np.where(mask, np.nan, depth).astype(np.float32), cam)
    assert np.abs(P[:, 2]).max() < 1e-6  # table pixels: exactly the plane z = 0
    Q, _ = _base(np.where(mask, depth, np.nan).astype(np.float32), cam)
    a = np.radians(-30.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    local = (Q[:, :2] - [0.5, 0.25]) @ R.T
    # every object pixel is on the box surface (within the splat's pixel footprint)
    assert np.abs(local).max() < 0.05 + 0.003 and Q[:, 2].max() < 0.1 + 0.003
    assert (Q[:, 2] > 0.097).sum() > 500  # the top face is seen
    assert np.all(rgb[mask][:, 0] > rgb[mask][:, 1])  # red box


def test_object_hides_the_table_and_noise_changes_depth() -> None:
    cam, box = _cam(), _box()
    rng = np.random.default_rng(1)
    exact, _, mask = orr.render(box, orr.T_o2b_of(0.5, 0.25, 0.0), cam, rng)
    noisy, _, _ = orr.render(box, orr.T_o2b_of(0.5, 0.25, 0.0), cam, np.random.default_rng(1),
                             noise=orr.Noise())
    table, _, _ = orr.render(box, orr.T_o2b_of(5.0, 5.0, 0.0), cam, rng)
    assert np.all(exact[mask] <= table[mask] + 1e-6)
    assert (exact[mask] < table[mask] - 0.01).mean() > 0.8  # but for the bottom edge
    both = np.isfinite(noisy) & np.isfinite(exact)
    d = noisy[both] - exact[both]
    assert 0.0002 < np.std(d) < 0.005 and np.isnan(noisy).mean() > np.isnan(exact).mean()


def test_written_dataset_opens_in_posevox(tmp_path: Path) -> None:
    root = orr.write_dataset(tmp_path / "ds", _box(), _cam(), 4, split="paper",
                             area_m=(0.2, 0.8, 0.1, 0.4))
    ds = Dataset.open(root)
    assert len(ds) == 4 and ds.info.object == "box"
    for i in range(4):
        s = ds.samples[i]
        c = ds.load_cloud(i)
        assert c.has_colour
        P = c.points[:, :3] @ ds.info.T_c2b[:3, :3].T + ds.info.T_c2b[:3, 3]
        top = P[P[:, 2] > 0.05]
        assert np.hypot(*(top[:, :2].mean(0) - [s.x_m, s.y_m])) < 0.03
    with pytest.raises(FileExistsError):
        orr.write_dataset(root, _box(), _cam(), 1)


def test_the_other_tool_imports_nothing_from_posevox() -> None:
    import ast

    tree = ast.parse(Path(orr.__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.split(".")[0] == "posevox"]


def _down(z_m: float) -> orr.Camera:
    """An Xtion-like camera straight above the table centre at height z_m."""
    return orr.XTION(orr.look_at_T_c2b([0.5, 0.25, z_m], [0.5, 0.25001, 0.0]))


def test_structured_light_levels_spread_with_z_squared() -> None:
    sl = orr.StructuredLight(sigma_px=0.0, depth_step_m=0.0)
    steps = {}
    for h in (0.8, 1.6):
        cam = _down(h)
        tilted = orr.Table(tilt_deg=20.0, tilt_axis_deg=0.0)  # depth varies across the image
        depth, _, _ = orr.render(None, None, cam, np.random.default_rng(0), noise=sl,
                                 table=tilted)
        near = depth[np.isfinite(depth) & (np.abs(depth - h) < 0.05 * h)]
        steps[h] = float(np.median(np.diff(np.unique(near))))
        assert steps[h] == pytest.approx(h**2 * sl.step_px / (sl.focal_px * sl.baseline_m),
                                         rel=0.1)
    assert steps[1.6] / steps[0.8] == pytest.approx(4.0, rel=0.15)


def test_structured_light_shadow_beside_the_box_away_from_the_projector() -> None:
    cam = _down(0.9)
    sl = orr.StructuredLight(sigma_px=0.0, edge_drop=0.0, dark_lum=1e-6)
    depth, _, mask = orr.render(_box(0.05, 0.2), orr.T_o2b_of(0.5, 0.25, 0.0), cam,
                                np.random.default_rng(0), noise=sl)
    rows = np.flatnonzero(mask.any(axis=1))
    mid = rows[len(rows) // 2]
    cols = np.flatnonzero(mask[mid])
    left = np.isnan(depth[mid, cols.min() - 12:cols.min()]).sum()
    right = np.isnan(depth[mid, cols.max() + 1:cols.max() + 13]).sum()
    # Projector at +x: the shadow falls on the -x (left) side, f b (1/z_top - 1/z_table) wide.
    expected = 525.0 * sl.baseline_m * (1 / 0.7 - 1 / 0.9)
    assert left == pytest.approx(expected, abs=2.0) and right == 0


def test_a_table_off_the_calibrated_plane_carries_the_object_and_its_label() -> None:
    cam = _cam()
    table = orr.Table(height_m=0.006, tilt_deg=2.0, tilt_axis_deg=30.0)
    T = table.T_table2b() @ orr.T_o2b_of(0.45, 0.22, 40.0)
    depth, _, mask = orr.render(_box(), T, cam, np.random.default_rng(2), table=table)
    P, _ = _base(np.where(mask, np.nan, depth).astype(np.float32), cam)
    P = P[(np.abs(P[:, 0] - 0.5) < 0.4) & (np.abs(P[:, 1] - 0.25) < 0.2)]
    c = P.mean(0)
    n = np.linalg.svd(P - c, full_matrices=False)[2][2]
    n = n if n[2] > 0 else -n
    assert np.degrees(np.arccos(n[2])) == pytest.approx(2.0, abs=0.01)
    z_pivot = c[2] - (n[0] * (0.5 - c[0]) + n[1] * (0.25 - c[1])) / n[2]
    assert z_pivot == pytest.approx(0.006, abs=2e-4)
    Q, _ = _base(np.where(mask, depth, np.nan).astype(np.float32), cam)
    local = (Q - T[:3, 3]) @ T[:3, :3]  # in the box's frame, with its true (tilted) pose
    assert np.abs(local[:, :2]).max() < 0.05 + 0.003
    assert local[:, 2].min() > -0.003 and local[:, 2].max() < 0.1 + 0.003


def test_clutter_and_negatives_in_the_written_dataset(tmp_path: Path) -> None:
    green = orr.Scan(_box().vertices * [0.5, 0.5, 1.0], _box().faces,
                     np.tile([0.1, 0.9, 0.1], (8, 1)), "green")
    root = orr.write_dataset(tmp_path / "ds", _box(), _cam(), 2, split="none",
                             area_m=(0.1, 0.9, 0.05, 0.45), clutter=[green], n_clutter=1,
                             negatives=0.5, table=orr.Table(height_m=-0.004),
                             workspace={"min_m": [0, 0, 0.02], "max_m": [1, 0.5, 0.42]})
    ds = Dataset.open(root)
    assert ds.present().tolist().count(False) == 1
    assert ds.info.workspace is not None and ds.info.workspace.min_m == (0.0, 0.0, 0.02)
    for i in range(2):
        c = ds.load_cloud(i)
        rgb = c.points[:, 3:]
        assert ((rgb[:, 1] > 0.7) & (rgb[:, 0] < 0.3)).sum() > 50  # the clutter stands there
        red = ((rgb[:, 0] > 0.7) & (rgb[:, 1] < 0.3)).sum()
        assert (red > 500) == bool(ds.samples[i].present)
