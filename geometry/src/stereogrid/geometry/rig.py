"""The stereo rig: its rectified pinhole geometry and, for raw rigs, the raw lenses.

One type for every stage: the camera and calibrate services describe a rig with it, the stereo
core matches and triangulates in its rectified geometry, and the rectifier remaps raw images into
it (rectify.py builds the maps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stereogrid.geometry import transforms
from stereogrid.geometry.camera import CameraModel


@dataclass(frozen=True)
class StereoRig:
    """A stereo rig: its rectified pinhole geometry and, for raw sources, the raw camera models.

    (width, height, fx, fy, cx, cy, baseline_m) describe the rectified pinhole pair: the right
    rectified camera sits baseline_m along the left one's +x; disparity = fx · baseline_m / depth.
    T_rig_left is the rectified-left camera pose in the rig frame (see transforms.py).
    When `rectified` is False the images are raw: `left_model`/`right_model` are the lenses,
    `T_left_right` the right raw camera in the left raw camera frame, and `R_rect_left`/
    `R_rect_right` turn each raw camera frame into its rectified frame.
    Sources without calibration (Middlebury 2001/2003) have NaN fx, fy and baseline_m.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    T_rig_left: np.ndarray = field(default_factory=lambda: transforms.camera_in_rig())
    rectified: bool = True
    left_model: CameraModel | None = None
    right_model: CameraModel | None = None
    T_left_right: np.ndarray | None = None
    R_rect_left: np.ndarray | None = None
    R_rect_right: np.ndarray | None = None
    # Residual vertical offset of the right image in rows (positive: right image content lower).
    vertical_shift_px: float = 0.0
    rig_id: str = ""
    calibration_id: str = ""
    method: str = ""

    def __post_init__(self):
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"rig image size {self.width}×{self.height} is empty")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "baseline_m"):
            value = float(getattr(self, name))
            # a baseline of 0: one camera (a single-camera calibration)
            ok = value >= 0 if name == "baseline_m" else value > 0
            if not (math.isnan(value) or (math.isfinite(value) and ok)):
                sign = "at least 0" if name == "baseline_m" else "positive"
                raise ValueError(f"rig {name} is {value}; it must be {sign} (NaN when unknown)")
            object.__setattr__(self, name, value)
        for name in ("cx", "cy", "vertical_shift_px"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"rig {name} is {value}; it must be finite")
            object.__setattr__(self, name, value)
        T = np.asarray(self.T_rig_left, dtype=np.float64)
        if not transforms.is_rigid(T, 1e-5):
            raise ValueError("T_rig_left must be a rigid 4×4 transform")
        object.__setattr__(self, "T_rig_left", T)
        if not self.rectified:
            if self.left_model is None or self.right_model is None:
                raise ValueError("a raw (unrectified) rig needs left_model and right_model")
            for name in ("R_rect_left", "R_rect_right"):
                R = getattr(self, name)
                R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
                if R.shape != (3, 3) or not transforms.is_rigid(transforms.transform(R), 1e-5):
                    raise ValueError(f"{name} must be a 3×3 rotation")
                object.__setattr__(self, name, R)

    @property
    def metric(self) -> bool:
        """True when focal length and baseline are known (depth can be computed)."""
        return math.isfinite(self.fx) and math.isfinite(self.baseline_m) and self.baseline_m > 0

    def check_metric(self, what: str = "this") -> StereoRig:
        """self, or ValueError when focal length or baseline is unknown."""
        if not self.metric:
            raise ValueError(
                f"rig {self.rig_id or '(unnamed)'} has no focal length or no baseline "
                f"(fx={self.fx}, baseline_m={self.baseline_m}); {what} needs both"
            )
        return self

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan2(self.width / 2.0, self.fx))

    @property
    def T_rig_right(self) -> np.ndarray:
        """The rectified-right camera pose in the rig frame (baseline along rectified-left +x)."""
        return self.T_rig_left @ transforms.transform(t=(self.baseline_m, 0.0, 0.0))

    def rectified_camera(self, which: str = "left") -> CameraModel:
        """The ideal pinhole model of a rectified camera; the right one's image carries the
        vertical shift (its content lies vertical_shift_px rows lower)."""
        cy = self.cy + (self.vertical_shift_px if which == "right" else 0.0)
        return CameraModel(self.width, self.height, self.fx, self.fy, self.cx, cy)

    @property
    def images_rectified(self) -> bool:
        """True when the images need no remap: a rectified rig, or raw cameras that are already
        the ideal rectified pinholes (no distortion, skew or rotation, the rectified intrinsics)."""
        if self.rectified:
            return True
        rect = self.rectified_camera("left")
        for model, R in (
            (self.left_model, self.R_rect_left),
            (self.right_model, self.R_rect_right),
        ):
            same = (
                model.model == "pinhole"
                and model.skew == 0.0
                and (model.width, model.height) == (self.width, self.height)
                and np.allclose(model.K, rect.K)
                and np.allclose(R, np.eye(3))
            )
            if not same:
                return False
        return True

    def disparity_for_depth(self, depth_m: float) -> float:
        return self.fx * self.baseline_m / depth_m

    def depth_for_disparity(self, disparity_px):
        d = np.asarray(disparity_px, dtype=np.float64)
        with np.errstate(divide="ignore"):
            return np.where(d > 0, self.fx * self.baseline_m / np.where(d > 0, d, 1.0), np.inf)

    def with_ids(self, rig_id: str, calibration_id: str) -> StereoRig:
        return replace(self, rig_id=rig_id, calibration_id=calibration_id)


def back_project(
    feature_px: np.ndarray, disparity: np.ndarray, fx: float, fy: float, cx: float, cy: float,
    baseline_m: float,
) -> np.ndarray:  # fmt: skip
    """(N, 3) points in a rectified left camera's frame (x right, y down, z forward) of pixels
    (N, 2) at disparities (N,): z = fx b / d, x = (u - cx) z / fx, y = (v - cy) z / fy."""
    u = np.asarray(feature_px[:, 0], dtype=np.float64)
    v = np.asarray(feature_px[:, 1], dtype=np.float64)
    z = fx * baseline_m / np.asarray(disparity, dtype=np.float64)
    return np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
