"""Standard targets through OpenCV: chessboards and (asymmetric) circle grids seen in several
views; pinhole + radial-tangential and Kannala-Brandt fish-eye models; stereo calibration. The
rectification is ours (calibration.rig_from_cameras), which keeps the requested field of view.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereogrid import geometry
from stereogrid.calibrate.calibration import Calibration, rig_from_cameras
from stereogrid.calibrate.errors import CalibrationError, check_same_size
from stereogrid.geometry import CameraModel, model_name

KINDS = ("chessboard", "circle_grid", "asymmetric_circle_grid")
# the lens models OpenCV calibrates (any spelling model_name reads, e.g. "fisheye")
MODELS = ("radtan", "equidistant")


@dataclass(frozen=True)
class Target:
    kind: str = "chessboard"
    cols: int = 9  # inner corners (chessboard) or circles per row
    rows: int = 6
    spacing: float = 1.0  # square size or circle spacing, in the unit the baseline comes out in

    def __post_init__(self):
        if self.kind not in KINDS:
            raise CalibrationError(
                f"target kind {self.kind!r} is unknown (known: {', '.join(KINDS)})"
            )
        if self.cols < 2 or self.rows < 2:
            raise CalibrationError(
                f"a target needs at least 2 × 2 points, got {self.cols} × {self.rows}"
            )
        if not self.spacing > 0:
            raise CalibrationError(f"target spacing must be positive, got {self.spacing}")

    @property
    def size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    def object_points(self) -> np.ndarray:
        """(N, 3) float32 target-frame points in OpenCV's detection order."""
        if self.kind == "asymmetric_circle_grid":
            pts = [
                ((2 * c + r % 2) * self.spacing, r * self.spacing, 0.0)
                for r in range(self.rows)
                for c in range(self.cols)
            ]
        else:
            pts = [
                (c * self.spacing, r * self.spacing, 0.0)
                for r in range(self.rows)
                for c in range(self.cols)
            ]
        return np.array(pts, dtype=np.float32)


def _grey(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    if a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    return a


def detect(image: np.ndarray, target: Target) -> np.ndarray | None:
    """(N, 2) float32 sub-pixel target points in OpenCV order, or None when not all are found."""
    g = _grey(image)
    if target.kind == "chessboard":
        ok, corners = cv2.findChessboardCorners(
            g, target.size, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not ok:
            return None
        corners = cv2.cornerSubPix(
            g,
            corners,
            (11, 11),
            (-1, -1),
            (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3),
        )
        return corners.reshape(-1, 2)
    flags = (
        cv2.CALIB_CB_ASYMMETRIC_GRID
        if target.kind == "asymmetric_circle_grid"
        else cv2.CALIB_CB_SYMMETRIC_GRID
    )
    ok, centres = cv2.findCirclesGrid(g, target.size, flags=flags)
    if not ok:
        return None
    return centres.reshape(-1, 2).astype(np.float32)


@dataclass
class MonoResult:
    model: CameraModel
    rms_px: float
    views_used: list[int]
    rvecs: list
    tvecs: list


def _lens_model(model: str) -> str:
    try:
        name = model_name(model)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None
    if name not in MODELS:
        raise CalibrationError(
            f"camera model {model!r} is not calibrated here (known: {', '.join(MODELS)})"
        )
    return name


def _model_from_cv(K, D, size, model: str) -> CameraModel:
    w, h = size
    if model == "equidistant":
        k = tuple(float(v) for v in np.asarray(D).ravel()[:4])
        return CameraModel(
            w,
            h,
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]),
            float(K[1, 2]),
            "equidistant",
            k,
            skew=float(K[0, 1]),
            max_angle_rad=np.radians(100.0),
        )
    d = np.asarray(D).ravel()
    params = tuple(float(v) for v in d[:5]) if len(d) >= 5 else tuple(float(v) for v in d[:4])
    return CameraModel(
        w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), "radtan", params
    )


def _cv_from_model(m: CameraModel):
    K = np.array([[m.fx, m.skew, m.cx], [0, m.fy, m.cy], [0, 0, 1.0]])
    if m.model == "equidistant":
        return K, np.array(m.params, dtype=np.float64).reshape(4, 1)
    p = list(m.params) + [0.0] * (5 - len(m.params))
    return K, np.array(p, dtype=np.float64).reshape(1, 5)


