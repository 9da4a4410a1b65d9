"""Rectification with calibration lookup tables (cv2.remap), and the vertical-shift correction.

A rectified dataset needs no maps: the Rectifier is then the identity (grey conversion only).
Rectified images are float32 grey with NaN where the rectified pixel has no source pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stereogrid.stereo.images import to_grey

DISTORTION_MODELS = ("none", "radial_tangential", "kannala_brandt")


@dataclass
class CameraParams:
    """One raw camera as plain numbers (what the stereo node reads from a StereoCalibration)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"  # "none", "radial_tangential" or "kannala_brandt"
    coefficients: tuple = ()
    R_rect_raw: tuple = ()  # 3x3 rotation raw camera -> rectified camera; empty = identity

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)


def maps_for(camera: CameraParams, rect_K: np.ndarray, size: tuple[int, int]):
    """(map_x, map_y) float32: for each rectified pixel its source pixel in the raw image."""
    if camera.model not in DISTORTION_MODELS:
        raise ValueError(
            f"distortion model {camera.model!r} has no rectification here "
            f"(supported: {', '.join(DISTORTION_MODELS)})"
        )
    R = np.eye(3) if not camera.R_rect_raw else np.asarray(camera.R_rect_raw, np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise ValueError("R_rect_raw must be a finite 3x3 rotation")
    P = np.asarray(rect_K, np.float64)
    if camera.model == "kannala_brandt":
        D = np.asarray(camera.coefficients, np.float64).reshape(-1)
        if D.size != 4:
            raise ValueError(f"Kannala-Brandt needs 4 coefficients, got {D.size}")
        return cv2.fisheye.initUndistortRectifyMap(camera.K(), D, R, P, size, cv2.CV_32FC1)
    D = np.asarray(camera.coefficients or (0.0, 0.0, 0.0, 0.0), np.float64).reshape(-1)
    if D.size not in (4, 5, 8):
        raise ValueError(f"radial-tangential needs 4, 5 or 8 coefficients, got {D.size}")
    return cv2.initUndistortRectifyMap(camera.K(), D, R, P, size, cv2.CV_32FC1)


def shift_rows(image: np.ndarray, dy: float) -> np.ndarray:
    """image resampled at row y + dy (sub-pixel, bilinear); rows without a source are NaN."""
    img = to_grey(image)
    if dy == 0:
        return img
    M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, float(dy)]], np.float32)
    return cv2.warpAffine(
        img,
        M,
        (img.shape[1], img.shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float("nan"),
    )


class Rectifier:
    """Remaps a raw pair into the rectified geometry, then corrects the right image's rows.

    vertical_shift_px: the right image's residual offset in rows (positive: right image lower);
    the right image is resampled at y + shift so its rows line up with the left image's.
    """

    def __init__(self, maps=None, size: tuple[int, int] | None = None, vertical_shift_px=0.0):
        # maps: ((lx, ly), (rx, ry)) float32 tables, or None for the identity.
        self.maps = maps
        self.size = size
        self.vertical_shift_px = float(vertical_shift_px)

    @staticmethod
    def identity(vertical_shift_px: float = 0.0) -> Rectifier:
        return Rectifier(None, None, vertical_shift_px)

    @staticmethod
    def from_cameras(
        left: CameraParams,
        right: CameraParams,
        rect_K: np.ndarray,
        size: tuple[int, int],
        vertical_shift_px: float = 0.0,
    ) -> Rectifier:
        """Maps for both cameras; the identity when neither needs any (ideal, aligned pinholes)."""

        def ideal(c: CameraParams) -> bool:
            no_dist = c.model == "none" or not any(abs(v) > 0 for v in c.coefficients)
            no_rot = not c.R_rect_raw or np.allclose(np.asarray(c.R_rect_raw), np.eye(3))
            same_k = np.allclose(c.K(), rect_K) and (c.width, c.height) == tuple(size)
            return no_dist and no_rot and same_k

        if ideal(left) and ideal(right):
            return Rectifier.identity(vertical_shift_px)
        maps = (maps_for(left, rect_K, size), maps_for(right, rect_K, size))
        return Rectifier(maps, size, vertical_shift_px)

    @property
    def is_identity(self) -> bool:
        return self.maps is None

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = to_grey(left, "left image")
        b = to_grey(right, "right image")
        if a.shape != b.shape:
            raise ValueError(f"left image is {a.shape}, right image is {b.shape}; they must match")
        if self.maps is not None:
            if self.maps[0][0].shape != (self.size[1], self.size[0]):
                raise ValueError("rectification maps do not match their size")
            a = self._remap(a, 0)
            b = self._remap(b, 1)
        if self.vertical_shift_px:
            b = shift_rows(b, self.vertical_shift_px)
        return a, b

    def _remap(self, img: np.ndarray, side: int) -> np.ndarray:
        m1, m2 = self.maps[side]
        return cv2.remap(
            img,
            m1,
            m2,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=float("nan"),
        )

    def rectify_right(self, right: np.ndarray) -> np.ndarray:
        """The right image alone (remap, then the vertical-shift correction)."""
        b = to_grey(right, "right image")
        if self.maps is not None:
            b = self._remap(b, 1)
        return shift_rows(b, self.vertical_shift_px) if self.vertical_shift_px else b


def rectify_pair(left, right, rectifier: Rectifier | None = None):
    """The rectified float32 grey pair (identity when no rectifier is given)."""
    return (rectifier or Rectifier.identity()).rectify(left, right)
