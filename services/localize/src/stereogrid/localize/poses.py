"""Pose errors and perturbations for localization (numpy, 4 x 4; the transforms themselves are
stereogrid.geometry's)."""

from __future__ import annotations

import math

import numpy as np

from stereogrid.geometry import rot_z, rotation_vector, yaw_of


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float, float]:
    """(translation error m, rotation angle error deg, |yaw error| deg) of an estimate."""
    dt = float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_true)[:3, 3]))
    dR = np.asarray(T_est)[:3, :3] @ np.asarray(T_true)[:3, :3].T
    ang = math.degrees(float(np.linalg.norm(rotation_vector(dR))))
    dyaw = (yaw_of(T_est) - yaw_of(T_true) + math.pi) % (2 * math.pi) - math.pi
    return dt, ang, abs(math.degrees(dyaw))


def perturb(T: np.ndarray, dx: float, dy: float, dyaw: float) -> np.ndarray:
    """T moved by (dx, dy) in world and turned by dyaw about world z at its own position."""
    out = np.asarray(T, dtype=np.float64).copy()
    out[:3, :3] = rot_z(dyaw) @ out[:3, :3]
    out[0, 3] += dx
    out[1, 3] += dy
    return out
