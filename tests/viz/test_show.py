"""show_dataset: the cloud is drawn in the base frame, with the label where it belongs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posevox.data import DatasetInfo, DatasetWriter
from posevox.errors import DatasetError, InputError
from posevox.frames import T_from_xyz_yaw, apply_T, invert
from posevox.sensing.images import read_rgb_png
from posevox.viz.show import show_dataset
from posevox.workspace import DEFAULT_WORKSPACE

# A camera 1 m from the bench at 45 degrees on the long side, looking towards +y (as the lab's).
_LOOK = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
T_C2B = (
    T_from_xyz_yaw(0.5, -0.45, 0.75, 0.0)
    @ _LOOK
    @ np.array(
        [
            [1, 0, 0, 0],
            [0, np.cos(0.785), -np.sin(0.785), 0],
            [0, np.sin(0.785), np.cos(0.785), 0],
            [0, 0, 0, 1],
        ]
    )
)


def _scene_c(x_m: float, y_m: float) -> np.ndarray:
    """A green bench and a blue 6 cm box at (x, y), written in the camera frame."""
    g = np.stack(np.meshgrid(np.arange(0, 1, 0.004), np.arange(0, 0.5, 0.004)), -1).reshape(-1, 2)
    bench = np.c_[g, np.zeros(len(g)), np.tile([0.1, 0.8, 0.1], (len(g), 1))]
    b = np.stack(
        np.meshgrid(np.arange(-0.03, 0.03, 0.003), np.arange(-0.03, 0.03, 0.003)), -1
    ).reshape(-1, 2)
    blue = np.tile([0.1, 0.1, 0.9], (len(b), 1))
    box = np.c_[b + np.array([x_m, y_m]), np.full(len(b), 0.08), blue]
    P = np.r_[bench, box].astype(np.float32)
    P[:, :3] = apply_T(invert(T_C2B), P[:, :3])
    return P


def _dataset(root: Path, positions: list[tuple[float, float]]) -> None:
    info = DatasetInfo(object="box", T_c2b=T_C2B, workspace=DEFAULT_WORKSPACE)
    with DatasetWriter(root, info) as w:
        for x, y in positions:
            w.add_cloud(_scene_c(x, y), x, y, 90.0)


def _colour_centroid(img_rgb: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    mask = (np.abs(img_rgb.astype(int) - rgb) <= tol).all(axis=2)
    assert mask.sum() > 20, f"colour {rgb} not drawn"
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean() / img_rgb.shape[1], ys.mean() / img_rgb.shape[0]])


@pytest.mark.parametrize(("x_m", "side"), [(0.2, "left"), (0.8, "right")])
def test_cloud_and_label_are_drawn_in_the_base_frame(tmp_path: Path, x_m: float, side: str) -> None:
    _dataset(tmp_path / "ds", [(x_m, 0.25)])
    out = show_dataset(tmp_path / "ds", samples=1, out=tmp_path / "pics" / "one.png")
    assert out == tmp_path / "pics" / "one.png"
    img = read_rgb_png(out)
    box = _colour_centroid(img, (26, 26, 230))
    bench = _colour_centroid(img, (26, 204, 26))
    marker = _colour_centroid(img, (255, 45, 85), tol=30)
    assert (box[0] < bench[0] - 0.15) if side == "left" else (box[0] > bench[0] + 0.15)
    assert abs(box[1] - bench[1]) < 0.08  # y = 0.25 is the middle of the bench
    assert np.linalg.norm(marker - box) < 0.06  # the label sits on the object
    assert marker[1] < box[1] + 0.01  # yaw 90 degrees: the arrow points up the picture (+y)


def test_panels_selection_and_errors(tmp_path: Path) -> None:
    _dataset(tmp_path / "ds", [(0.2, 0.2), (0.4, 0.2), (0.6, 0.3)])
    one = read_rgb_png(show_dataset(tmp_path / "ds", samples=1, out=tmp_path / "a.png"))
    many = read_rgb_png(show_dataset(tmp_path / "ds", samples=10, out=tmp_path / "b.png"))
    assert many.shape[1] > 1.5 * one.shape[1] and many.shape[0] > 1.5 * one.shape[0]  # 2 x 2
    a = show_dataset(tmp_path / "ds", samples=2, out=tmp_path / "c.png", seed=5).read_bytes()
    b = show_dataset(tmp_path / "ds", samples=2, out=tmp_path / "d.png", seed=5).read_bytes()
    assert a == b
    with pytest.raises(InputError, match="samples must be a positive integer"):
        show_dataset(tmp_path / "ds", samples=0, out=tmp_path / "e.png")
    with pytest.raises(DatasetError, match="no such dataset folder"):
        show_dataset(tmp_path / "missing", out=tmp_path / "f.png")
    assert not (tmp_path / "e.png").exists() and not (tmp_path / "f.png").exists()


def test_a_negative_is_drawn_without_a_label(tmp_path: Path) -> None:
    info = DatasetInfo(object="box", T_c2b=T_C2B, workspace=DEFAULT_WORKSPACE)
    with DatasetWriter(tmp_path / "ds", info) as w:
        w.add_cloud(_scene_c(0.5, 0.25), present=False)
    img = read_rgb_png(show_dataset(tmp_path / "ds", samples=1, out=tmp_path / "n.png"))
    _colour_centroid(img, (26, 26, 230))  # the scene is drawn
    label = (np.abs(img.astype(int) - (255, 45, 85)) <= 30).all(axis=2)
    assert label.sum() < 5  # but no label marker or arrow
