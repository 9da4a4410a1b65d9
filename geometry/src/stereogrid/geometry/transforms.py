"""Frames and rigid transforms: 4×4 homogeneous matrices, rotations, quaternions.

World: right-handed, z up, metres. Camera: x right, y down, z forward (OpenCV).
Rig: x forward, y left, z up, origin at the left camera's optical centre. A transform is named by
its frames: `T_a_b` maps b coordinates into a coordinates (p_a = T_a_b @ p_b).

For the synthetic rigs the rig frame is level (the robot's body at camera height) and
`T_rig_left` carries the camera's tilt. For datasets without a body frame (KITTI, EuRoC, ...)
the rig frame is the left camera frame with its axes renamed (x forward, y left, z up).

Quaternions are (w, x, y, z), scalar first, as the messages carry them.
"""

from __future__ import annotations

import math

import numpy as np


def _rotation():
    """scipy's Rotation, imported on first use: the message codec imports this module, and
    commands that only move messages (record, replay, status) should not load scipy."""
    from scipy.spatial.transform import Rotation

    return Rotation


# Camera axes (x right, y down, z forward) expressed in rig axes (x forward, y left, z up).
R_RIG_CAM = np.array(
    [
        [0.0, 0.0, 1.0],
        [-1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)


def transform(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """A 4×4 homogeneous transform from a rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=np.float64)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4×4 transform: T_b_a from T_a_b."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rig_pose(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
    yaw: float = 0.0,
    pitch: float = 0.0,
    roll: float = 0.0,
) -> np.ndarray:
    """T_world_rig for a rig at (x, y, z) with R = Rz(yaw) Ry(pitch) Rx(roll) (radians; yaw about
    +z, 0 = looking along +x)."""
    return transform(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), (x, y, z))


def camera_in_rig(tilt_down_rad: float = 0.0, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """T_rig_cam for a camera looking along rig +x, pitched down by tilt_down_rad, at offset."""
    # A positive rotation about rig +y turns +x towards -z (down).
    return transform(rot_y(tilt_down_rad) @ R_RIG_CAM, offset)


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    """True for a finite 4×4 transform with an orthonormal, right-handed rotation block."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], (0, 0, 0, 1), atol=tol)
    )


def check_rigid(T, name: str = "transform", tol: float = 1e-5) -> np.ndarray:
    """T as a float64 4×4 array, or ValueError saying what keeps it from being rigid."""
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must be a 4 x 4 transform, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    R = a[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1) > tol:
        raise ValueError(f"{name} is not rigid: its rotation block is not orthonormal")
    if not np.allclose(a[3], (0, 0, 0, 1), atol=1e-9):
        raise ValueError(f"{name} is not rigid: its last row is {a[3]}, expected (0, 0, 0, 1)")
    return a


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The nearest rotation matrix (SVD)."""
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    Rn = u @ vt
    if np.linalg.det(Rn) < 0:
        u[:, -1] *= -1
        Rn = u @ vt
    return Rn


def rotation_angle(R: np.ndarray) -> float:
    """The angle (radians, 0..pi) of a rotation matrix."""
    return float(_rotation().from_matrix(np.asarray(R, dtype=np.float64)).magnitude())


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """The axis-angle vector (radians) of a rotation matrix: the log map of SO(3)."""
    return _rotation().from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def rotation_from_vector(w) -> np.ndarray:
    """The rotation matrix of an axis-angle vector (radians): the exp map of SO(3)."""
    return _rotation().from_rotvec(np.asarray(w, dtype=np.float64).reshape(3)).as_matrix()


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z), unit, with w ≥ 0, of a rotation matrix."""
    q = (
        _rotation()
        .from_matrix(np.asarray(R, dtype=np.float64))
        .as_quat(canonical=True, scalar_first=True)
    )
    return np.asarray(q, dtype=np.float64)


def quaternion_to_rotation(q) -> np.ndarray:
    """The rotation matrix of a quaternion (w, x, y, z); it is normalised first."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    return _rotation().from_quat(q, scalar_first=True).as_matrix()


def yaw_of(T: np.ndarray) -> float:
    """Heading of the rig's x axis about world z (radians)."""
    R = np.asarray(T)[:3, :3]
    return math.atan2(R[1, 0], R[0, 0])
