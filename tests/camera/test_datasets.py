"""Every real-data loader reproduces what its SOURCE.md states; every bad input gives its error."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereogrid.camera import (
    SimSource,
    SourceError,
    open_source,
    write_folder,
    write_pfm,
)
from tests.camera.conftest import rectified_u8


def _link(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.symlink_to(src.resolve())


def _orb_dy(a, b):
    orb = cv2.ORB_create(1500)
    k1, d1 = orb.detectAndCompute(a, None)
    k2, d2 = orb.detectAndCompute(b, None)
    m = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
    dy = np.array([k1[x.queryIdx].pt[1] - k2[x.trainIdx].pt[1] for x in m])
    dx = np.array([k1[x.queryIdx].pt[0] - k2[x.trainIdx].pt[0] for x in m])
    keep = np.abs(dy) < 30
    return np.median(np.abs(dy[keep])), np.median(dx[keep])


# ---------------------------------------------------------------------- KITTI odometry


def test_kitti_reads_calibration_images_and_poses(data_dir):
    src = open_source(f"kitti:{data_dir / 'kitti_odom_a'}")
    rig = src.rig
    assert len(src) == 51 and rig.rectified
    assert (rig.width, rig.height) == (1226, 370)
    assert rig.fx == pytest.approx(707.0912) and rig.fy == pytest.approx(707.0912)
    assert (rig.cx, rig.cy) == pytest.approx((601.8873, 183.1104))
    assert rig.baseline_m == pytest.approx(0.5372, abs=1e-4)
    first, last = src[0], src[50]
    assert first.left.dtype == np.uint8 and first.left.shape == (370, 1226)
    np.testing.assert_allclose(first.T_world_rig, np.eye(4), atol=1e-6)
    # ~1.2 m forward per frame, ~60 m in all; the world is z up with x forward
    t = last.T_world_rig[:3, 3]
    assert 50 < t[0] < 70 and abs(t[2]) < 5
    steps = [
        np.linalg.norm(src[i + 1].T_world_rig[:3, 3] - src[i].T_world_rig[:3, 3])
        for i in (0, 24, 48)
    ]
    assert all(0.9 < s < 1.5 for s in steps)
    dy, dx = _orb_dy(first.left, first.right)
    assert dy <= 1.2 and dx > 0  # rectified, left/right in the right order


def _kitti_copy(data_dir: Path, tmp: Path, n: int = 3) -> Path:
    src = data_dir / "kitti_odom_a"
    root = tmp / "kitti"
    for k in range(n):
        for cam in ("image_0", "image_1"):
            _link(src / cam / f"{k:06d}.png", root / cam / f"{k:06d}.png")
    shutil.copy(src / "calib.txt", root / "calib.txt")
    lines = (src / "poses.txt").read_text().splitlines()[:n]
    (root / "poses.txt").write_text("\n".join(lines))
    return root


def test_kitti_bad_inputs(data_dir, tmp_path):
    root = _kitti_copy(data_dir, tmp_path)
    assert len(open_source(f"kitti:{root}")) == 3
    # original KITTI calib.txt with prefixes works too
    lines = (root / "calib.txt").read_text().splitlines()
    (root / "calib.txt").write_text(f"P0: {lines[0]}\nP1: {lines[1]}\n")
    assert open_source(f"kitti:{root}").rig.baseline_m == pytest.approx(0.5372, abs=1e-4)
    # a pose count that differs from the frame count
    (root / "poses.txt").write_text(
        "\n".join((data_dir / "kitti_odom_a" / "poses.txt").read_text().splitlines()[:2])
    )
    with pytest.raises(SourceError, match="2 poses for 3 frames"):
        open_source(f"kitti:{root}")
    (root / "poses.txt").unlink()
    # left/right count mismatch
    (root / "image_1" / "000002.png").unlink()
    with pytest.raises(SourceError, match=r"3 images but .* has 2"):
        open_source(f"kitti:{root}")
    # left/right size mismatch
    cv2.imwrite(str(root / "image_1" / "000002.png"), np.zeros((100, 200), np.uint8))
    src = open_source(f"kitti:{root}")  # the first frame is fine
    with pytest.raises(SourceError, match="must match"):
        src[2]
    # unreadable image
    (root / "image_0" / "000002.png").unlink()
    (root / "image_0" / "000002.png").write_text("not a png")
    with pytest.raises(SourceError, match="not a readable image"):
        src[2]
    # calibration missing / malformed
    (root / "calib.txt").write_text("1 2 3\n")
    with pytest.raises(SourceError, match="P0 and P1"):
        open_source(f"kitti:{root}")
    (root / "calib.txt").unlink()
    with pytest.raises(SourceError, match="calibration file is missing"):
        open_source(f"kitti:{root}")
    with pytest.raises(SourceError, match="folder is missing"):
        open_source(f"kitti:{tmp_path / 'nowhere'}")


# ---------------------------------------------------------------------- KITTI 2015


def _kitti2015(tmp: Path, disp8: bool = False) -> Path:
    root = tmp / "kitti2015" / "training"
    rng = np.random.default_rng(0)
    for cam in ("image_2", "image_3"):
        (root / cam).mkdir(parents=True)
        for k in range(2):
            cv2.imwrite(
                str(root / cam / f"{k:06d}_10.png"),
                rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
            )
            cv2.imwrite(
                str(root / cam / f"{k:06d}_11.png"),
                rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
            )
    (root / "disp_occ_0").mkdir()
    (root / "calib_cam_to_cam").mkdir()
    for k in range(2):
        raw = np.zeros((30, 40), np.uint16)
        raw[5:25, 5:35] = 256 * (10 + k) + 128  # 10.5 / 11.5 px
        if disp8:
            raw = (raw // 256).astype(np.uint8)
        cv2.imwrite(str(root / "disp_occ_0" / f"{k:06d}_10.png"), raw)
        (root / "calib_cam_to_cam" / f"{k:06d}.txt").write_text(
            "P_rect_02: 721.5377 0 609.5593 44.85728 0 721.5377 172.854 0.2163791 0 0 1 0.002745884\n"
            "P_rect_03: 721.5377 0 609.5593 -339.5242 0 721.5377 172.854 2.199936 0 0 1 0.002729905\n"
        )
    return root.parent


def test_kitti2015_disparity_scale_and_unknowns(tmp_path):
    src = open_source(f"kitti2015:{_kitti2015(tmp_path)}")
    assert len(src) == 2  # only the *_10 frames
    baseline = (44.85728 + 339.5242) / 721.5377
    assert src.rig.fx == pytest.approx(721.5377) and src.rig.baseline_m == pytest.approx(baseline)
    gt = src[1].gt
    assert gt.disparity_left.dtype == np.float32
    assert np.nanmin(gt.disparity_left) == pytest.approx(11.5) and np.nanmax(
        gt.disparity_left
    ) == pytest.approx(11.5)
    assert np.isnan(gt.disparity_left[0, 0]) and np.isfinite(gt.disparity_left).sum() == 20 * 30
    assert np.nanmedian(gt.depth_left) == pytest.approx(721.5377 * baseline / 11.5, rel=1e-5)
    assert src[0].left.ndim == 2  # colour comes in as grey


def test_kitti2015_bad_inputs(tmp_path):
    root = _kitti2015(tmp_path / "a", disp8=True)
    with pytest.raises(SourceError, match="16-bit"):
        open_source(f"kitti2015:{root}")
    root = _kitti2015(tmp_path / "b")
    cv2.imwrite(
        str(root / "training" / "disp_occ_0" / "000001_10.png"), np.zeros((10, 10), np.uint16)
    )
    src = open_source(f"kitti2015:{root}")
    with pytest.raises(SourceError, match="disparity is 10×10"):
        src[1]
    (root / "training" / "calib_cam_to_cam" / "000000.txt").write_text("P_rect_02: 1 2 3\n")
    with pytest.raises(SourceError, match="12"):
        open_source(f"kitti2015:{root}")


# ---------------------------------------------------------------------- EuRoC


def test_euroc_raw_rig_baseline_poses_and_rectification(data_dir):
    src = open_source(f"euroc:{data_dir / 'euroc_v101_static'}")
    rig = src.rig
    assert len(src) == 15 and not rig.rectified
    assert rig.baseline_m == pytest.approx(0.1101, abs=2e-4)
    m = rig.left_model
    assert (m.width, m.height, m.model) == (752, 480, "radtan")
    assert (m.fx, m.fy, m.cx, m.cy) == pytest.approx((458.654, 457.296, 367.215, 248.375))
    assert m.params == pytest.approx((-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05))
    pair = src[0]
    assert pair.stamp_ns == 1403715274312143104 and pair.left.shape == (480, 752)
    # the parked MAV: positions vary < 1 cm; the optical axis ~22 degrees below the horizon
    ts = np.array([src[i].T_world_rig[:3, 3] for i in range(len(src))])
    assert np.ptp(ts, axis=0).max() < 0.01
    forward = pair.T_world_rig[:3, 0]
    assert 15 < math.degrees(-math.asin(forward[2])) < 30
    dy_raw, _ = _orb_dy(pair.left, pair.right)
    left, right = rectified_u8(rig, pair)
    dy, dx = _orb_dy(left, right)
    assert dy_raw > 5 and dy < 0.5 and dx > 0


def _euroc_copy(data_dir: Path, tmp: Path) -> Path:
    src = data_dir / "euroc_v101_static"
    root = tmp / "euroc"
    stamps = (src / "timestamps_ns.txt").read_text().split()[:4]
    for s in stamps:
        for cam in ("cam0", "cam1"):
            _link(src / cam / f"{s}.png", root / cam / f"{s}.png")
    for f in ("cam0_sensor.yaml", "cam1_sensor.yaml"):
        shutil.copy(src / f, root / f)
    lines = (src / "poses_T_W_cam0.txt").read_text().splitlines()
    (root / "poses_T_W_cam0.txt").write_text("\n".join(lines[:5]) + "\n")  # header + 4
    return root


def test_euroc_bad_inputs(data_dir, tmp_path):
    root = _euroc_copy(data_dir, tmp_path)
    assert len(open_source(f"euroc:{root}")) == 4
    lines = (root / "poses_T_W_cam0.txt").read_text().splitlines()
    (root / "poses_T_W_cam0.txt").write_text("\n".join(lines[:4]) + "\n")
    with pytest.raises(SourceError, match="3 poses for 4 frames"):
        open_source(f"euroc:{root}")
    (root / "poses_T_W_cam0.txt").unlink()
    text = (root / "cam1_sensor.yaml").read_text().replace("intrinsics:", "intrinsicz:")
    (root / "cam1_sensor.yaml").write_text(text)
    with pytest.raises(SourceError, match="malformed"):
        open_source(f"euroc:{root}")
    (root / "cam1_sensor.yaml").unlink()
    with pytest.raises(SourceError, match="sensor yaml of cam1 is missing"):
        open_source(f"euroc:{root}")


# ---------------------------------------------------------------------- Middlebury, motorcycle

MIDDLEBURY = {  # scene: (size, GT range, valid fraction) from SOURCE.md
    "tsukuba": ((384, 288), (5.0, 14.0), 0.79),
    "venus": ((434, 383), (3.0, 19.75), 1.00),
    "teddy": ((450, 375), (12.5, 52.75), 0.98),
    "cones": ((450, 375), (5.5, 55.0), 0.97),
}


@pytest.mark.parametrize("scene", list(MIDDLEBURY))
def test_middlebury_ground_truth_ranges(data_dir, scene):
    (w, h), (lo, hi), valid = MIDDLEBURY[scene]
    src = open_source(f"middlebury:{data_dir / 'middlebury_2001_2003' / scene}")
    assert len(src) == 1 and not src.rig.metric
    pair = src[0]
    d = pair.gt.disparity_left
    assert pair.left.shape == (h, w) == d.shape and pair.gt.depth_left is None
    assert np.nanmin(d) == pytest.approx(lo) and np.nanmax(d) == pytest.approx(hi)
    assert np.isfinite(d).mean() == pytest.approx(valid, abs=0.01)


def test_middlebury_formats_and_bad_inputs(data_dir, tmp_path):
    teddy = data_dir / "middlebury_2001_2003" / "teddy"
    mystery = tmp_path / "mystery"
    for f in ("im2.png", "im6.png", "disp2.png"):
        _link(teddy / f, mystery / f)
    with pytest.raises(SourceError, match=r"scale .* unknown"):
        open_source(f"middlebury:{mystery}")
    d = open_source(f"middlebury:{mystery}", disparity_scale=4)[0].gt.disparity_left
    assert np.nanmax(d) == pytest.approx(52.75)
    # Eval3 layout: im0/im1, PFM with inf = unknown, calib.txt
    ev = tmp_path / "eval3"
    _link(teddy / "im2.png", ev / "im0.png")
    _link(teddy / "im6.png", ev / "im1.png")
    disp = np.full((375, 450), 20.0, np.float32)
    disp[:10] = np.inf
    write_pfm(ev / "disp0GT.pfm", disp)
    (ev / "calib.txt").write_text(
        "cam0=[1000.5 0 220.0; 0 1000.5 180.0; 0 0 1]\ncam1=[1000.5 0 230.0; 0 1000.5 180.0; 0 0 1]\ndoffs=10.0\nbaseline=170.0\nwidth=450\nheight=375\n"
    )
    src = open_source(f"middlebury:{ev}")
    gt = src[0].gt
    assert np.isnan(gt.disparity_left[:10]).all() and (gt.disparity_left[10:] == 20).all()
    assert src.rig.fx == 1000.5 and src.rig.baseline_m == pytest.approx(0.17)
    assert np.nanmedian(gt.depth_left) == pytest.approx(1000.5 * 0.17 / 30.0)
    write_pfm(ev / "disp0GT.pfm", np.zeros((5, 5), np.float32))
    with pytest.raises(SourceError, match="disparity is 5×5"):
        src[0]
    (ev / "disp0GT.pfm").write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(SourceError, match="not a PFM"):
        src[0]
    with pytest.raises(SourceError, match="no Middlebury image pair"):
        open_source(f"middlebury:{tmp_path}")


def test_motorcycle_pair(tmp_path):
    src = open_source("motorcycle")
    pair = src[0]
    assert pair.left.shape == (500, 741) and pair.right.shape == (500, 741)
    assert src.rig.fx == pytest.approx(994.978) and src.rig.baseline_m == pytest.approx(0.193001)
    d = pair.gt.disparity_left
    assert 0.05 < np.isnan(d).mean() < 0.10 and np.nanmin(d) > 5 and np.nanmax(d) < 300
    z = pair.gt.depth_left
    assert 1.0 < np.nanmedian(z) < 10.0


# ---------------------------------------------------------------------- MYNT EYE


def test_mynteye_fisheye_pair(data_dir, tmp_path):
    root = data_dir / "fisheye_stereo_mynteye"
    src = open_source(f"mynteye:{root}")
    rig = src.rig
    assert len(src) == 1 and not rig.rectified and rig.left_model.model == "equidistant"
    assert (rig.left_model.fx, rig.left_model.cx) == pytest.approx((366.163, 380.573))
    assert rig.left_model.params == pytest.approx(
        (-0.020476443, -0.007108226, 0.002180580, -0.001192386)
    )
    assert rig.baseline_m == pytest.approx(0.12, abs=0.002)
    pair = src[0]
    assert pair.left.shape == (480, 752)
    left, right = rectified_u8(rig, pair)
    dy, dx = _orb_dy(left, right)
    assert dy < 0.75 and dx > 0
    bad = tmp_path / "mynt"
    for f in ("left_fisheye_img_0.png", "right_fisheye_img_0.png", "left_sensor_fisheye.yaml"):
        _link(root / f, bad / f)
    with pytest.raises(SourceError, match=r"right_sensor_fisheye\.yaml: sensor yaml is missing"):
        open_source(f"mynteye:{bad}")


# ---------------------------------------------------------------------- folder format


def test_folder_round_trip_from_the_sim(tmp_path):
    sim = SimSource(scene="office", width=64, height=48, frames=3, vertical_shift_px=0.75)
    write_folder(sim, tmp_path / "seq")
    src = open_source(f"folder:{tmp_path / 'seq'}")
    assert len(src) == 3 and src.rig.rectified
    assert src.rig.fx == pytest.approx(sim.rig.fx) and src.rig.vertical_shift_px == 0.75
    np.testing.assert_allclose(src.rig.T_rig_left, sim.rig.T_rig_left)
    for i in range(3):
        a, b = sim[i], src[i]
        assert (a.left == b.left).all() and (a.right == b.right).all() and a.stamp_ns == b.stamp_ns
        np.testing.assert_allclose(b.T_world_rig, a.T_world_rig, atol=1e-9)
        np.testing.assert_allclose(b.T_world_rig_truth, a.T_world_rig_truth, atol=1e-9)
        np.testing.assert_array_equal(b.gt.disparity_left, a.gt.disparity_left)
    raw = SimSource(scene="office_fisheye", width=64, height=48, frames=1)
    write_folder(raw, tmp_path / "raw")
    back = open_source(f"folder:{tmp_path / 'raw'}")
    assert not back.rig.rectified and back.rig.left_model == raw.rig.left_model


def test_folder_without_truth_reads_the_same_frames_and_no_ground_truth(tmp_path):
    sim = SimSource(scene="office", width=64, height=48, frames=2)
    write_folder(sim, tmp_path / "seq")
    src = open_source(f"folder:{tmp_path / 'seq'}")
    with_truth = src[1]
    src.truth = False
    without = src[1]
    assert with_truth.gt is not None and without.gt is None
    assert (without.left == with_truth.left).all() and (without.right == with_truth.right).all()
    np.testing.assert_array_equal(without.T_world_rig_truth, with_truth.T_world_rig_truth)
    src.truth = True
    assert src[1].gt is not None


def test_a_bad_truth_file_fails_at_open_whatever_the_flag(tmp_path):
    sim = SimSource(scene="office", width=64, height=48, frames=2)
    write_folder(sim, tmp_path / "seq")
    (tmp_path / "seq" / "gt" / "000000.npz").write_bytes(b"not a zip")
    with pytest.raises(SourceError, match=r"000000\.npz: not a readable \.npz"):
        open_source(f"folder:{tmp_path / 'seq'}")


def test_folder_bad_inputs(tmp_path):
    sim = SimSource(scene="office", width=64, height=48, frames=3)
    root = write_folder(sim, tmp_path / "seq")
    lines = (root / "poses.txt").read_text().splitlines()
    (root / "poses.txt").write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(SourceError, match="2 poses for 3 frames"):
        open_source(f"folder:{root}")
    (root / "poses.txt").write_text("\n".join([*lines[:2], "1 2 3"]) + "\n")
    with pytest.raises(SourceError, match="3 numbers, expected 12"):
        open_source(f"folder:{root}")
    (root / "poses.txt").unlink()
    (root / "stamps.txt").write_text("1\n2\n")
    with pytest.raises(SourceError, match="2 stamps for 3 frames"):
        open_source(f"folder:{root}")
    (root / "stamps.txt").unlink()
    (root / "right" / "000001.png").rename(root / "right" / "000009.png")
    with pytest.raises(SourceError, match="no right partner"):
        open_source(f"folder:{root}")
    (root / "right" / "000009.png").rename(root / "right" / "000001.png")
    cv2.imwrite(str(root / "left" / "000000.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(SourceError, match=r"the calibration says 64×48|must match"):
        open_source(f"folder:{root}")
    (root / "rig.yaml").write_text("width: 64\n")
    with pytest.raises(SourceError, match="malformed"):
        open_source(f"folder:{root}")
    (root / "rig.yaml").unlink()
    with pytest.raises(SourceError, match=r"rig\.yaml is missing"):
        open_source(f"folder:{root}")


def test_open_source_refuses_bad_specs(tmp_path):
    with pytest.raises(SourceError, match="unknown"):
        open_source("lidar:/x")
    with pytest.raises(SourceError, match="needs a path"):
        open_source("kitti:")
    with pytest.raises(SourceError, match="non-empty"):
        open_source("")
    with pytest.raises(SourceError, match="folder is missing"):
        open_source(f"euroc:{tmp_path / 'none'}")


def test_other_layouts_middlebury_2006_euroc_asl_kitti_times_and_data_prefix(data_dir, tmp_path):
    teddy = data_dir / "middlebury_2001_2003" / "teddy"
    m06 = tmp_path / "Aloe"
    _link(teddy / "im2.png", m06 / "view1.png")
    _link(teddy / "im6.png", m06 / "view5.png")
    raw = np.zeros((375, 450), np.uint8)
    raw[50:, :] = 40
    cv2.imwrite(str(m06 / "disp1.png"), raw)
    d = open_source(f"middlebury:{m06}")[0].gt.disparity_left
    assert np.nanmax(d) == 40.0 and np.isnan(d[:50]).all()  # 2005/2006: scale 1, 0 = unknown
    # the standard EuRoC (ASL) layout: mav0/cam0/data/*.png and mav0/cam0/sensor.yaml
    src = data_dir / "euroc_v101_static"
    asl = tmp_path / "V1_01" / "mav0"
    stamps = (src / "timestamps_ns.txt").read_text().split()[:2]
    for k in (0, 1):
        for s in stamps:
            _link(src / f"cam{k}" / f"{s}.png", asl / f"cam{k}" / "data" / f"{s}.png")
        _link(src / f"cam{k}_sensor.yaml", asl / f"cam{k}" / "sensor.yaml")
    e = open_source(f"euroc:{asl.parent}")
    assert (
        len(e) == 2
        and e.rig.baseline_m == pytest.approx(0.1101, abs=2e-4)
        and e[0].T_world_rig is None
    )
    # KITTI times.txt gives the stamps; a wrong count is refused
    root = _kitti_copy(data_dir, tmp_path)
    (root / "times.txt").write_text("0.0\n0.103\n0.207\n")
    k = open_source(f"kitti:{root}")
    assert [k[i].stamp_ns for i in range(3)] == [0, 103_000_000, 207_000_000]
    (root / "times.txt").write_text("0.0\n")
    with pytest.raises(SourceError, match="1 times for 3 frames"):
        open_source(f"kitti:{root}")
    # data:NAME stands for the shared data folder
    assert len(open_source("middlebury:data:middlebury_2001_2003/cones")) == 1
