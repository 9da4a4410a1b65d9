"""The types every source returns: StereoRig, StereoPair, GroundTruth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stereogrid.camera import geometry
from stereogrid.camera.lens import CameraModel


class SourceError(ValueError):
    """A source that cannot be opened or read: its text names the file and what is wrong."""


@dataclass(frozen=True)
class StereoRig:
    """A stereo rig: its rectified pinhole geometry and, for raw sources, the raw camera models.

    (width, height, fx, fy, cx, cy, baseline_m) describe the rectified pinhole pair: the right
    rectified camera sits baseline_m along the left one's +x; disparity = fx · baseline_m / depth.
    T_rig_left is the rectified-left camera pose in the rig frame (see geometry.py).
    When `rectified` is False the images are raw: `left_model`/`right_model` are the lenses,
    `T_left_right` the right raw camera in the left raw camera frame, and `R_rect_left`/
    `R_rect_right` turn each raw camera frame into its rectified frame (rectify.py builds maps).
    Sources without calibration (Middlebury 2001/2003) have NaN fx, fy and baseline_m.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    T_rig_left: np.ndarray = field(default_factory=lambda: geometry.camera_in_rig())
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
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"rig image size {self.width}×{self.height} is empty")
        T = np.asarray(self.T_rig_left, dtype=np.float64)
        if not geometry.is_rigid(T, 1e-5):
            raise ValueError("T_rig_left must be a rigid 4×4 transform")
        object.__setattr__(self, "T_rig_left", T)
        if not self.rectified and (self.left_model is None or self.right_model is None):
            raise ValueError("a raw (unrectified) rig needs left_model and right_model")

    @property
    def metric(self) -> bool:
        """True when focal length and baseline are known (depth can be computed)."""
        return math.isfinite(self.fx) and math.isfinite(self.baseline_m) and self.baseline_m > 0

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2 * math.atan2(self.width / 2.0, self.fx))

    @property
    def T_rig_right(self) -> np.ndarray:
        """The rectified-right camera pose in the rig frame (baseline along rectified-left +x)."""
        return self.T_rig_left @ geometry.transform(t=(self.baseline_m, 0.0, 0.0))

    def rectified_camera(self, which: str = "left") -> CameraModel:
        """The ideal pinhole model of a rectified camera (the right one carries the vertical shift)."""
        cy = self.cy + (self.vertical_shift_px if which == "right" else 0.0)
        return CameraModel(self.width, self.height, self.fx, self.fy, self.cx, cy)

    def with_ids(self, rig_id: str, calibration_id: str) -> StereoRig:
        return replace(self, rig_id=rig_id, calibration_id=calibration_id)


@dataclass
class GroundTruth:
    """Per-frame ground truth. Arrays are float32 H×W, NaN where unknown.

    depth_*: z-depth (metres along the camera's optical axis) in that camera's image.
    disparity_*: for rectified images, left x − right x of the same point, at the pixel of the
    camera named (disparity_right[v, u] matches left pixel u + d). None where the source has none.
    """

    disparity_left: np.ndarray | None = None
    depth_left: np.ndarray | None = None
    disparity_right: np.ndarray | None = None
    depth_right: np.ndarray | None = None


@dataclass
class StereoPair:
    index: int
    stamp_ns: int
    left: np.ndarray  # uint8 H×W
    right: np.ndarray  # uint8 H×W
    T_world_rig: np.ndarray | None = None  # odometry (what the robot believes)
    T_world_rig_truth: np.ndarray | None = None
    gt: GroundTruth | None = None
    name: str = ""  # e.g. the file stem


def to_grey(image: np.ndarray, where: str = "image") -> np.ndarray:
    """uint8 H×W from a grey, RGB or RGBA image (8 or 16 bit)."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    elif a.ndim != 2:
        raise SourceError(f"{where}: shape {a.shape} is not a grey or colour image")
    if np.asarray(image).dtype == np.uint16:
        a = np.asarray(a, dtype=np.float64) / 257.0
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)
