"""Rigid transforms for localization: construction, errors, small rotations (numpy, 4 x 4)."""

from __future__ import annotations

import math

import numpy as np

from stereogrid.camera.geometry import rot_x, rot_y, rot_z


def check_pose(T, name: str = "pose") -> np.ndarray:
    """A finite rigid 4 x 4 transform, or ValueError saying what is wrong."""
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must be a 4 x 4 transform, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    R = a[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or abs(np.linalg.det(R) - 1) > 1e-5:
        raise ValueError(f"{name} is not rigid: its rotation block is not orthonormal")
    if not np.allclose(a[3], (0, 0, 0, 1), atol=1e-9):
        raise ValueError(f"{name} is not rigid: its last row is {a[3]}, expected (0, 0, 0, 1)")
    return a


def pose(x=0.0, y=0.0, z=0.0, roll=0.0, pitch=0.0, yaw=0.0) -> np.ndarray:
    """T with R = Rz(yaw) Ry(pitch) Rx(roll) (radians) and translation (x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)
    T[:3, 3] = (x, y, z)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def yaw_of(T: np.ndarray) -> float:
    """Heading of the rig's x axis about world z (radians)."""
    R = np.asarray(T)[:3, :3]
    return math.atan2(R[1, 0], R[0, 0])


def rpy_of(T: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    R = np.asarray(T)[:3, :3]
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def exp_so3(w) -> np.ndarray:
    w = np.asarray(w, dtype=np.float64)
    th = float(np.linalg.norm(w))
    Wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        return np.eye(3) + Wx
    return np.eye(3) + math.sin(th) / th * Wx + (1 - math.cos(th)) / th**2 * (Wx @ Wx)


def log_so3(R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    c = max(-1.0, min(1.0, (np.trace(R) - 1) / 2))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return v / 2
    if math.pi - th < 1e-6:  # near pi: from the symmetric part
        M = (R + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(M), 0, None))
        k = int(np.argmax(axis))
        axis = M[k] / max(axis[k], 1e-12)
        return axis / np.linalg.norm(axis) * th
    return v * th / (2 * math.sin(th))


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float, float]:
    """(translation error m, rotation angle error deg, |yaw error| deg) of an estimate."""
    dt = float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_true)[:3, 3]))
    dR = np.asarray(T_est)[:3, :3] @ np.asarray(T_true)[:3, :3].T
    ang = math.degrees(float(np.linalg.norm(log_so3(dR))))
    dyaw = (yaw_of(T_est) - yaw_of(T_true) + math.pi) % (2 * math.pi) - math.pi
    return dt, ang, abs(math.degrees(dyaw))


def perturb(T: np.ndarray, dx: float, dy: float, dyaw: float) -> np.ndarray:
    """T moved by (dx, dy) in world and turned by dyaw about world z at its own position."""
    out = np.asarray(T, dtype=np.float64).copy()
    out[:3, :3] = rot_z(dyaw) @ out[:3, :3]
    out[0, 3] += dx
    out[1, 3] += dy
    return out
