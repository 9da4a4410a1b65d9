"""Rectification with calibration lookup tables, and the vertical-shift correction.

A rectified dataset needs no maps: the Rectifier is then the identity (grey conversion only).
Rectified images are float32 grey with NaN where the rectified pixel has no source pixel.

The remap is bilinear with cv2.remap's rule for a NaN border (NaN when one of the four source
pixels lies outside). On AVX-512 machines our kernel does it (the same float32 arithmetic as the
numpy reference in the tests, 1.5-3 x faster than cv2.remap on one thread: 0.38 / 0.18 ms for a
640 x 480 lens / identity map), reading a mono uint8 camera image as it is; elsewhere cv2.remap
(its values agree to about 1e-5 grey levels).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from stereogrid import simd
from stereogrid.geometry import StereoRig, rectify_maps
from stereogrid.stereo._kernels import remap as remap_kernels
from stereogrid.stereo.images import to_grey

# avx512: the permute kernel (where the target has AVX-512F); portable: its plain twin, the same
# values on any target; opencv: cv2.remap (its values agree with ours to about 1e-5 grey levels)
REMAP_BACKENDS = ("avx512", "portable", "opencv")


def default_remap_backend() -> str:
    """The permute kernel where the SIMD switch is on and the target has AVX-512F, else OpenCV."""
    return "avx512" if simd.enabled() and simd.has_avx512() else "opencv"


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

    def __init__(
        self,
        maps=None,
        size: tuple[int, int] | None = None,
        vertical_shift_px=0.0,
        *,
        backend: str | None = None,
    ):
        # maps: ((lx, ly), (rx, ry)) float32 tables, or None for the identity.
        if maps is not None:
            maps = tuple(
                tuple(np.ascontiguousarray(m, dtype=np.float32) for m in side) for side in maps
            )
            for side in maps:
                if len(side) != 2 or side[0].ndim != 2 or side[0].shape != side[1].shape:
                    raise ValueError("each camera's maps must be two 2D tables of one shape")
        self.maps = maps
        self.size = size
        self.vertical_shift_px = float(vertical_shift_px)
        self.backend = backend or default_remap_backend()
        if self.backend not in REMAP_BACKENDS:
            raise ValueError(f"remap backend {self.backend!r}: expected one of {REMAP_BACKENDS}")
        if self.backend == "avx512" and not simd.has_avx512():
            raise ValueError(
                f"remap backend 'avx512' needs an AVX-512F target; this one is {simd.cpu()}: "
                "take 'portable' (the same values) or 'opencv'"
            )
        # (side, source shape): which chunks of its map take the permutes
        self._spans: dict[tuple[int, tuple[int, int]], remap_kernels.RemapSpans] = {}

    def with_shift(self, vertical_shift_px: float) -> Rectifier:
        """The same maps (and their precomputed spans) with another vertical shift."""
        other = Rectifier(None, self.size, vertical_shift_px, backend=self.backend)
        other.maps = self.maps
        other._spans = self._spans
        return other

    @staticmethod
    def identity(vertical_shift_px: float = 0.0) -> Rectifier:
        return Rectifier(None, None, vertical_shift_px)

    @staticmethod
    def from_rig(rig: StereoRig, *, backend: str | None = None) -> Rectifier:
        """The rectifier of a rig (what `stereogrid map` and the stereo node both run): the
        identity when its images need no remap, else geometry.rectify_maps' lens maps; the rig's
        vertical shift is the row correction on top in both cases, so a correction the node
        measures later replaces it (with_shift) without new maps."""
        shift = rig.vertical_shift_px
        if rig.images_rectified:
            return Rectifier(None, None, shift, backend=backend)
        lx, ly, rx, ry = rectify_maps(replace(rig, vertical_shift_px=0.0))  # -1: no source, NaN
        return Rectifier(((lx, ly), (rx, ry)), (rig.width, rig.height), shift, backend=backend)

    @property
    def is_identity(self) -> bool:
        return self.maps is None

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = self._source(left, "left image")
        b = self._source(right, "right image")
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

    def _source(self, image: np.ndarray, name: str) -> np.ndarray:
        """What the remap reads: to_grey's float32 image, or a mono uint8 image as it is where
        our remap takes one (the same values, without the float32 copy)."""
        image = np.asarray(image)
        if (
            self.maps is not None
            and self.backend in ("avx512", "portable")
            and image.dtype == np.uint8
            and image.ndim == 2
            and image.size
        ):
            return np.ascontiguousarray(image)
        return to_grey(image, name)

    def _remap(self, img: np.ndarray, side: int) -> np.ndarray:
        m1, m2 = self.maps[side]
        if self.backend in ("avx512", "portable"):
            key = (side, img.shape)
            spans = self._spans.get(key)
            if spans is None:  # once per map and source size: which chunks take the permutes
                spans = remap_kernels.remap_spans(m1, m2, img.shape[1], img.shape[0])
                self._spans[key] = spans
            out = np.empty(m1.shape, np.float32)
            if self.backend == "avx512":
                remap_kernels.remap_bilinear_avx512(img, m1, m2, spans, out)
            else:
                remap_kernels.remap_bilinear_portable(img, m1, m2, spans, out)
            return out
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
        b = self._source(right, "right image")
        if self.maps is not None:
            b = self._remap(b, 1)
        return shift_rows(b, self.vertical_shift_px) if self.vertical_shift_px else b


def rectify_pair(left, right, rectifier: Rectifier | None = None):
    """The rectified float32 grey pair (identity when no rectifier is given)."""
    return (rectifier or Rectifier.identity()).rectify(left, right)
