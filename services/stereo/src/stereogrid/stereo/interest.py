"""The interest operator (the report's "Interest Operator" section).

The image is cut into non-overlapping w x w windows. Each window's raw interest is the mean squared
difference of adjacent pixels horizontally (the routine, horizontal-only operator: it registers
vertical edges) or the minimum over four directions (the full operator used for vertical alignment:
neither a flat area nor a simple edge). A high-pass over the window array subtracts the mean of the 8
neighbouring windows; windows that stay positive are chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereogrid.stereo._kernels import interest as interest_kernels
from stereogrid.stereo.config import INTEREST_DIRECTIONS, InterestConfig
from stereogrid.stereo.images import to_grey


@dataclass
class Features:
    """Chosen interest windows of one image: pixel centres, strengths, strong/weak."""

    px: np.ndarray  # (F, 2) int32 (x, y): the pixel the correlation window is centred on
    strength: np.ndarray  # (F,) float32 high-passed interest (> 0)
    raw: np.ndarray  # (F,) float32 raw interest
    strong: np.ndarray  # (F,) bool

    def __len__(self) -> int:
        return int(self.px.shape[0])

    @staticmethod
    def empty() -> Features:
        return Features(
            np.zeros((0, 2), np.int32),
            np.zeros(0, np.float32),
            np.zeros(0, np.float32),
            np.zeros(0, bool),
        )

    def take(self, keep: np.ndarray) -> Features:
        return Features(self.px[keep], self.strength[keep], self.raw[keep], self.strong[keep])


def _check(window: int, directions: str) -> None:
    if window < 2:
        raise ValueError(f"interest window {window} must be at least 2 pixels")
    if directions not in INTEREST_DIRECTIONS:
        raise ValueError(f"directions {directions!r}: expected one of {INTEREST_DIRECTIONS}")


def interest_map(image: np.ndarray, window: int = 8, directions: str = "horizontal") -> np.ndarray:
    """Raw interest per window, (H // window, W // window) float64 (NaN: window holds unknown pixels)."""
    img = to_grey(image)
    _check(window, directions)
    return interest_kernels.interest_raw(img, int(window), directions == "full")


def highpass(raw: np.ndarray) -> np.ndarray:
    """Raw interest minus the mean of the 8 neighbouring windows (NaN where undefined)."""
    raw = np.asarray(raw, dtype=np.float64)
    if raw.ndim != 2:
        raise ValueError(f"interest array has shape {raw.shape}; expected 2D")
    return interest_kernels.highpass(np.ascontiguousarray(raw))


def select(
    image: np.ndarray,
    config: InterestConfig | None = None,
    *,
    x_range: tuple[int, int] | None = None,
    directions: str | None = None,
    centre_offset: int | None = None,
) -> Features:
    """Interest windows of image kept by the high-pass, optionally only those inside x_range.

    The high-pass is computed over the whole window array (so a half-image's edge windows still
    see their true neighbours); x_range = (x0, x1) keeps windows whose centre pixel lies in
    [x0, x1). The centre pixel is window_origin + centre_offset (default (w - 1) // 2).
    """
    return select_grey(
        to_grey(image), config, x_range=x_range, directions=directions, centre_offset=centre_offset
    )


def select_grey(
    img: np.ndarray,
    config: InterestConfig | None = None,
    *,
    x_range: tuple[int, int] | None = None,
    directions: str | None = None,
    centre_offset: int | None = None,
) -> Features:
    """select() on an image to_grey has already made (float32 (H, W), checked): the stereo
    stage's path, which validates its pair once."""
    config = config or InterestConfig()
    w = int(config.window)
    directions = directions or config.directions
    _check(w, directions)
    # only the windows of x_range and one ring of neighbours are needed for the high-pass
    x_off = 0
    n_windows = -1
    if x_range is not None:
        first = max(0, int(x_range[0]) // w - 1)
        last = min(img.shape[1] // w, -(-int(x_range[1]) // w) + 1)
        x_off = first * w
        n_windows = max(last - first, 0)
    raw = interest_kernels.interest_raw(img, w, directions == "full", x_off, n_windows)
    hp = interest_kernels.highpass(raw)
    if x_range is not None and x_off > 0:
        hp[:, 0] = np.nan  # the crop's edge windows lack neighbours: never chosen
    if x_range is not None and x_off + raw.shape[1] * w < (img.shape[1] // w) * w:
        hp[:, -1] = np.nan
    off = (w - 1) // 2 if centre_offset is None else int(centre_offset)
    x_lo, x_hi = (int(x_range[0]), int(x_range[1])) if x_range is not None else (-(2**62), 2**62)
    px, strength, rawv = interest_kernels.chosen_windows(
        raw, hp, float(config.min_raw), w, off, x_off, x_lo, x_hi
    )
    strong = interest_kernels.strong_windows(strength, float(config.strong_factor))
    return Features(px, strength, rawv, strong)
