"""Image validation and conversion shared by the stereo modules."""

from __future__ import annotations

import cv2
import numpy as np


def to_grey(image: np.ndarray, name: str = "image") -> np.ndarray:
    """A float32 (H, W) grey image from uint8/uint16/float mono or RGB input; NaN kept (unknown).

    Grey levels are on the 8-bit scale whatever the input (uint16 is divided by 257), so the
    correlator's thresholds and Cscale (grey levels) mean the same for every camera.
    """
    image = np.asarray(image)
    if image.dtype == np.uint16:
        image = image.astype(np.float32) / np.float32(257.0)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        if image.dtype == np.uint8 or image.dtype == np.uint16 or image.dtype == np.float32:
            image = cv2.cvtColor(image[:, :, :3], cv2.COLOR_RGB2GRAY)
        else:
            image = cv2.cvtColor(image[:, :, :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
    if image.ndim != 2:
        raise ValueError(f"{name} has shape {image.shape}; expected (H, W) or (H, W, 3)")
    if image.size == 0:
        raise ValueError(f"{name} is empty ({image.shape[0]} x {image.shape[1]})")
    if image.dtype.kind not in "uif":
        raise ValueError(f"{name} has dtype {image.dtype}; expected an integer or float image")
    with np.errstate(over="ignore"):  # a float64 beyond float32's range: inf, reported below
        out = np.ascontiguousarray(image, dtype=np.float32)
    if image.dtype.kind == "f" and np.isinf(out).any():  # integers convert to finite floats
        raise ValueError(f"{name} holds infinite pixels (NaN marks unknown pixels; inf is invalid)")
    return out


def check_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = to_grey(left, "left image")
    b = to_grey(right, "right image")
    if a.shape != b.shape:
        raise ValueError(f"left image is {a.shape}, right image is {b.shape}; they must match")
    return a, b


def checked_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pair check_pair or Rectifier.rectify has already made, taken as it is: only its form is
    checked (float32, 2D, C-contiguous, one shape), not every pixel again (the scan for inf took
    about 0.1 ms of a 640 x 480 pair's match)."""
    for name, img in (("left image", left), ("right image", right)):
        if not (
            isinstance(img, np.ndarray)
            and img.dtype == np.float32
            and img.ndim == 2
            and img.size
            and img.flags.c_contiguous
        ):
            raise ValueError(
                f"{name} is not a checked image (float32, 2D, C-contiguous: what check_pair or "
                "Rectifier.rectify return); pass check_images=True to convert and check it"
            )
    if left.shape != right.shape:
        raise ValueError(
            f"left image is {left.shape}, right image is {right.shape}; they must match"
        )
    return left, right