def calibrate_views(images, target: Target, model: str = "radtan") -> MonoResult:
    """One camera from several views of a target."""
    model = _lens_model(model)
    images = [_grey(im) for im in images]
    h, w = check_same_size(images)
    obj = target.object_points()
    objs, imgs, used = [], [], []
    for i, im in enumerate(images):
        pts = detect(im, target)
        if pts is not None:
            objs.append(obj)
            imgs.append(pts)
            used.append(i)
    if len(used) < 3:
        raise CalibrationError(
            f"found the {target.cols} × {target.rows} {target.kind.replace('_', ' ')} in {len(used)} of "
            f"{len(images)} images; at least 3 views are needed"
        )
    if model == "radtan":
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, (w, h), None, None)
    else:
        rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
            [o.reshape(-1, 1, 3).astype(np.float64) for o in objs],
            [p.reshape(-1, 1, 2).astype(np.float64) for p in imgs],
            (w, h),
            None,
            None,
            flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW,
            criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9),
        )
    return MonoResult(
        _model_from_cv(K, D, (w, h), model), float(rms), used, list(rvecs), list(tvecs)
    )


def calibrate_stereo_views(
    lefts,
    rights,
    target: Target,
    model: str = "radtan",
    *,
    hfov_deg: float | None = None,
    rig_id: str = "rig",
) -> Calibration:
    """A stereo rig from pairs of views of a target: each camera alone, then both jointly
    (cv2.stereoCalibrate from the single-camera intrinsics), then our rectification."""
    model = _lens_model(model)
    if len(lefts) != len(rights):
        raise CalibrationError(f"{len(lefts)} left images but {len(rights)} right images")
    lefts = [_grey(im) for im in lefts]
    rights = [_grey(im) for im in rights]
    h, w = check_same_size(lefts + rights)
    L = calibrate_views(lefts, target, model)
    R = calibrate_views(rights, target, model)
    obj = target.object_points()
    objs, pl, pr, used = [], [], [], []
    for i, (a, b) in enumerate(zip(lefts, rights, strict=True)):
        qa, qb = detect(a, target), detect(b, target)
        if qa is not None and qb is not None:
            objs.append(obj)
            pl.append(qa)
            pr.append(qb)
            used.append(i)
    if len(used) < 3:
        raise CalibrationError(
            f"the target was found in both images of {len(used)} pairs; at least 3 are needed"
        )
    K1, D1 = _cv_from_model(L.model)
    K2, D2 = _cv_from_model(R.model)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-9)
    if model == "radtan":
        rms, K1, D1, K2, D2, Rm, T, _, _ = cv2.stereoCalibrate(
            objs, pl, pr, K1, D1, K2, D2, (w, h), criteria=crit, flags=cv2.CALIB_USE_INTRINSIC_GUESS
        )
    else:
        out = cv2.fisheye.stereoCalibrate(
            [o.reshape(-1, 1, 3).astype(np.float64) for o in objs],
            [p.reshape(-1, 1, 2).astype(np.float64) for p in pl],
            [p.reshape(-1, 1, 2).astype(np.float64) for p in pr],
            K1,
            D1,
            K2,
            D2,
            (w, h),
            flags=cv2.fisheye.CALIB_FIX_INTRINSIC,
            criteria=crit,
        )
        rms, K1, D1, K2, D2, Rm, T = out[:7]
    left = _model_from_cv(K1, D1, (w, h), model)
    right = _model_from_cv(K2, D2, (w, h), model)
    # OpenCV: X_right = Rm X_left + T, so T_left_right = inverse of [Rm | T]
    T_lr = geometry.invert(geometry.transform(geometry.orthonormalize(Rm), np.ravel(T)))
    method = f"opencv_{target.kind}"
    rig = rig_from_cameras(left, right, T_lr, hfov_deg=hfov_deg, rig_id=rig_id, method=method)
    quality = {
        "left_rms_px": L.rms_px,
        "right_rms_px": R.rms_px,
        "stereo_rms_px": float(rms),
        "pairs": float(len(used)),
    }
    details = {
        "target": {
            "kind": target.kind,
            "cols": target.cols,
            "rows": target.rows,
            "spacing": target.spacing,
        },
        "model": model,
        "pairs_used": used,
    }
    return Calibration(rig, method, quality, details)
