"""Rigid transforms: inverses, frames, rotations and quaternions against their plain formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid import geometry as g


def _random_rotation(rng) -> np.ndarray:
    return (
        g.rot_z(rng.uniform(-np.pi, np.pi))
        @ g.rot_y(rng.uniform(-1.5, 1.5))
        @ g.rot_x(rng.uniform(-np.pi, np.pi))
    )


def _shepperd(R):
    """(w, x, y, z), w >= 0, of a rotation matrix: the plain formula (trace branch)."""
    w = math.sqrt(max(0.0, 1.0 + np.trace(R))) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return np.array([w, x, y, z])


def test_inverse_and_composition():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = g.transform(_random_rotation(rng), rng.normal(size=3))
        np.testing.assert_allclose(g.invert(T) @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(g.invert(T), np.linalg.inv(T), atol=1e-12)
        assert g.is_rigid(T) and g.is_rigid(g.invert(T))


def test_rig_pose_and_camera_mount():
    T = g.rig_pose(1.0, 2.0, 0.5, yaw=math.pi / 2)
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [1.0, 3.0, 0.5, 1], atol=1e-12)  # x -> world y
    T = g.rig_pose(0, 0, 0, yaw=0.3, pitch=0.2, roll=0.1)
    np.testing.assert_allclose(T[:3, :3], g.rot_z(0.3) @ g.rot_y(0.2) @ g.rot_x(0.1))
    assert g.yaw_of(T) == pytest.approx(0.3, abs=1e-12)
    C = g.camera_in_rig(math.radians(14))
    # the optical axis (camera z) points forward and 14 degrees down; camera x (right) is rig -y
    assert C[0, 2] > 0 and C[2, 2] == pytest.approx(-math.sin(math.radians(14)))
    np.testing.assert_allclose(C[:3, 0], [0, -1, 0], atol=1e-12)


def test_quaternions_round_trip_and_follow_the_plain_formula():
    rng = np.random.default_rng(2)
    cases = [_random_rotation(rng) for _ in range(50)]
    cases += [np.eye(3), g.rot_x(math.pi), g.rot_y(math.pi), g.rot_z(math.pi), g.R_RIG_CAM]
    for R in cases:
        q = g.rotation_to_quaternion(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(g.quaternion_to_rotation(q), R, atol=1e-12)
        if q[0] > 0.1:  # the trace branch is well conditioned here
            np.testing.assert_allclose(q, _shepperd(R), atol=1e-12)
    # a quaternion is normalised first; a zero one has no rotation
    np.testing.assert_allclose(g.quaternion_to_rotation([2.0, 0, 0, 0]), np.eye(3))
    with pytest.raises(ValueError):
        g.quaternion_to_rotation([0.0, 0, 0, 0])


def test_rotation_vectors_and_angles():
    rng = np.random.default_rng(3)
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0, 3.0) / np.linalg.norm(w)
        R = g.rotation_from_vector(w)
        np.testing.assert_allclose(g.rotation_vector(R), w, atol=1e-10)
        assert g.rotation_angle(R) == pytest.approx(np.linalg.norm(w), abs=1e-10)
        # Rodrigues' formula
        th = np.linalg.norm(w)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / th
        np.testing.assert_allclose(R, np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K)
    assert g.rotation_angle(g.rot_x(math.pi)) == pytest.approx(math.pi)
    assert np.linalg.norm(g.rotation_vector(g.rot_y(math.pi))) == pytest.approx(math.pi)


def test_rigidity_checks_say_what_is_wrong():
    R = g.orthonormalize(g.rot_z(0.2) + 1e-3)
    assert g.is_rigid(g.transform(R)) and np.linalg.det(R) == pytest.approx(1.0)
    assert not g.is_rigid(np.diag([2.0, 1, 1, 1])) and not g.is_rigid(np.eye(3))
    with pytest.raises(ValueError, match="must be a 4 x 4 transform, got shape"):
        g.check_rigid(np.eye(3), "T_world_rig")
    with pytest.raises(ValueError, match="pose holds NaN"):
        g.check_rigid(np.full((4, 4), np.nan), "pose")
    with pytest.raises(ValueError, match="not orthonormal"):
        g.check_rigid(np.diag([2.0, 1, 1, 1]))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        g.check_rigid(bad)
