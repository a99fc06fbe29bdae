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
