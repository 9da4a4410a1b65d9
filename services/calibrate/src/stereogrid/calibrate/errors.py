"""Errors that say what went wrong and what was expected."""

from __future__ import annotations


class CalibrationError(ValueError):
    """A calibration that cannot be made from its inputs; the text says why and what was expected."""


def size_mismatch(index: int, shape, first_shape) -> CalibrationError:
    """'image 2 is 640 × 480, image 1 is 752 × 480' (1-based image numbers)."""
    return CalibrationError(
        f"image {index + 1} is {shape[1]} × {shape[0]}, image 1 is {first_shape[1]} × {first_shape[0]}"
    )


def check_same_size(images) -> tuple[int, int]:
    """(height, width) shared by every image; raises CalibrationError naming the odd one out."""
    if not images:
        raise CalibrationError("no images given")
    first = images[0].shape[:2]
    for i, im in enumerate(images[1:], start=1):
        if im.shape[:2] != first:
            raise size_mismatch(i, im.shape, first)
    return int(first[0]), int(first[1])
