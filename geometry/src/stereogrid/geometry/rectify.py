"""Rectification geometry: the rotations that make two raw cameras parallel with the baseline
along x, the common rectified pinhole, the raw rigs built on them, and the lookup maps that take
each rectified pixel to its source pixel in a raw image.

The maps come from OpenCV's builders for the models it has (pinhole, radtan, equidistant, without
skew) and from the lens models' own projection otherwise (flatfish, skew); the tests check the two
agree. The remap itself is the stereo service's Rectifier.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereogrid.geometry import transforms
from stereogrid.geometry.camera import CameraModel, pinhole
from stereogrid.geometry.rig import StereoRig


def stereo_rectification(
    left: CameraModel, right: CameraModel, T_left_right: np.ndarray, hfov_deg: float | None = None
):
    """(R_rect_left, R_rect_right, rectified pinhole model, baseline_m) for two raw cameras, with
    T_left_right the right camera's pose in the left camera frame. The rectified pinhole keeps
    `hfov_deg` across the width (default: the lenses' own focal length for narrow lenses, a wide
    view for fish-eyes)."""
    T = np.asarray(T_left_right, dtype=np.float64)
    c = T[:3, 3]
    baseline = float(np.linalg.norm(c))
    if baseline <= 0:
        raise ValueError("the two cameras are at the same place (zero baseline)")
    e1 = c / baseline
    z_mean = np.array([0.0, 0.0, 1.0]) + T[:3, 2]
    e2 = np.cross(z_mean, e1)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    R1 = np.stack([e1, e2, e3])  # p_rect = R1 p_left
    R2 = R1 @ T[:3, :3]  # p_rect = R2 p_right
    w, h = left.width, left.height
    if hfov_deg is None:
        if left.model in ("pinhole", "radtan"):
            f = min(left.fx, right.fx)
            rect = CameraModel(w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0)
            return R1, R2, rect, baseline
        hf = min(left.hfov_deg, right.hfov_deg)
        hfov_deg = min(0.8 * hf, 100.0) if math.isfinite(hf) else 90.0
    return R1, R2, pinhole(w, h, hfov_deg), baseline


def raw_rig(
    left: CameraModel,
    right: CameraModel,
    T_left_right: np.ndarray,
    *,
    hfov_deg: float | None = None,
    rig_id: str = "rig",
    method: str = "",
) -> StereoRig:
    """A raw rig rectified by rotation into a common frame with the baseline along x
    (stereo_rectification); the rig frame is the rectified-left camera with its axes renamed."""
    if (left.width, left.height) != (right.width, right.height):
        raise ValueError(
            f"the right camera is {right.width} × {right.height}, the left {left.width} × "
            f"{left.height}; a rig's cameras must match"
        )
    T = transforms.check_rigid(T_left_right, "T_left_right")
    R1, R2, rect, baseline = stereo_rectification(left, right, T, hfov_deg)
    return rig_from_rectification(
        left, right, R1, R2, rect, baseline, rig_id=rig_id, method=method, T_left_right=T
    )


def rig_from_rectification(
    left: CameraModel,
    right: CameraModel,
    R_rect_left: np.ndarray,
    R_rect_right: np.ndarray,
    rectified: CameraModel,
    baseline_m: float,
    *,
    rig_id: str = "rig",
    method: str = "",
    T_left_right: np.ndarray | None = None,
    T_rig_left: np.ndarray | None = None,
    vertical_shift_px: float = 0.0,
    calibration_id: str | None = None,
) -> StereoRig:
    """A raw rig whose rectifying rotations are known. T_left_right, when not given, follows from
    them: the right rectified camera sits baseline_m along the left one's x. T_rig_left defaults
    to the rectified-left camera with its axes renamed."""
    R1 = np.asarray(R_rect_left, dtype=np.float64)
    R2 = np.asarray(R_rect_right, dtype=np.float64)
    if T_left_right is None:
        T_left_right = transforms.transform(R1.T @ R2, R1.T @ np.array([baseline_m, 0.0, 0.0]))
    if calibration_id is None:
        calibration_id = f"{rig_id}_{method}" if method else rig_id
    return StereoRig(
        width=rectified.width,
        height=rectified.height,
        fx=rectified.fx,
        fy=rectified.fy,
        cx=rectified.cx,
        cy=rectified.cy,
        baseline_m=float(baseline_m),
        T_rig_left=transforms.transform(transforms.R_RIG_CAM) if T_rig_left is None else T_rig_left,
        rectified=False,
        left_model=left,
        right_model=right,
        T_left_right=np.asarray(T_left_right, dtype=np.float64),
        R_rect_left=R1,
        R_rect_right=R2,
        vertical_shift_px=vertical_shift_px,
        rig_id=rig_id,
        calibration_id=calibration_id,
        method=method,
    )


def rectify_maps(rig: StereoRig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lookup maps (left x, left y, right x, right y), float32 rig.height × rig.width: for each
    rectified pixel the raw-image pixel it comes from, -1 where it has none.

    The right maps take out the rig's vertical shift: they sample the rectified right view
    vertical_shift_px rows lower, so the right image's rows line up with the left image's. A
    rectified rig's maps are the identity (with that shift on the right)."""
    shift = float(rig.vertical_shift_px)
    if rig.rectified:
        u, v = np.meshgrid(
            np.arange(rig.width, dtype=np.float32), np.arange(rig.height, dtype=np.float32)
        )
        return u, v, u.copy(), v + np.float32(shift)
    rect = rig.rectified_camera("left")
    # the right view sampled at row v + shift is a pinhole whose centre row is cy - shift
    rect_right = CameraModel(rig.width, rig.height, rig.fx, rig.fy, rig.cx, rig.cy - shift)
    out = []
    for model, R, cam in (
        (rig.left_model, rig.R_rect_left, rect),
        (rig.right_model, rig.R_rect_right, rect_right),
    ):
        maps = _opencv_map(model, R, cam)
        out += maps if maps is not None else _lens_map(model, R, cam)
    return tuple(out)


