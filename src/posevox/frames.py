"""Frames, rigid transforms and yaw sectors.

Convention (used everywhere in posevox)
---------------------------------------
``T_a2b`` is a 4x4 homogeneous matrix: the pose of frame ``a`` expressed in frame ``b``. It maps
a point written in ``a`` to the same point written in ``b``::

    p_b = T_a2b @ p_a          T_a2c = T_b2c @ T_a2b          T_b2a = inv(T_a2b)

Frames, as in the paper: ``b`` base (the workbench; the MoCap ground plane, z up), ``c`` camera
(optical frame: x right, y down, z forward), ``r`` robot, ``o`` object, ``g`` gripper.

The paper's planning product ``T_g2r = T_b2r T_o2b T_g2o`` follows this convention. Its teaching
product is printed in the opposite order; in this convention it reads
``T_g2o = T_b2o T_r2b T_g2r`` (:func:`grasp_from_teaching`).

Yaw is the rotation about the base z axis in degrees or radians (named in the variable), and the
paper's 72 sectors of 5 degrees are centred on multiples of 5 degrees: sector ``k`` covers
``[5k - 2.5, 5k + 2.5)`` degrees, so 355 and 2 degrees fall in sectors 71 and 0, one apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.errors import InputError

__all__ = [
    "N_SECTORS",
    "SECTOR_DEG",
    "T_from_Rt",
    "T_from_xyz_yaw",
    "T_plane_to_xy",
    "angle_diff_deg",
    "apply_T",
    "check_T",
    "compose",
    "fit_rigid",
    "grasp_from_teaching",
    "invert",
    "plan_grasp",
    "rot_z",
    "sector_distance",
    "sector_to_yaw_deg",
    "tilt_deg_from_T",
    "transform_error",
    "wrap_deg",
    "yaw_deg_from_T",
    "yaw_to_sector",
]

N_SECTORS = 72
SECTOR_DEG = 360.0 / N_SECTORS

Mat4 = NDArray[np.float64]


def check_T(T: ArrayLike, name: str = "T") -> Mat4:
    """Return ``T`` as a float64 4x4 rigid transform, or raise :class:`InputError`.

    Checks the shape, finiteness, the last row and that the rotation block is orthonormal with
    determinant +1 (to 1e-4).
    """
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name}: not a numeric 4x4 matrix ({err})") from err
    if M.shape != (4, 4):
        raise InputError(f"{name}: expected a 4x4 matrix, got shape {M.shape}")
    if not np.isfinite(M).all():
        raise InputError(f"{name}: contains NaN or infinity")
    # np.allclose's test (|a - b| <= atol + 1e-5 |b|) written out: this runs on every frame
    if not (np.abs(M[3] - _LAST_ROW) <= 1e-6 + 1e-5 * _LAST_ROW).all():
        raise InputError(f"{name}: last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    det = float(R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
                - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
                + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))
    if not (np.abs(R.T @ R - _EYE3) <= 1e-4 + 1e-5 * _EYE3).all() or det < 0:
        raise InputError(f"{name}: the 3x3 block is not a rotation")
    return M


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)


def T_from_Rt(R: ArrayLike, t: ArrayLike) -> Mat4:
    """Build a 4x4 transform from a 3x3 rotation ``R`` and a translation ``t`` (metres)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def rot_z(yaw_rad: float) -> NDArray[np.float64]:
    """The 3x3 rotation about z by ``yaw_rad`` (radians, counter-clockwise seen from above)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def T_from_xyz_yaw(x_m: float, y_m: float, z_m: float, yaw_rad: float) -> Mat4:
    """The pose of an upright object: a translation (metres) and a yaw about z (radians)."""
    return T_from_Rt(rot_z(yaw_rad), [x_m, y_m, z_m])


def T_plane_to_xy(normal_b: ArrayLike, point_b: ArrayLike) -> Mat4:
    """The rigid transform that lays a plane flat: the plane through ``point_b`` with normal
    ``normal_b`` (base frame, any length, either sign) onto z = 0, normal up.

    It is the smallest rotation taking the normal to +z, about ``point_b``, followed by the
    vertical shift that puts ``point_b`` at ``(x, y, 0)`` (its x and y are kept): a point of the
    plane at horizontal distance d from ``point_b`` moves sideways by only d (1 - cos tilt).
    Its inverse stands the flat z = 0 plane on the tilted one (a bench tilted about
    ``point_b``).

    Raises:
        InputError: the normal is zero or not finite, or lies in the xy plane (a vertical plane).
    """
    n = np.asarray(normal_b, dtype=np.float64).reshape(3)
    c = np.asarray(point_b, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(n))
    if not (np.isfinite(norm) and norm > 0 and np.all(np.isfinite(c))):
        raise InputError(f"plane: normal {n.tolist()} and point {c.tolist()} must be finite, "
                         "the normal non-zero")
    n = n / norm
    if n[2] < 0:
        n = -n
    if n[2] < 1e-6:
        raise InputError(f"plane: normal {n.tolist()} is horizontal (a vertical plane)")
    # Rodrigues for the rotation taking n to z: axis n x z, sin = |n x z|, cos = n . z
    v = np.array([n[1], -n[0], 0.0])
    s, co = float(np.linalg.norm(v)), float(n[2])
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    R = np.eye(3) + K + K @ K * (1.0 / (1.0 + co)) if s > 0 else np.eye(3)
    return T_from_Rt(R, np.array([c[0], c[1], 0.0]) - R @ c)


def yaw_deg_from_T(T_o2b: ArrayLike) -> float:
    """The yaw (degrees, in [0, 360)) of the object's x axis projected on the base xy plane."""
    M = np.asarray(T_o2b, dtype=np.float64)
    return float(np.degrees(np.arctan2(M[1, 0], M[0, 0])) % 360.0)


