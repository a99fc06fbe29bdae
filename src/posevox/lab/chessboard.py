"""A simulated camera-to-base calibration session: the paper's chessboard with 4 MoCap markers.

The board is a flat mesh with per-face colours (sharp square edges) and a white margin, its frame
at the central inner corner (x along the columns, y along the rows, z out of the printed side).
Its 4 markers sit symmetrically about that corner, so their centroid *is* the corner, as in the
paper. Each placement puts the board somewhere in the workspace, tilted towards the camera; the
lab renders the colour image (anti-aliased by supersampling, with the lab's sensor noise) and the
MoCap reports the centroid of the 4 noisy marker positions.

:func:`simulate_chessboard_session` writes what a user would collect: ``NNN.png`` images, a
``centroids.csv`` (``image,x,y,z``, base frame, metres) and, for tests, ``truth.json``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox._io import atomic_write_json, atomic_write_text
from posevox.errors import ConfigError
from posevox.frames import T_from_Rt, apply_T
from posevox.lab.lab import Lab

__all__ = ["ChessboardConfig", "chessboard_mesh", "simulate_chessboard_session"]


@dataclass(frozen=True)
class ChessboardConfig:
    """The board and how it is moved.

    Attributes:
        inner_corners: (cols, rows) inner corners, both odd (the central corner exists).
        square_m: side of one square, metres.
        n_placements: board placements (images).
        centre_min_b, centre_max_b: box of the base frame the central corner is placed in.
        max_tilt_deg: largest angle between the board normal and the direction to the camera.
        max_spin_deg: largest in-plane rotation of the board.
        marker_noise_m: standard deviation of each marker coordinate the MoCap measures.
        n_bad_centroids: placements whose MoCap centroid is wrong by ``bad_offset_m`` (a marker
            swapped or occluded), to exercise the outlier warnings.
        bad_offset_m: size of that error.
        supersample: odd k; colour averaged over k x k rays per pixel (1 = one ray per pixel:
            20 times faster, and the calibration still recovers T_c2b to under 1 mm).
    """

    inner_corners: tuple[int, int] = (7, 5)
    square_m: float = 0.035
    n_placements: int = 20
    centre_min_b: tuple[float, float, float] = (0.2, 0.1, 0.08)
    centre_max_b: tuple[float, float, float] = (0.8, 0.4, 0.35)
    max_tilt_deg: float = 30.0
    max_spin_deg: float = 20.0
    marker_noise_m: float = 0.0002
    n_bad_centroids: int = 0
    bad_offset_m: float = 0.02
    supersample: int = 1

    def __post_init__(self) -> None:
        c, r = self.inner_corners
        if c < 3 or r < 3 or c % 2 == 0 or r % 2 == 0:
            raise ConfigError(f"chessboard.inner_corners must be odd and >= 3, got {c}x{r}")
        if not self.square_m > 0 or self.n_placements < 1:
            raise ConfigError("chessboard: square_m must be > 0 and n_placements >= 1")
        if not 0 <= self.n_bad_centroids <= self.n_placements:
            raise ConfigError("chessboard.n_bad_centroids must be in [0, n_placements]")


def chessboard_mesh(inner_corners: tuple[int, int], square_m: float) -> trimesh.Trimesh:
    """The board: (cols + 1) x (rows + 1) squares plus a one-square white margin, per-face colour.

    The frame is at the central inner corner; the board lies in its z = 0 plane.
    """
    cols, rows = inner_corners
    nx, ny = cols + 3, rows + 3  # squares + margin on each side
    x0 = -(cols // 2 + 2) * square_m
    y0 = -(rows // 2 + 2) * square_m
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    colours: list[list[int]] = []
    for i in range(ny):
        for j in range(nx):
            margin = i in (0, ny - 1) or j in (0, nx - 1)
            black = not margin and (i + j) % 2 == 0
            k = len(verts)
            xa, ya = x0 + j * square_m, y0 + i * square_m
            verts += [
                [xa, ya, 0.0],
                [xa + square_m, ya, 0.0],
                [xa + square_m, ya + square_m, 0.0],
                [xa, ya + square_m, 0.0],
            ]
            faces += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
            c = [20, 20, 20, 255] if black else [235, 235, 235, 255]
            colours += [c, c]
    return trimesh.Trimesh(
        np.array(verts), np.array(faces), face_colors=np.array(colours), process=False
    )


def _marker_offsets(cfg: ChessboardConfig) -> NDArray[np.float64]:
    cols, rows = cfg.inner_corners
    hx = (cols // 2 + 1.5) * cfg.square_m
    hy = (rows // 2 + 1.5) * cfg.square_m
    # Symmetric about the central corner in the board plane: their centroid is the corner.
    return np.array([[hx, hy, 0.0], [-hx, hy, 0.0], [-hx, -hy, 0.0], [hx, -hy, 0.0]])


def _board_pose(
    rng: np.random.Generator, cfg: ChessboardConfig, cam_b: NDArray[np.float64]
) -> NDArray[np.float64]:
    centre = rng.uniform(cfg.centre_min_b, cfg.centre_max_b)
    to_cam = cam_b - centre
    to_cam /= np.linalg.norm(to_cam)
    # z of the board faces the camera, tilted away by up to max_tilt about a random axis.
    axis = np.cross(to_cam, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    tilt = np.radians(rng.uniform(0, cfg.max_tilt_deg))
    z = Rotation.from_rotvec(axis * tilt).apply(to_cam)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    spin = np.radians(rng.uniform(-cfg.max_spin_deg, cfg.max_spin_deg))
    x = Rotation.from_rotvec(z * spin).apply(x)
    y = np.cross(z, x)
    return T_from_Rt(np.stack([x, y, z], axis=1), centre)


def simulate_chessboard_session(
    lab: Lab,
    cfg: ChessboardConfig,
    out: str | os.PathLike[str],
    rng: np.random.Generator,
) -> dict[str, Any]:
    """Render ``cfg.n_placements`` board placements through ``lab``'s camera and write them.

    Writes ``out/NNN.png`` (RGB at the depth camera's resolution, as iai_kinect2's registered
    ``sd`` images), ``out/centroids.csv`` and ``out/truth.json``.

    Returns:
        The truth: ``T_c2b`` (4x4 list), ``intrinsics``, ``inner_corners``, per image the true
        corner position ``corner_b`` and whether its centroid was made bad.
    """
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    mesh = chessboard_mesh(cfg.inner_corners, cfg.square_m)
    markers = _marker_offsets(cfg)
    cam_b = lab.T_c2b[:3, 3]
    bad = set(rng.choice(cfg.n_placements, size=cfg.n_bad_centroids, replace=False).tolist())
    rows = ["image,x,y,z"]
    images: list[dict[str, Any]] = []
    for k in range(cfg.n_placements):
        r_pose, r_img, r_mocap = rng.spawn(3)
        T = _board_pose(r_pose, cfg, cam_b)
        frame = lab.render([(mesh, T)], noise=True, rng=r_img, supersample=cfg.supersample)
        name = f"{k:03d}.png"
        ok = cv2.imwrite(str(root / name), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        if not ok:
            raise OSError(f"{root / name}: could not write the image")
        measured = apply_T(T, markers)
        measured = measured + r_mocap.normal(0.0, cfg.marker_noise_m, measured.shape)
        centroid = measured.mean(axis=0)
        if k in bad:
            d = r_mocap.normal(size=3)
            centroid = centroid + cfg.bad_offset_m * d / np.linalg.norm(d)
        rows.append(f"{name},{centroid[0]:.6f},{centroid[1]:.6f},{centroid[2]:.6f}")
        images.append({"image": name, "corner_b": T[:3, 3].tolist(), "bad_centroid": k in bad})
    atomic_write_text(root / "centroids.csv", "\n".join(rows) + "\n")
    truth = {
        "T_c2b": lab.T_c2b.tolist(),
        "intrinsics": lab.intrinsics.to_json(),
        "inner_corners": list(cfg.inner_corners),
        "square_m": cfg.square_m,
        "images": images,
    }
    atomic_write_json(root / "truth.json", truth)
    return json.loads(json.dumps(truth))