def _lens_map(model: CameraModel, R: np.ndarray, rect: CameraModel):
    """The map through the lens model's own projection (any model)."""
    rays, _ = rect.pixel_rays()
    raw = rays.reshape(-1, 3) @ np.asarray(R)  # R^T r for each row r
    uv, ok = model.project(raw)
    uv = np.where(ok[:, None], uv, -1.0)
    shape = (rect.height, rect.width)
    mx = uv[:, 0].reshape(shape).astype(np.float32)
    return _inside(model, mx, uv[:, 1].reshape(shape).astype(np.float32))


def _inside(model: CameraModel, mx: np.ndarray, my: np.ndarray):
    """The maps with -1 wherever the source lies outside the raw image (or is not finite)."""
    outside = (mx < -0.5) | (mx > model.width - 0.5) | (my < -0.5) | (my > model.height - 0.5)
    outside |= ~np.isfinite(mx) | ~np.isfinite(my)
    mx[outside] = -1.0
    my[outside] = -1.0
    return mx, my


def _opencv_map(model: CameraModel, R: np.ndarray, rect: CameraModel):
    """OpenCV's map for the models it has (far faster than the generic path); None for the
    others."""
    if model.skew != 0.0 or model.model not in ("pinhole", "radtan", "equidistant"):
        return None
    K = np.array([[model.fx, 0.0, model.cx], [0.0, model.fy, model.cy], [0.0, 0.0, 1.0]])
    P = np.array([[rect.fx, 0.0, rect.cx, 0.0], [0.0, rect.fy, rect.cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    size = (rect.width, rect.height)
    R = np.asarray(R, dtype=np.float64)
    if model.model == "equidistant":
        D = np.array(model.params, dtype=np.float64).reshape(4, 1)
        mx, my = cv2.fisheye.initUndistortRectifyMap(K, D, R, P, size, cv2.CV_32FC1)
        # rays beyond the lens's imaged cone have no source pixel
        rays, _ = rect.pixel_rays()
        cos_max = np.cos(model.max_angle_rad)
        beyond = (rays.reshape(-1, 3) @ R)[:, 2].reshape(rect.height, rect.width) < cos_max
        mx[beyond] = -1.0
        my[beyond] = -1.0
        return _inside(model, mx, my)
    D = None
    if model.model == "radtan":
        D = np.array(list(model.params) + [0.0] * (5 - len(model.params)), dtype=np.float64)
    return _inside(model, *cv2.initUndistortRectifyMap(K, D, R, P, size, cv2.CV_32FC1))
