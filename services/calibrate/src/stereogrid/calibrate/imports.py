"""Calibrations made elsewhere, as the same Calibration: KITTI projection matrices, ASL/EuRoC
sensor yamls (radial-tangential or equidistant = Kannala-Brandt), OCamCalib polynomial files,
the sensor_msgs/CameraInfo topics of a ROS 2 bag.

The file readers of stereogrid.camera.datasets are reused; what they raise (SourceError) is turned
into CalibrationError with the same text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereogrid import geometry
from stereogrid.calibrate.calibration import Calibration, rig_from_cameras
from stereogrid.calibrate.errors import CalibrationError
from stereogrid.camera import datasets
from stereogrid.camera.rig import SourceError
from stereogrid.geometry import CameraModel, StereoRig


def import_kitti(
    calib_path: str | Path, width: int, height: int, rig_id: str = "kitti"
) -> Calibration:
    """KITTI odometry calib.txt (P0 and P1, with or without their prefixes): rectified already."""
    path = Path(calib_path)
    try:
        P0, P1 = datasets._kitti_calib(path)
    except SourceError as exc:
        raise CalibrationError(str(exc)) from None
    fx, fy, cx, cy = P0[0, 0], P0[1, 1], P0[0, 2], P0[1, 2]
    if not fx > 0 or not P1[0, 0] > 0:
        raise CalibrationError(f"{path}: P0 or P1 has a non-positive focal length")
    baseline = -(P1[0, 3] - P0[0, 3]) / P1[0, 0]
    if not baseline > 0:
        raise CalibrationError(
            f"{path}: P1 puts the right camera {baseline:.4f} m along x; expected > 0"
        )
    if abs(P1[1, 2] - cy) > 1e-6 or abs(P1[0, 0] - fx) > 1e-6:
        raise CalibrationError(
            f"{path}: P0 and P1 differ in more than the baseline; not a rectified pair"
        )
    rig = StereoRig(
        int(width),
        int(height),
        float(fx),
        float(fy),
        float(cx),
        float(cy),
        float(baseline),
        T_rig_left=geometry.transform(geometry.R_RIG_CAM),
        rectified=True,
        rig_id=rig_id,
        calibration_id=f"{rig_id}_kitti_import",
        method="kitti_import",
    )
    return Calibration(rig, "kitti_import", {}, {"source": str(path)})


def import_asl(
    left_yaml: str | Path,
    right_yaml: str | Path,
    *,
    hfov_deg: float | None = None,
    rig_id: str = "rig",
) -> Calibration:
    """Two ASL sensor yamls (EuRoC radial-tangential, Kimera/MYNT EYE equidistant): lenses and
    T_BS extrinsics; rectified by rotation, keeping hfov_deg across the width."""
    try:
        m0, T_B0 = datasets.read_asl_yaml(Path(left_yaml))
        m1, T_B1 = datasets.read_asl_yaml(Path(right_yaml))
    except SourceError as exc:
        raise CalibrationError(str(exc)) from None
    T_lr = geometry.invert(T_B0) @ T_B1
    method = f"asl_{m0.model}_import"
    rig = rig_from_cameras(m0, m1, T_lr, hfov_deg=hfov_deg, rig_id=rig_id, method=method)
    return Calibration(rig, method, {}, {"left": str(left_yaml), "right": str(right_yaml)})


def import_ros2bag(
    bag: str | Path, left: str, right: str, *, rectified="auto", **topics
) -> Calibration:
    """The stereo calibration a ROS 2 bag's camera_info topics carry, beside the image topics
    `left` and `right` (or left_info=, right_info=): stereogrid.camera.ros2bag's reading of it,
    a rectified rig from the P matrices or a raw rig from K, D and R/P."""
    from stereogrid.camera import ros2bag

    try:
        src = ros2bag.ros2bag(bag, left=left, right=right, rectified=rectified, **topics)
    except SourceError as exc:
        raise CalibrationError(str(exc)) from None
    return Calibration(src.rig, "camera_info_import", {}, {"source": str(bag), **src.topics})


# ------------------------------------------------------------------------------ OCamCalib


@dataclass
class OCamModel:
    """Scaramuzza's omnidirectional model (OCamCalib calib_results.txt).

    A pixel (row, col) maps to sensor coordinates by the affine [c d; e 1] about the centre; a
    sensor point (x, y) at radius rho has the ray (x, y, pol(rho)) in OCamCalib's frame, whose
    z points out of the lens backwards. `invpol` maps the angle back to rho (world2cam).
    """

    pol: np.ndarray  # a0, a1, ..., a_n (cam2world)
    invpol: np.ndarray  # world2cam
    centre_row: float
    centre_col: float
    c: float
    d: float
    e: float
    height: int
    width: int

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit rays in the OpenCV camera frame (x right, y down, z forward) for pixels (u=col, v=row)."""
        dr = np.asarray(v, dtype=np.float64) - self.centre_row
        dc = np.asarray(u, dtype=np.float64) - self.centre_col
        inv_det = 1.0 / (self.c - self.d * self.e)
        xr = inv_det * (dr - self.d * dc)
        yc = inv_det * (-self.e * dr + self.c * dc)
        rho = np.hypot(xr, yc)
        z = np.polyval(self.pol[::-1], rho)
        # OCamCalib: x along rows, y along columns, z = pol(rho) (negative: forward is -z)
        ray = np.stack([yc, xr, -z], axis=-1)
        return ray / np.linalg.norm(ray, axis=-1, keepdims=True)


