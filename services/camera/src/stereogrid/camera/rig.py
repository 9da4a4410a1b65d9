"""The types every source returns beside its rig (a stereogrid.geometry StereoRig): StereoPair,
GroundTruth, and SourceError."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class SourceError(ValueError):
    """A source that cannot be opened or read: its text names the file and what is wrong."""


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
