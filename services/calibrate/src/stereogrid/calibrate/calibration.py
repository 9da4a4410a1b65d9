"""The calibration every method yields, and its versioned, human-readable file.

A `Calibration` is a stereogrid.geometry StereoRig (the raw lens models, the right camera's pose in
the left camera frame, the rotations into the rectified frames and the common rectified pinhole
geometry) plus where it came from and how good it is. The node turns it into a StereoCalibration
message; `save` / `load` write and read the file.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from stereogrid import geometry
from stereogrid.calibrate.errors import CalibrationError
from stereogrid.camera import datasets
from stereogrid.camera.rig import SourceError
from stereogrid.geometry import CameraModel, StereoRig

# the file's rig is read by stereogrid.camera.datasets (every source can take a calibration file)
FORMAT = datasets.CALIBRATION_FORMAT
VERSION = datasets.CALIBRATION_VERSION

HEADER = """\
# stereogrid calibration file (format {format}, version {version}).
#
# Cameras: x right, y down, z forward; pixel centres at integer coordinates.
# left / right: the raw lens of each camera.
#   model pinhole:      no distortion.
#   model radtan:       params k1 k2 p1 p2 [k3] (OpenCV plumb bob, EuRoC radial-tangential).
#   model equidistant:  params k1..k4, Kannala-Brandt: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8),
#                       pixel radius fx * theta_d.
#   model flatfish:     params c1..cn: with r = fx tan(theta) the ideal pinhole radius, the pixel radius
#                       about the optical axis (cx, cy) is sum_i c_i r^i (c1 = 1); vertical offsets scale
#                       by fy / fx (the aspect ratio). roll_rad: the pattern's rotation against the pixel
#                       rows (applied through R_rect).
#   max_angle_rad: rays farther off the axis are not imaged (beyond the calibrated field). Angles
#                  are radians as the model holds them; files with roll_deg / max_angle_deg still read.
#   R_rect: row-major 3x3 rotation from the raw camera frame into its rectified frame.
# rectified: the ideal pinhole geometry both cameras are remapped into; the right rectified camera
#   sits baseline_m along the left one's +x, so rows align and disparity = fx * baseline_m / depth.
# T_left_right: row-major 4x4 pose of the right raw camera in the left raw camera frame.
# quality: how well the calibration fits its data (pixels unless named otherwise).
# details: what the method measured (flatfish: optical axis, aspect, roll, radial polynomial in spot
#   spacings, the scatter of pixel radius against spot radius at a random centre and at the optimum).
"""


@dataclass
class Calibration:
    rig: StereoRig
    method: str
    quality: dict[str, float] = field(default_factory=dict)
    details: dict = field(default_factory=dict)

    @property
    def rectified_camera(self) -> CameraModel:
        return self.rig.rectified_camera("left")

    @property
    def hfov_deg(self) -> float:
        return self.rig.hfov_deg


def rig_from_cameras(
    left: CameraModel,
    right: CameraModel,
    T_left_right: np.ndarray,
    *,
    hfov_deg: float | None = None,
    rig_id: str = "rig",
    method: str = "",
) -> StereoRig:
    """geometry.raw_rig, with CalibrationError: a raw rig rectified by rotation into a common frame
    with the baseline along x; the rectified pinhole keeps `hfov_deg` across the width (default:
    the lenses' own focal length for narrow lenses, a wide view for fish-eyes)."""
    if (left.width, left.height) != (right.width, right.height):
        raise CalibrationError(
            f"image 2 is {right.width} × {right.height}, image 1 is {left.width} × {left.height}"
        )
    T = np.asarray(T_left_right, dtype=np.float64)
    if T.shape != (4, 4) or not geometry.is_rigid(T, 1e-5):
        raise CalibrationError("T_left_right must be a rigid 4×4 transform")
    try:
        return geometry.raw_rig(left, right, T, hfov_deg=hfov_deg, rig_id=rig_id, method=method)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None


# ------------------------------------------------------------------------------ the file


def _camera_dict(m: CameraModel, R_rect: np.ndarray) -> dict:
    return {**m.to_dict(), "R_rect": [float(v) for v in np.asarray(R_rect).reshape(-1)]}


def _plain(v):
    """numpy values → plain python for yaml."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


def to_dict(cal: Calibration) -> dict:
    rig = cal.rig
    d = {
        "format": FORMAT,
        "version": VERSION,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "method": cal.method,
        "rig_id": rig.rig_id,
        "calibration_id": rig.calibration_id,
        "rectified": {
            "width": rig.width,
            "height": rig.height,
            "fx": float(rig.fx),
            "fy": float(rig.fy),
            "cx": float(rig.cx),
            "cy": float(rig.cy),
            "hfov_deg": float(rig.hfov_deg),
            "already_rectified": bool(rig.rectified),
        },
        "baseline_m": float(rig.baseline_m),
        "vertical_shift_px": float(rig.vertical_shift_px),
    }
    if not rig.rectified:
        d["left"] = _camera_dict(rig.left_model, rig.R_rect_left)
        d["right"] = _camera_dict(rig.right_model, rig.R_rect_right)
        d["T_left_right"] = [float(v) for v in np.asarray(rig.T_left_right).reshape(-1)]
    d["quality"] = _plain(cal.quality)
    d["details"] = _plain(cal.details)
    return d


def from_dict(d: dict, where: str = "calibration") -> Calibration:
    try:
        rig = datasets.calibration_file_rig(d, where)
    except SourceError as exc:
        raise CalibrationError(str(exc)) from None
    return Calibration(
        rig, str(d.get("method", "")), dict(d.get("quality", {})), dict(d.get("details", {}))
    )


def save(cal: Calibration, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = HEADER.format(format=FORMAT, version=VERSION) + yaml.safe_dump(
        to_dict(cal), sort_keys=False, default_flow_style=None, width=100
    )
    path.write_text(text)
    return path


def load(path: str | Path) -> Calibration:
    path = Path(path)
    if not path.exists():
        raise CalibrationError(f"{path}: calibration file is missing")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{path}: not valid yaml: {exc}") from None
    return from_dict(d, str(path))