def tilt_deg_from_T(T_o2b: ArrayLike) -> NDArray[np.float64]:
    """The tilt (degrees, in [0, 180]) of the object's z axis from the base z axis.

    Args:
        T_o2b: a (4, 4) pose or a stack (..., 4, 4) of them (only the rotation is read).

    Returns:
        The angle between ``T_o2b``'s z axis and base z, of shape ``T_o2b.shape[:-2]`` (a 0-d
        array for one pose); 0 for an upright object, NaN where the pose is NaN.
    """
    M = np.asarray(T_o2b, dtype=np.float64)
    if M.ndim < 2 or M.shape[-2:] != (4, 4):
        raise InputError(f"T_o2b: expected shape (..., 4, 4), got {M.shape}")
    return np.degrees(np.arccos(np.clip(M[..., 2, 2], -1.0, 1.0)))


def fit_rigid(points_a: ArrayLike, points_b: ArrayLike, *, where: str = "fit_rigid") -> Mat4:
    """The least-squares rigid transform ``T_a2b`` between two sets of corresponding points.

    Minimises ``sum_i |R a_i + t - b_i|^2`` over rotations R (no reflection) and translations t:
    the SVD solution of W. Kabsch, "A solution for the best rotation to relate two sets of
    vectors", Acta Cryst. A32 (1976), with the reflection correction of S. Umeyama,
    "Least-squares estimation of transformation parameters between two point patterns",
    IEEE TPAMI 13(4) (1991), without scale.

    Args:
        points_a: (N, 3) points in frame a (N >= 3, not all on one line), any length unit.
        points_b: (N, 3) the same points, row by row, in frame b, the same unit.
        where: names the input in error messages.

    Returns:
        ``T_a2b`` (4, 4) float64 with ``points_b ~= apply_T(T_a2b, points_a)``.

    Raises:
        InputError: shapes differ or are not (N, 3), fewer than 3 points, NaN or infinity, or
            ``points_a`` all on one line or at one point (the rotation about it is free).
    """
    A = np.asarray(points_a, dtype=np.float64)
    B = np.asarray(points_b, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 3 or A.shape != B.shape:
        raise InputError(f"{where}: expected two (N, 3) point sets, got {A.shape} and {B.shape}")
    if A.shape[0] < 3:
        raise InputError(f"{where}: {A.shape[0]} point pairs; expected at least 3 not on a line")
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        raise InputError(f"{where}: NaN or infinite point")
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    Ac, Bc = A - ca, B - cb
    sv = np.linalg.svd(Ac, compute_uv=False)
    if not sv[1] > 1e-9 * max(float(sv[0]), 1e-300):
        raise InputError(f"{where}: the {A.shape[0]} points lie on one line or at one point")
    U, _, Vt = np.linalg.svd(Ac.T @ Bc)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return T_from_Rt(R, cb - R @ ca)


def invert(T: ArrayLike) -> Mat4:
    """The inverse of a rigid transform, ``T_b2a`` from ``T_a2b`` (exact, no matrix inverse)."""
    M = np.asarray(T, dtype=np.float64)
    R = M[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ M[:3, 3]
    return out


def compose(*Ts: ArrayLike) -> Mat4:
    """The product ``Ts[0] @ Ts[1] @ ...``; e.g. ``compose(T_b2c, T_a2b)`` is ``T_a2c``."""
    out = np.eye(4)
    for T in Ts:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply_T(T_a2b: ArrayLike, points_a: ArrayLike) -> NDArray[Any]:
    """Map (N, 3) points from frame a to frame b; NaN points stay NaN.

    The result keeps the input's float dtype (float32 clouds stay float32).
    """
    P = np.asarray(points_a)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"points: expected shape (N, 3), got {P.shape}")
    dtype = P.dtype if np.issubdtype(P.dtype, np.floating) else np.float64
    M = np.asarray(T_a2b, dtype=np.float64)
    R = M[:3, :3].astype(dtype)
    t = M[:3, 3].astype(dtype)
    return np.asarray(P.astype(dtype, copy=False) @ R.T + t)


def plan_grasp(T_b2r: ArrayLike, T_o2b: ArrayLike, T_g2o: ArrayLike) -> Mat4:
    """The paper's planning product: the gripper pose in the robot frame, ``T_g2r``."""
    return compose(T_b2r, T_o2b, T_g2o)


def grasp_from_teaching(T_g2r: ArrayLike, T_b2r: ArrayLike, T_o2b: ArrayLike) -> Mat4:
    """A taught grasp strategy ``T_g2o = T_b2o T_r2b T_g2r`` (the paper's teaching formula).

    Args:
        T_g2r: the gripper pose read from the robot controller at the taught pose.
        T_b2r: the base-to-robot calibration.
        T_o2b: the object pose from the MoCap at teaching time.
    """
    return compose(invert(T_o2b), invert(T_b2r), T_g2r)


def wrap_deg(angle_deg: ArrayLike) -> NDArray[np.float64]:
    """Angles wrapped to [0, 360) degrees."""
    return np.mod(np.asarray(angle_deg, dtype=np.float64), 360.0)


def angle_diff_deg(a_deg: ArrayLike, b_deg: ArrayLike, period_deg: float = 360.0
                   ) -> NDArray[np.float64]:
    """The signed circular difference ``a - b`` in [-period/2, period/2) degrees (``period_deg``
    180 for an object that looks the same turned half way, and so on)."""
    d = np.asarray(a_deg, dtype=np.float64) - np.asarray(b_deg, dtype=np.float64)
    return np.mod(d + period_deg / 2.0, period_deg) - period_deg / 2.0


def yaw_to_sector(yaw_deg: ArrayLike, n_sectors: int = N_SECTORS) -> NDArray[np.int64]:
    """The sector index of a yaw (degrees, any real number): ``round(yaw / width) mod n``."""
    width = 360.0 / n_sectors
    k = np.floor(np.mod(np.asarray(yaw_deg, dtype=np.float64), 360.0) / width + 0.5)
    return np.mod(k, n_sectors).astype(np.int64)


def sector_to_yaw_deg(sector: ArrayLike, n_sectors: int = N_SECTORS) -> NDArray[np.float64]:
    """The centre yaw (degrees, in [0, 360)) of a sector index."""
    return np.mod(np.asarray(sector, dtype=np.float64) * (360.0 / n_sectors), 360.0)


def sector_distance(a: ArrayLike, b: ArrayLike, n_sectors: int = N_SECTORS) -> NDArray[np.int64]:
    """The paper's circular sector distance ``min(|a - b|, n - |a - b|)``."""
    d = np.abs(np.asarray(a, dtype=np.int64) - np.asarray(b, dtype=np.int64)) % n_sectors
    return np.minimum(d, n_sectors - d)


def transform_error(T_est: ArrayLike, T_true: ArrayLike) -> tuple[float, float]:
    """How far an estimated transform is from the true one.

    Returns:
        (translation error in metres, rotation error in degrees): the length of the translation
        and the angle of the rotation of ``inv(T_true) @ T_est``, the residual transform.
    """
    D = invert(T_true) @ np.asarray(T_est, dtype=np.float64)
    cos = np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arccos(cos)))
