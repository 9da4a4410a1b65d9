"""Rectification maps: any calibration expanded into image-sized lookup tables.

For each rectified pixel the tables hold the raw-image coordinates it comes from (float32 maps for
cv2.remap, from stereogrid.geometry's rectify_maps, and OpenCV's fixed-point CV_16SC2 +
interpolation-table variant made by cv2.convertMaps, a quarter of the memory; which one remaps
faster depends on the CPU, so the float maps are the default). Maps are cached in memory by the
calibration's content and, when given a folder, on disk as .npz.
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereogrid.calibrate.calibration import Calibration, to_dict
from stereogrid.calibrate.errors import CalibrationError
from stereogrid.geometry import StereoRig, rectify_maps


@dataclass
class RectificationMaps:
    left_x: np.ndarray  # float32 (H, W); -1 where a rectified pixel has no source
    left_y: np.ndarray
    right_x: np.ndarray
    right_y: np.ndarray
    left_fixed: tuple[np.ndarray, np.ndarray]  # CV_16SC2 (H, W, 2) int16, (H, W) uint16
    right_fixed: tuple[np.ndarray, np.ndarray]
    key: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.left_x.shape

    def valid(self, which: str = "left") -> np.ndarray:
        mx = self.left_x if which == "left" else self.right_x
        return mx >= 0

    def remap(
        self,
        left: np.ndarray,
        right: np.ndarray,
        *,
        fixed: bool = False,
        interpolation=cv2.INTER_LINEAR,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Both raw images in the rectified geometry (0 outside the raw images)."""
        if fixed:
            lm, rm = self.left_fixed, self.right_fixed
        else:
            lm, rm = (self.left_x, self.left_y), (self.right_x, self.right_y)
        a = cv2.remap(
            left, lm[0], lm[1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        b = cv2.remap(
            right, rm[0], rm[1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        return a, b


def _rig(cal: Calibration | StereoRig) -> StereoRig:
    return cal.rig if isinstance(cal, Calibration) else cal


def map_key(cal: Calibration | StereoRig) -> str:
    """A digest of everything the maps depend on."""
    d = to_dict(Calibration(_rig(cal), ""))
    for k in ("created", "quality", "details", "method", "calibration_id", "rig_id"):
        d.pop(k, None)
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _build(rig: StereoRig, key: str) -> RectificationMaps:
    lx, ly, rx, ry = rectify_maps(rig)
    fixed = []
    for mx, my in ((lx, ly), (rx, ry)):
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        fixed.append((m1, m2))
    return RectificationMaps(lx, ly, rx, ry, fixed[0], fixed[1], key)


_CACHE: OrderedDict[str, RectificationMaps] = OrderedDict()
_CACHE_SIZE = 8
_LOCK = threading.Lock()


def rectification_maps(
    cal: Calibration | StereoRig, cache_dir: str | Path | None = None
) -> RectificationMaps:
    """The maps of a calibration, from the memory cache, the disk cache or built (then cached)."""
    rig = _rig(cal)
    key = map_key(rig)
    path = Path(cache_dir) / f"maps_{key}.npz" if cache_dir else None
    maps = None
    with _LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            maps = _CACHE[key]
    if maps is not None:
        if path is not None and not path.exists():
            _write(maps, path)
        return maps
    if path is not None and path.exists():
        try:
            z = np.load(path)
            maps = RectificationMaps(
                z["lx"], z["ly"], z["rx"], z["ry"], (z["l1"], z["l2"]), (z["r1"], z["r2"]), key
            )
        except (OSError, KeyError, ValueError):
            maps = None  # a damaged cache file is rebuilt
    if maps is None:
        maps = _build(rig, key)
        if path is not None:
            _write(maps, path)
    with _LOCK:
        _CACHE[key] = maps
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return maps


def _write(maps: RectificationMaps, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(
        tmp,
        lx=maps.left_x,
        ly=maps.left_y,
        rx=maps.right_x,
        ry=maps.right_y,
        l1=maps.left_fixed[0],
        l2=maps.left_fixed[1],
        r1=maps.right_fixed[0],
        r2=maps.right_fixed[1],
    )
    tmp.replace(path)


def rectify(cal: Calibration | StereoRig, left: np.ndarray, right: np.ndarray, **kw):
    """Remap a raw pair into the calibration's rectified geometry (maps cached)."""
    rig = _rig(cal)
    for i, im in enumerate((left, right)):
        if im.shape[:2] != (
            rig.left_model.height if not rig.rectified else rig.height,
            rig.left_model.width if not rig.rectified else rig.width,
        ):
            exp_w = rig.left_model.width if not rig.rectified else rig.width
            exp_h = rig.left_model.height if not rig.rectified else rig.height
            raise CalibrationError(
                f"image {i + 1} is {im.shape[1]} × {im.shape[0]}, the calibration is for {exp_w} × {exp_h}"
            )
    return rectification_maps(rig).remap(left, right, **kw)


def kept_hfov_deg(cal: Calibration | StereoRig, maps: RectificationMaps | None = None) -> float:
    """The horizontal field of view the rectified pair really keeps: the angle across the centre
    row's span where both rectified images have source pixels."""
    rig = _rig(cal)
    maps = maps or rectification_maps(rig)
    row = rig.height // 2
    ok = maps.valid("left")[row] & maps.valid("right")[row]
    centre = round(rig.cx)
    if not 0 <= centre < len(ok) or not ok[centre]:
        return 0.0
    # the unbroken run of valid columns through the centre
    lo = centre
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = centre
    while hi < len(ok) - 1 and ok[hi + 1]:
        hi += 1
    a = math.atan2(lo - 0.5 - rig.cx, rig.fx)
    b = math.atan2(hi + 0.5 - rig.cx, rig.fx)
    return math.degrees(b - a)
