"""Frames, transforms and the rig/camera conventions every source shares.

World: right-handed, z up, metres. Camera: x right, y down, z forward (OpenCV).
Rig: x forward, y left, z up, origin at the left camera's optical centre. `T_a_b` maps b
coordinates into a coordinates (p_a = T_a_b @ p_b).

For the synthetic rigs the rig frame is level (the robot's body at camera height) and
`T_rig_left` carries the camera's tilt. For datasets without a body frame (KITTI, EuRoC, ...)
the rig frame is the left camera frame with its axes renamed (x forward, y left, z up).
"""

from __future__ import annotations

import math

import numpy as np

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
    """The inverse of a rigid 4×4 transform."""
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


def rig_pose(x: float, y: float, z: float, yaw: float, pitch: float = 0.0, roll: float = 0.0):
    """T_world_rig for a rig at (x, y, z) heading yaw (radians about +z, 0 = looking along +x)."""
    return transform(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll), (x, y, z))


def camera_in_rig(tilt_down_rad: float = 0.0, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """T_rig_cam for a camera looking along rig +x, pitched down by tilt_down_rad, at offset."""
    # A positive rotation about rig +y turns +x towards -z (down).
    return transform(rot_y(tilt_down_rad) @ R_RIG_CAM, offset)


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> bool:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], (0, 0, 0, 1), atol=tol)
    )


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The nearest rotation matrix (SVD)."""
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    Rn = u @ vt
    if np.linalg.det(Rn) < 0:
        u[:, -1] *= -1
        Rn = u @ vt
    return Rn


def rotation_angle(R: np.ndarray) -> float:
    """The angle (radians) of a rotation matrix."""
    c = (np.trace(np.asarray(R)) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))
