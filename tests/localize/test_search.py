"""Registration on a synthetic room with exact geometry: search, refinement, covariance, global mode,
score surfaces, and continuous localization with drifting odometry through the grid's ray code."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from stereogrid.geometry import rig_pose
from stereogrid.grid import SensorModel
from stereogrid.localize import (
    ContinuousConfig,
    ContinuousLocalizer,
    FrameEvidence,
    LocalCloud,
    LocalGridConfig,
    MapPyramid,
    RefineConfig,
    errors,
    global_localize,
    perturb,
    refine_6dof,
    register,
    score_pose,
    score_surfaces,
    search_3dof,
)
from stereogrid.localize.evaluate import drifting_odometry
from stereogrid.localize.search import SearchConfig

from .world import SPEC, local_cloud_from_truth, room_evidence, room_occupancy

CELL = SPEC.cell_size


@pytest.fixture(scope="module")
def room():
    occ = room_occupancy()
    return occ, MapPyramid(SPEC, room_evidence(occ), map_id="room")


def test_register_recovers_pose_from_large_initial_errors(room):
    occ, pyr = room
    rng = np.random.default_rng(0)
    for k in range(6):
        T = rig_pose(*rng.uniform(1.6, 3.2, 2), 0.6, yaw=rng.uniform(-math.pi, math.pi))
        cloud = local_cloud_from_truth(occ, T, noise=0.01, seed=k)
        guess = perturb(T, *rng.uniform(-0.5, 0.5, 2), math.radians(rng.uniform(-20, 20)))
        reg = register(pyr, cloud, guess, window_m=0.5, window_deg=20.0)
        dt, dang, _ = errors(reg.pose, T)
        assert reg.converged
        assert dt < 0.5 * CELL and dang < 0.25, (k, dt, dang)
        # the search alone is within a cell and a yaw step; refinement improves on it
        ds, dsang, _ = errors(reg.search.pose, T)
        assert ds <= 1.5 * CELL and dsang <= reg.search.yaw_step_deg + 1e-6
        assert dt <= ds + 1e-9
        assert reg.search.leaves < reg.search.rotations * (2 * reg.search.window_cells + 1) ** 2


def test_without_floor_drops_the_occupied_samples_near_the_plane_only():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, (500, 3))
    kinds = rng.integers(0, 2, 500).astype(np.int8)
    cloud = LocalCloud(pts, kinds, rng.uniform(0.5, 1.5, 500))
    T = rig_pose(1.0, 2.0, 0.6, yaw=0.4)
    out = cloud.without_floor(T, 0.1, 0.05)
    zw = pts @ T[:3, :3].T[:, 2] + T[2, 3]
    want = (kinds == 0) | (np.abs(zw - 0.1) > 0.05)  # naive: free samples stay
    np.testing.assert_array_equal(out.points, pts[want])
    np.testing.assert_array_equal(out.kinds, kinds[want])
    np.testing.assert_array_equal(out.weights, cloud.weights[want])
    assert 0 < want.sum() < len(pts)


def _blotches(shape, seed, cells=4):
    """bool (nx, ny): a smooth random field thresholded at its median (blobs ~cells wide)."""
    rng = np.random.default_rng(seed)
    coarse = rng.normal(size=(shape[0] // cells + 2, shape[1] // cells + 2))
    field = np.kron(coarse, np.ones((cells, cells)))[: shape[0], : shape[1]]
    return field > np.median(field)


def test_a_patchy_floor_filling_the_samples_is_left_out_with_floor_z(room):
    """A textured floor gets evidence in patches that differ between the map and the local grid
    (other texture, other view); such a floor fills the samples, its patches pull x and y
    about, and it says nothing true about x, y and yaw. With floor_z_m the search and the
    refinement use the rest."""
    occ = room[0].copy()
    occ[:, :, 0] = _blotches(occ.shape[:2], seed=7)
    pyr = MapPyramid(SPEC, room_evidence(occ), map_id="patchy floor")
    T = rig_pose(2.4, 2.2, 0.6, yaw=0.3)
    local_occ = occ.copy()
    local_occ[:, :, 0] = _blotches(occ.shape[:2], seed=8)  # the local grid's own patches
    cloud = local_cloud_from_truth(local_occ, T, noise=0.005, seed=4)
    guess = perturb(T, 0.3, -0.25, math.radians(8))
    results = {}
    for name, floor in (("off", None), ("on", 0.0)):
        reg = register(pyr, cloud, guess, window_m=0.5, window_deg=20.0,
                       search=SearchConfig(max_occupied=150, floor_z_m=floor),
                       refine=RefineConfig(max_occupied=600, floor_z_m=floor))  # fmt: skip
        results[name] = errors(reg.pose, T)[:2]

    def good(dt, dang):
        return dt < 0.5 * CELL and dang < 0.25

    assert good(*results["on"]), results
    assert not good(*results["off"]), results  # the patches do mislead it
    with pytest.raises(ValueError, match="floor_band_m"):
        SearchConfig(floor_z_m=0.0, floor_band_m=0.0).validate()
    with pytest.raises(ValueError, match="floor_z_m"):
        RefineConfig(floor_z_m=float("nan")).validate()


def test_coarse_to_fine_search_agrees_with_the_single_search(room):
    occ, pyr = room
    rng = np.random.default_rng(4)
    for k in range(4):
        T = rig_pose(*rng.uniform(1.6, 3.2, 2), 0.6, yaw=rng.uniform(-math.pi, math.pi))
        cloud = local_cloud_from_truth(occ, T, noise=0.01, seed=10 + k)
        guess = perturb(T, *rng.uniform(-0.5, 0.5, 2), math.radians(rng.uniform(-20, 20)))
        c2f = search_3dof(pyr, cloud, guess, config=SearchConfig(coarse_level=1))
        one = search_3dof(pyr, cloud, guess, config=SearchConfig(coarse_level=0))
        assert c2f.leaf_level == 0 and c2f.rotations > one.rotations // 4
        ds, dang, _ = errors(c2f.pose, T)
        assert ds <= 1.5 * CELL and dang <= c2f.yaw_step_deg + 1e-6
        # the two lattices' optima differ by a cell at most; both refine to the truth
        assert errors(c2f.pose, one.pose)[0] <= 2 * CELL
        r = refine_6dof(pyr, cloud, c2f.pose, prior=guess)
        assert errors(r.pose, T)[0] < 0.5 * CELL and errors(r.pose, T)[1] < 0.25


def test_refinement_is_sub_cell_and_covariance_is_sane(room):
    occ, pyr = room
    T = rig_pose(2.4, 2.3, 0.6, yaw=0.7)
    cloud = local_cloud_from_truth(occ, T)
    start = T.copy()
    start[0, 3] += 0.4 * CELL
    start[1, 3] -= 0.3 * CELL
    r = refine_6dof(pyr, cloud, start)
    dt, dang, _ = errors(r.pose, T)
    assert dt < 0.1 * CELL and dang < 0.1
    assert r.score > score_pose(pyr, cloud, start, free_reward=False) - 1e-12
    cov = r.covariance
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T)
    w = np.linalg.eigvalsh(cov)
    assert (w > 0).all()
    # translation uncertainty well below a cell for an exact map
    assert math.sqrt(cov[0, 0]) < 0.2 * CELL and math.sqrt(cov[1, 1]) < 0.2 * CELL
    # the score is smooth below a cell: trilinear values change continuously with the pose
    s = [score_pose(pyr, cloud, perturb(T, d * CELL, 0, 0)) for d in np.linspace(-0.5, 0.5, 11)]
    assert max(abs(a - b) for a, b in itertools.pairwise(s)) < 0.05
    assert int(np.argmax(s)) in (4, 5, 6)


def test_wrong_map_region_scores_lower_and_does_not_converge_on_nothing(room):
    occ, pyr = room
    T = rig_pose(2.4, 2.3, 0.6, yaw=0.3)
    cloud = local_cloud_from_truth(occ, T)
    good = score_pose(pyr, cloud, T)
    assert good > 0.5
    assert score_pose(pyr, cloud, perturb(T, 0.6, -0.4, 0.5)) < good - 0.2
    # entirely outside the map: everything unknown, no agreement, no convergence
    far = rig_pose(50.0, 50.0, 0.6)
    r = refine_6dof(pyr, cloud, far)
    assert not r.converged and r.score == 0.0


def test_global_localize_finds_a_lost_robot(room):
    occ, pyr = room
    T = rig_pose(3.1, 1.7, 0.6, yaw=2.2)
    cloud = local_cloud_from_truth(occ, T, radius=2.6, noise=0.005)
    reg = global_localize(pyr, cloud, z=0.6)
    dt, dang, _ = errors(reg.pose, T)
    assert dt < CELL and dang < 0.5, (dt, dang)


def test_score_surfaces_peak_at_the_truth_on_every_level(room):
    occ, pyr = room
    T = rig_pose(2.4, 2.3, 0.6, yaw=-0.4)
    cloud = local_cloud_from_truth(occ, T)
    prior = perturb(T, 0.2, -0.1, 0.0)
    surfaces = score_surfaces(pyr, cloud, prior, window_m=0.5, levels=[0, 1, 2, 3])
    W = math.ceil(0.5 / CELL - 1e-9)
    for h, s in surfaces.items():
        n = -(-(2 * W + 1) // (1 << h))
        assert s.shape == (n, n)
        mx, my = np.unravel_index(np.argmax(s), s.shape)
        # the peak's offset (cells) is the truth's offset from the prior: (-0.2, +0.1) m
        off = (np.array([mx, my]) * (1 << h) + ((1 << h) - 1) / 2 - W) * CELL
        assert np.abs(off - np.array([-0.2, 0.1])).max() <= (1 << h) * CELL + 1e-9, (h, off)


def _stereo_like_frame(occ, T_true, T_placed, model, rng, n=1500):
    """Evidence as stereo would give it: rays from both cameras to visible surface cells within
    range, disparity from the depth, placed with T_placed (what the robot believes)."""
    baseline = model.baseline_m
    idx = np.argwhere(occ)
    pts = SPEC.cell_to_world(idx)
    rel = pts - T_true[:3, 3]
    fwd = T_true[:3, 0]
    depth = rel @ fwd
    ang = np.degrees(
        np.arccos(np.clip(depth / np.maximum(np.linalg.norm(rel, axis=1), 1e-9), -1, 1))
    )
    ok = (depth > 0.4) & (depth < 3.0) & (ang < 30)
    pick = rng.choice(np.flatnonzero(ok), size=min(n, int(ok.sum())), replace=False)
    p = pts[pick] + rng.normal(0, 0.003, (len(pick), 3))
    left = T_true[:3, 3]
    right = left - T_true[:3, 1] * baseline  # rig y is left: the right camera sits at -y
    disp = model.fb / depth[pick]
    M = T_placed @ np.linalg.inv(T_true)
    return FrameEvidence(
        p @ M[:3, :3].T + M[:3, 3], M[:3, :3] @ left + M[:3, 3], M[:3, :3] @ right + M[:3, 3],
        np.full(len(pick), 0.9), disp, T_placed,
    )  # fmt: skip


def test_continuous_localization_beats_drifting_odometry(room):
    occ, pyr = room
    model = SensorModel(focal_px=500.0, baseline_m=0.15, disparity_sigma_px=0.25, max_range_m=5.0)
    truth = [rig_pose(1.2 + 0.12 * k, 1.5 + 0.06 * k, 0.6, yaw=0.3 + 0.05 * k) for k in range(14)]
    odo = drifting_odometry(truth, scale_error=0.08, yaw_deg_per_m=6.0)
    # the filter told the odometry's error model (the default is 2 % and 0.5 deg/m)
    cfg = ContinuousConfig(
        window_m=0.2, window_deg=5.0, local=LocalGridConfig(frames=2, z_range=(-0.7, 0.7)),
        odom_sigma_frac=0.08, odom_sigma_deg_per_m=6.0,
    )  # fmt: skip
    loc = ContinuousLocalizer(pyr, model, cfg, initial=truth[0])
    rng = np.random.default_rng(3)
    worst, worst_odo, angles = 0.0, 0.0, []
    for T, To in zip(truth, odo, strict=True):
        est = loc.step(_stereo_like_frame(occ, T, To, model, rng))
        worst = max(worst, errors(est.pose, T)[0])
        worst_odo = max(worst_odo, errors(To, T)[0])
        angles.append(errors(est.pose, T)[1])
        assert est.converged
    # short rays (<= 3 m) in 5 cm cells: half a cell at 3 m is 0.5 deg
    assert max(angles) < 1.5 and float(np.mean(angles)) < 0.7
    assert max(errors(To, T)[1] for T, To in zip(truth, odo, strict=True)) > 5.0
    assert worst <= CELL
    assert worst_odo > 3 * CELL  # the odometry really drifted
    assert np.allclose(loc.correction() @ odo[-1], loc.history[-1].pose)


def test_continuous_filter_fuses_gates_a_slip_and_restarts(room):
    occ, pyr = room
    model = SensorModel(focal_px=500.0, baseline_m=0.15, disparity_sigma_px=0.25, max_range_m=5.0)
    truth = [rig_pose(1.2 + 0.12 * k, 1.5 + 0.06 * k, 0.6, yaw=0.3 + 0.05 * k) for k in range(10)]
    slip = np.eye(4)
    slip[:3, 3] = (0.12, -0.05, 0.0)  # the wheels slip 13 cm between frames 4 and 5
    odo = [T if k < 5 else slip @ T for k, T in enumerate(truth)]
    cfg = ContinuousConfig(window_m=0.2, window_deg=5.0, local=LocalGridConfig(z_range=(-0.7, 0.7)))
    loc = ContinuousLocalizer(pyr, model, cfg, initial=truth[0])
    rng = np.random.default_rng(5)
    for k, (T, To) in enumerate(zip(truth, odo, strict=True)):
        if k == 3:  # the prediction is less certain than the estimate, more so the farther
            P = loc.track_covariance
            near = loc.predict_covariance(loc.last_odometry @ rig_pose(0.05, 0, 0))
            far = loc.predict_covariance(loc.last_odometry @ rig_pose(0.5, 0, 0))
            assert np.trace(P) < np.trace(near) < np.trace(far)
        est = loc.step(_stereo_like_frame(occ, T, To, model, rng))
        assert np.isfinite(est.track_covariance).all()
        if k in (5, 6):  # out of the gate: propagated with odometry (which slipped)
            assert not est.converged and not est.fused
            assert np.allclose(est.pose, est.prior)
            assert errors(est.pose, T)[0] > 0.1
        else:  # fused, near the truth; the frame after max_gated restarts the track
            assert est.converged and est.fused, k
            assert errors(est.pose, T)[0] < CELL, k
            # the fused (x, y, yaw) block in the published covariance
            assert np.allclose(est.covariance[np.ix_([0, 1, 5], [0, 1, 5])], est.track_covariance)
    assert loc.gated == 0


def test_continuous_config_rejects_bad_filter_settings():
    for bad in (
        {"odom_sigma_frac": -0.1}, {"covariance_scale": 0.0}, {"gate": 0.0},
        {"max_gated": -1}, {"min_sigma_cells": float("nan")},
    ):  # fmt: skip
        with pytest.raises(ValueError):
            ContinuousConfig(**bad).validate()


def test_continuous_localizer_rejects_a_bad_initial_covariance(room):
    _, pyr = room
    with pytest.raises(ValueError, match="positive definite"):
        ContinuousLocalizer(pyr, SensorModel(500.0, 0.15), initial_covariance=-np.eye(3))
    with pytest.raises(ValueError, match="3 x 3"):
        ContinuousLocalizer(pyr, SensorModel(500.0, 0.15), initial_covariance=np.eye(6))


def test_continuous_localizer_refuses_an_empty_map():
    with pytest.raises(ValueError, match="empty"):
        ContinuousLocalizer(
            MapPyramid(SPEC, np.zeros(SPEC.dims, np.int16)), SensorModel(500.0, 0.15)
        )


def test_a_cloud_reaching_far_out_is_refused_not_a_crash(room):
    """Found by tests/properties: points 1e300 m out made the branch and bound's cell indices
    wrap (a segfault), points 1e8 m out asked for billions of headings (minutes, or an abort)."""
    from stereogrid.localize.search import MIN_YAW_STEP, _yaw_step

    occ, pyr = room
    T = rig_pose(2.0, 2.0, 0.6)
    near = local_cloud_from_truth(occ, T, noise=0.01, seed=0)
    for far in (1e300, -1e18, 1e8):
        pts = near.points.copy()
        pts[: len(pts) // 2 + 1, 0] = far
        cloud = LocalCloud(pts, near.kinds, near.weights)
        assert _yaw_step(cloud, CELL) >= MIN_YAW_STEP
        with pytest.raises(ValueError, match="a search covers at most"):
            register(pyr, cloud, T, window_m=0.5, window_deg=20.0)
    with pytest.raises(ValueError, match="a search covers at most"):
        register(pyr, near, rig_pose(1e12, 0.0, 0.6), window_m=0.5, window_deg=20.0)