def read_ocamcalib(path: str | Path) -> OCamModel:
    path = Path(path)
    if not path.exists():
        raise CalibrationError(f"{path}: OCamCalib file is missing")
    lines = [
        ln.strip()
        for ln in path.read_text().splitlines()
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if len(lines) < 5:
        raise CalibrationError(
            f"{path}: {len(lines)} value lines; an OCamCalib file has 5 (pol, invpol, centre, affine, size)"
        )
    try:
        vals = [[float(v) for v in ln.split()] for ln in lines[:5]]
    except ValueError:
        raise CalibrationError(f"{path}: holds something that is not a number") from None
    pol, inv = vals[0], vals[1]
    if int(pol[0]) != len(pol) - 1 or int(inv[0]) != len(inv) - 1:
        raise CalibrationError(f"{path}: a polynomial's length does not match its count")
    if len(vals[2]) != 2 or len(vals[3]) != 3 or len(vals[4]) != 2:
        raise CalibrationError(f"{path}: centre (2), affine (3) or size (2) has the wrong count")
    return OCamModel(
        np.array(pol[1:]),
        np.array(inv[1:]),
        vals[2][0],
        vals[2][1],
        *vals[3],
        int(vals[4][0]),
        int(vals[4][1]),
    )


def import_ocamcalib(
    path: str | Path, max_angle_deg: float = 95.0
) -> tuple[CameraModel, float, OCamModel]:
    """An OCamCalib camera as a Kannala-Brandt CameraModel fitted to it: (model, rms px of the fit
    over the image, the OCam model). The fit spans rays up to max_angle_deg off the axis."""
    oc = read_ocamcalib(path)
    if abs(oc.d) > 1e-3 or abs(oc.e) > 1e-3:
        raise CalibrationError(
            f"{path}: affine terms d={oc.d}, e={oc.e} are not supported (only a pure aspect c)"
        )
    # sample pixels on a grid, their rays, and fit theta_d = theta (1 + k1 t^2 + ...) * f to rho
    u, v = np.meshgrid(np.linspace(0, oc.width - 1, 80), np.linspace(0, oc.height - 1, 60))
    rays = oc.rays(u.ravel(), v.ravel())
    theta = np.arccos(np.clip(rays[:, 2], -1, 1))
    keep = theta < math.radians(max_angle_deg)
    du = u.ravel()[keep] - oc.centre_col
    dv = (v.ravel()[keep] - oc.centre_row) / oc.c
    rho = np.hypot(du, dv)
    t = theta[keep]
    # rho = f t + f k1 t^3 + ... : linear in (f, f k1, .., f k4)
    A = np.stack([t, t**3, t**5, t**7, t**9], axis=1)
    sol, *_ = np.linalg.lstsq(A, rho, rcond=None)
    f = float(sol[0])
    k = tuple(float(s / f) for s in sol[1:])
    model = CameraModel(
        oc.width,
        oc.height,
        f,
        f * oc.c,
        oc.centre_col,
        oc.centre_row,
        "equidistant",
        k,
        max_angle_rad=math.radians(max_angle_deg),
    )
    # check the fit where it matters: reproject the sampled rays
    px, ok = model.project(rays[keep])
    ref = np.stack([u.ravel()[keep], v.ravel()[keep]], axis=1)
    err = np.linalg.norm(px[ok] - ref[ok], axis=1)
    return model, float(np.sqrt(np.mean(err**2))), oc
