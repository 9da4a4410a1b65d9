"""The synthetic world: its geometry agrees with OpenCV SGBM, its ground truth with itself, its
ground-truth grid with the scene, and its camera effects with their settings."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stereogrid import geometry
from stereogrid.camera import SimSource, open_source
from stereogrid.camera.evaluate import sgbm_errors, textured_mask
from stereogrid.camera.rig import SourceError
from tests.camera.conftest import rectified_u8


@pytest.fixture(scope="module")
def office():
    return open_source("sim:office", seed=0)


def test_sgbm_agrees_with_ground_truth_disparity_on_textured_pixels(office):
    errs = []
    for i in (0, 9, 19):
        r = sgbm_errors(office[i])
        assert r["scored"] > 0.1 * r["pixels"], "too few textured pixels scored"
        errs.append(r["errors"])
    e = np.concatenate(errs)
    assert np.median(e) <= 0.5, f"SGBM median error {np.median(e):.3f} px"


def test_walls_are_textureless_and_the_coat_is_textured(office):
    pair = office[0]
    T_wl, _ = office.camera_poses(0)
    _, _, pid = office.scene.render(T_wl, office.rig.rectified_camera("left"), shade=False)
    labels = np.array(office.scene.labels)
    tex = textured_mask(pair.left)
    wall = np.isin(pid, np.flatnonzero(np.char.startswith(labels, "wall/")))
    coat = np.isin(pid, np.flatnonzero(np.char.startswith(labels, "coat/")))
    assert wall.sum() > 10_000 and coat.sum() > 500
    # away from the edges of other objects (erode the masks by the window)
    k = np.ones((9, 9), np.uint8)
    wall_in = cv2.erode(wall.astype(np.uint8), k).astype(bool)
    coat_in = cv2.erode(coat.astype(np.uint8), k).astype(bool)
    assert tex[wall_in].mean() < 0.05, "walls must be near-plain (the textureless failure mode)"
    assert tex[coat_in].mean() > 0.8, "the coat must be strongly textured"


def _reproject(src, pair):
    """Left GT depth carried into the right camera: (predicted right depth, sampled right depth)."""
    rig = src.rig
    H, W = pair.left.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = pair.gt.depth_left.astype(np.float64)
    ok = np.isfinite(z)
    X = (u - rig.cx) / rig.fx * z
    Y = (v - rig.cy) / rig.fy * z
    right = rig.rectified_camera("right")
    ur = right.fx * (X - rig.baseline_m) / z + right.cx
    vr = right.fy * Y / z + right.cy
    ok &= (ur >= 0) & (ur <= W - 1) & (vr >= 0) & (vr <= H - 1)
    # bilinear sample of the right depth (NaN where a neighbour has no surface)
    zr = cv2.remap(
        pair.gt.depth_right,
        ur.astype(np.float32),
        vr.astype(np.float32),
        cv2.INTER_LINEAR,
        borderValue=np.nan,
    )
    return z[ok], zr[ok], pair.gt.disparity_left[ok], (u - ur)[ok]


@pytest.mark.parametrize("shift", [0.0, 0.75])
def test_ground_truth_depth_reprojects_between_the_cameras(shift):
    src = SimSource(scene="office", width=320, height=240, frames=3, vertical_shift_px=shift)
    for i in range(len(src)):
        pair = src[i]
        z, zr, disp, du = _reproject(src, pair)
        rel = np.abs(zr - z) / z
        # the same surface point: depths agree except at occlusions and at depth edges
        assert np.mean(rel < 0.01) > 0.9
        assert np.nanmedian(rel) < 2e-4
        # and the disparity map is fx·B/z: left u − right u
        np.testing.assert_allclose(disp, du, rtol=1e-4, atol=1e-4)


def test_right_disparity_points_back_to_the_left_pixel():
    src = SimSource(scene="office", width=320, height=240, frames=1)
    gt = src[0].gt
    H, W = gt.disparity_right.shape
    v, u = np.mgrid[0:H, 0:W]
    d = gt.disparity_right
    ul = np.rint(u + d)
    ok = np.isfinite(d) & (ul >= 0) & (ul < W)
    dl = gt.disparity_left[v[ok], ul[ok].astype(int)]
    assert np.mean(np.abs(dl - d[ok]) < 0.05 * d[ok] + 0.05) > 0.9


def test_ground_truth_grid_holds_the_floor_and_the_furniture(office):
    scene = office.scene
    cell = 0.05
    origin = np.array([0.0, 0.0, 0.0])
    dims = (120, 120, 40)
    occ, free, vis = scene.ground_truth_grid(origin, cell, dims, scale=0.25)
    assert occ.shape == dims == free.shape == vis.shape
    # the floor at z = 0: the bottom layer is occupied wherever no furniture base covers it
    assert occ[:, :, 0].mean() > 0.9
    assert not occ[60, 20, 5:20].any()  # open air in the middle of the room
    # furniture where the scene puts it
    for name in (
        "chair_1",
        "chair_2",
        "table",
        "cabinet_open",
        "cabinet_closed",
        "cabinet_open_coat",
    ):
        lo, hi = scene.object_bounds(name)
        a = np.clip(np.floor((lo - origin) / cell).astype(int), 0, np.array(dims) - 1)
        b = np.clip(np.ceil((hi - origin) / cell).astype(int), 1, np.array(dims))
        assert occ[a[0] : b[0], a[1] : b[1], max(a[2], 1) : b[2]].any(), name
    # the table top at 1.05 m (cell layer 21 spans 1.05..1.10) over its footprint
    i0, i1 = int(3.3 / cell), int(3.9 / cell)
    j0, j1 = int(4.6 / cell), int(5.1 / cell)
    assert occ[i0:i1, j0:j1, 20:22].any(axis=2).all()
    # a GridSpec-like object gives the same grid
    from types import SimpleNamespace

    spec = SimpleNamespace(origin=(0.0, 0.0, 0.0), cell_size=cell, dims=dims)
    np.testing.assert_array_equal(scene.occupied(spec), occ)
    # free and visible: free space is seen space without surfaces
    assert not (free & occ).any() and not (free & ~vis).any()
    assert free[60, 60, 10]  # the air in front of the cameras was seen
    assert not vis[:, :5, 20:].any()  # behind the cameras (south wall at y < 0.25, high up) unseen
    assert vis.sum() > free.sum() > 0.2 * vis.sum()


def test_seed_decides_everything_and_placement_error_is_small():
    a = SimSource(scene="office", width=96, height=72, frames=4, seed=3)
    b = SimSource(scene="office", width=96, height=72, frames=4, seed=3)
    c = SimSource(scene="office", width=96, height=72, frames=4, seed=4)
    pa, pb, pc = a[2], b[2], c[2]
    assert (pa.left == pb.left).all() and (pa.right == pb.right).all()
    assert not (pa.left == pc.left).all()
    np.testing.assert_array_equal(pa.T_world_rig_truth, pb.T_world_rig_truth)
    for i in range(len(a)):
        odo, truth = a.poses_odometry[i], a.poses_truth[i]
        dt = np.linalg.norm(truth[:2, 3] - odo[:2, 3])
        dr = math.degrees(geometry.rotation_angle(odo[:3, :3].T @ truth[:3, :3]))
        assert 0 < dt <= 0.0101 and 0 < dr <= 1.05
        assert truth[2, 3] == pytest.approx(1.25)


def test_office_rig_matches_the_report():
    src = SimSource(scene="office", frames=20, width=64, height=48)
    rig = src.rig
    assert (
        len(src) == 20
        and rig.baseline_m == pytest.approx(0.156)
        and rig.hfov_deg == pytest.approx(60, abs=0.01)
    )
    tilt = math.degrees(math.asin(-rig.T_rig_left[2, 2]))
    assert tilt == pytest.approx(14.0)
    xy = np.array([T[:2, 3] for T in src.poses_odometry])
    steps = np.unique(np.round(np.diff(np.unique(xy[:, 0])), 6))
    assert steps.tolist() == [0.5]
    yaws = {round(math.degrees(math.atan2(T[1, 0], T[0, 0])), 6) for T in src.poses_odometry}
    assert yaws == {90.0}  # parallel view directions
    full = SimSource(scene="office")
    assert (full.rig.width, full.rig.height) == (640, 480)


def test_lab_poses_are_level_low_and_look_every_way():
    src = SimSource(scene="lab", width=64, height=48)
    assert len(src) == 59
    assert src.rig.T_rig_left[2, 2] == pytest.approx(0.0, abs=1e-12)  # level
    assert all(T[2, 3] == pytest.approx(0.75) for T in src.poses_odometry)
    yaws = {round(math.degrees(math.atan2(T[1, 0], T[0, 0]))) % 360 for T in src.poses_odometry}
    assert {90, 135, 180, 270} <= yaws and len(yaws) >= 6
    pair = src[5]
    assert np.isfinite(pair.gt.depth_left).mean() > 0.99


def test_moving_variant_moves_one_object():
    src = open_source("sim:office_moving", width=96, height=72)
    b0 = src.scene_at(0).object_bounds("chair_2")
    b1 = src.scene_at(len(src) - 1).object_bounds("chair_2")
    assert np.linalg.norm(b0.mean(axis=0) - b1.mean(axis=0)) > 1.0
    np.testing.assert_allclose(
        src.scene_at(0).object_bounds("table"), src.scene_at(len(src) - 1).object_bounds("table")
    )
    # src.scene is the world at the last frame
    np.testing.assert_allclose(src.scene.object_bounds("chair_2"), b1)
    occ0 = src.scene_at(0).occupied((0, 0, 0), 0.1, (60, 60, 20))
    occ1 = src.scene_at(len(src) - 1).occupied((0, 0, 0), 0.1, (60, 60, 20))
    changed = occ0 ^ occ1
    lo = np.minimum(b0[0], b1[0]) - 0.1
    hi = np.maximum(b0[1], b1[1]) + 0.1
    idx = np.argwhere(changed)
    centres = (idx + 0.5) * 0.1
    assert len(idx) > 20 and ((centres >= lo) & (centres <= hi)).all()


def test_fisheye_variant_gives_raw_images_that_rectify_to_the_pinhole_view():
    kw = dict(
        width=160, height=120, frames=1, noise_sigma=0.0, gain_difference=0.0, offset_difference=0.0
    )
    fe = open_source("sim:office_fisheye", vignetting=0.0, **kw)
    assert not fe.rig.rectified and fe.rig.left_model.model == "equidistant"
    pair = fe[0]
    assert pair.gt.disparity_left is None and np.isfinite(pair.gt.depth_left).mean() > 0.99
    ref = open_source("sim:office", **kw)[0]
    left, _ = rectified_u8(fe.rig, pair)
    a = left[4:-4, 4:-4].astype(float)
    b = ref.left[4:-4, 4:-4].astype(float)
    assert np.median(np.abs(a - b)) < 3.0
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.95
    # the rectified ground truth of the raw rig is the pinhole rig's ground truth
    rect = fe.rectified_truth(0)
    np.testing.assert_allclose(
        rect.disparity_left, ref.gt.disparity_left, rtol=1e-6, equal_nan=True
    )
    poly = open_source("sim:office", fisheye="polynomial", fisheye_hfov_deg=120, **kw)
    assert (
        poly.rig.left_model.model == "flatfish"
        and poly.rig.left_model.hfov_deg == pytest.approx(120, abs=1)
    )
    vig = open_source("sim:office_fisheye", **kw)[0]
    assert vig.left[:8, :8].mean() < pair.left[:8, :8].mean()  # vignetting darkens the corners


def test_camera_effects_follow_their_settings():
    clean = SimSource(
        scene="office",
        width=96,
        height=72,
        frames=1,
        noise_sigma=0.0,
        gain_difference=0.0,
        offset_difference=0.0,
    )
    noisy = SimSource(
        scene="office",
        width=96,
        height=72,
        frames=1,
        noise_sigma=2.0,
        gain_difference=0.0,
        offset_difference=0.0,
    )
    d = noisy[0].left.astype(float) - clean[0].left.astype(float)
    assert 1.7 < d.std() < 2.3
    gain = SimSource(
        scene="office",
        width=96,
        height=72,
        frames=1,
        seed=1,
        noise_sigma=0.0,
        gain_difference=0.2,
        offset_difference=20.0,
    )
    assert gain.gain[1] != 1.0 and gain.offset[1] != 0.0
    pair = gain[0]
    # right = gain · left-like radiance + offset: the means differ by more than the scene change does
    assert abs(pair.right.mean() - clean[0].right.mean()) > 2.0


def test_bad_sim_requests_are_refused():
    with pytest.raises(SourceError, match="unknown"):
        open_source("sim:garage")
    with pytest.raises(SourceError, match="unknown"):
        open_source("sim:office", colour=True)
    with pytest.raises(SourceError, match="too small"):
        open_source("sim:office", width=4, height=3)
    with pytest.raises(IndexError):
        SimSource(scene="office", width=32, height=24, frames=2)[2]


@pytest.mark.parametrize("scene", ["office", "lab"])
def test_every_camera_stands_in_free_space_with_room_to_see(scene):
    from stereogrid.camera import _kernels as K

    src = SimSource(scene=scene, width=80, height=60)
    p = src.scene.prims
    for i in range(len(src)):
        for T in src.camera_poses(i):
            c = T[:3, 3]
            local = np.einsum(
                "nji,nj->ni", p[:, K.R00 : K.R00 + 9].reshape(-1, 3, 3), c - p[:, K.CX : K.CZ + 1]
            )
            inside = np.all(np.abs(local) <= p[:, K.HX : K.HZ + 1] + 0.1, axis=1)
            assert not inside.any(), (
                f"{scene} pose {i}: camera within 10 cm of {src.scene.labels[int(np.argmax(inside))]}"
            )
        z, _, _ = src.scene.render(
            src.camera_poses(i)[0], src.rig.rectified_camera("left"), shade=False
        )
        assert np.isfinite(z).all() and np.nanmin(z) > 0.3


def test_rendering_stays_fast(office):
    """A loose guard (the machine is shared): `stereogrid bench sim` measures the 0.5 s budget."""
    import time

    office[0]
    t = time.perf_counter()
    office.render_pair(1)
    assert time.perf_counter() - t < 2.5


def test_supersampling_softens_edges_and_keeps_the_truth():
    kw = dict(scene="office", width=96, height=72, frames=1, noise_sigma=0.0)
    one = SimSource(**kw)[0]
    three = SimSource(supersample=3, **kw)[0]
    # ground truth is that of the pixel centre either way
    np.testing.assert_allclose(three.gt.depth_left, one.gt.depth_left, rtol=1e-6, equal_nan=True)
    d = np.abs(three.left.astype(int) - one.left.astype(int))
    assert np.median(d) <= 2 and d.max() > 10  # the same image, except at edges
    with pytest.raises(SourceError, match="odd"):
        SimSource(supersample=2, **kw)


def test_the_textured_carpet_shows_on_the_floor_and_changes_nothing_else():
    kw = dict(scene="office", frames=1, noise_sigma=0.0)  # 640 x 480, the pixel size it is for
    weak = SimSource(**kw)[0]
    textured = SimSource(carpet="textured", **kw)[0]
    # the same geometry and truth
    np.testing.assert_array_equal(textured.gt.depth_left, weak.gt.depth_left)
    rows = slice(360, None)  # the bottom quarter is floor

    def texture(img):  # mean |horizontal step|: the pattern, not the light's gradient
        return np.abs(np.diff(img[rows].astype(float), axis=1)).mean()

    assert texture(textured.left) > 2 * texture(weak.left)
    upper = slice(0, 160)  # walls, cabinets: no floor
    np.testing.assert_array_equal(textured.left[upper], weak.left[upper])
    with pytest.raises(SourceError, match="carpet"):
        SimSource(carpet="shag", **kw)


# ----------------------------------------------------------------------- odometry drift

DRIFT = "sim:office_moving?odometry_drift_fraction={f}&odometry_drift_deg_per_m={k}"


def _drift(f, k, **options):
    return open_source(DRIFT.format(f=f, k=k), seed=3, width=64, height=48, **options)


def _yaw_err(a, b):
    return math.degrees(
        (geometry.yaw_of(a) - geometry.yaw_of(b) + math.pi) % (2 * math.pi) - math.pi
    )


def test_zero_drift_leaves_the_odometry_as_it_was_and_exact_without_placement_error():
    plain = open_source("sim:office_moving", seed=3, width=64, height=48)
    off = _drift(0, 0)
    for a, b in zip(plain.poses_odometry, off.poses_odometry, strict=True):
        assert np.array_equal(a, b)
    exact = _drift(0, 0, placement_error_m=0.0, placement_error_deg=0.0)
    for a, b in zip(exact.poses_odometry, exact.poses_truth, strict=True):
        assert np.array_equal(a, b)


def test_drift_grows_with_distance_as_specified():
    kw = dict(placement_error_m=0.0, placement_error_deg=0.0)
    s = _drift(0.02, 0, **kw)
    assert s.distance_m[-1] > 14.0  # the 20-pose route: 4 rows of 2 m and 3 returns of 2.06 m
    for i, (o, t) in enumerate(zip(s.poses_odometry, s.poses_truth, strict=True)):
        # every office pose looks north, so the rig-frame drift direction is one world direction
        assert np.linalg.norm(o[:3, 3] - t[:3, 3]) == pytest.approx(
            0.02 * s.distance_m[i], abs=1e-9
        )
        assert abs(_yaw_err(o, t)) < 1e-9
    s = _drift(0, 0.5, **kw)
    signs = set()
    for i, (o, t) in enumerate(zip(s.poses_odometry, s.poses_truth, strict=True)):
        e = _yaw_err(o, t)
        assert abs(e) == pytest.approx(0.5 * s.distance_m[i], abs=1e-9)
        signs.add(np.sign(e))
    assert signs - {0.0} in ({1.0}, {-1.0}), "one turning direction for the whole run"
    # both: the heading error turns later steps, so the position error outgrows 2 % of distance
    s = _drift(0.02, 0.5, **kw)
    end = np.linalg.norm(s.poses_odometry[-1][:3, 3] - s.poses_truth[-1][:3, 3])
    assert end > 0.02 * s.distance_m[-1]
    # the same seed drifts the same way; another seed another way; the truth never moves
    again = _drift(0.02, 0.5, **kw)
    assert all(
        np.array_equal(a, b) for a, b in zip(s.poses_odometry, again.poses_odometry, strict=True)
    )
    other = open_source(DRIFT.format(f=0.02, k=0.5), seed=4, width=64, height=48, **kw)
    assert not np.allclose(other.poses_odometry[-1], s.poses_odometry[-1])
    assert all(
        np.array_equal(a, b)
        for a, b in zip(s.poses_truth, _drift(0, 0, **kw).poses_truth, strict=True)
    )
    # frames carry the drifting odometry and the truth
    pair = s[5]
    assert np.array_equal(pair.T_world_rig, s.poses_odometry[5])
    assert np.array_equal(pair.T_world_rig_truth, s.poses_truth[5])


@pytest.mark.parametrize(
    "spec", [DRIFT.format(f=-0.01, k=0), DRIFT.format(f="nan", k=0), DRIFT.format(f=0, k="inf"),
             DRIFT.format(f=0, k=-1), DRIFT.format(f="lots", k=0), "sim:office?frames"],
)  # fmt: skip
def test_bad_drift_settings_are_refused_with_a_sentence(spec):
    with pytest.raises(SourceError, match=r"odometry_drift|NAME=VALUE"):
        open_source(spec, width=64, height=48)
