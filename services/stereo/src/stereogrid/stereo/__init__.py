"""stereogrid stereo service: rectification, vertical alignment, interest operator, multi-peak
correlator and weighted 3D hypotheses (the 1996 report's crayfish stereo stage).

    from stereogrid.geometry import StereoRig
    from stereogrid.stereo import StereoConfig, match_pair, triangulate
    rig = StereoRig(width, height, fx, fy, cx, cy, baseline_m)   # its rectified geometry
    result = match_pair(left_rect, right_rect, rig, config)
    ev = triangulate(result, rig, T_world_rig)

Pure numpy/numba/OpenCV; the bus lives in node.py and the commands in cli.py.
"""

from stereogrid.stereo.align import Alignment, check_vertical_alignment
from stereogrid.stereo.config import (
    AlignmentConfig,
    CorrelatorConfig,
    InterestConfig,
    StereoConfig,
    search_range,
)
from stereogrid.stereo.correlate import (
    Curves,
    Hypotheses,
    MatchResult,
    correlate,
    match_pair,
    match_pair_parts,
    peaks,
)
from stereogrid.stereo.interest import Features, highpass, interest_map, select
from stereogrid.stereo.rectify import Rectifier, rectify_pair, shift_rows
from stereogrid.stereo.triangulate import Evidence3D, points_in_left, triangulate


def warm_up() -> None:
    """Compile every kernel (numba caches them on disk) on a small textured pair."""
    import numpy as np

    rng = np.random.default_rng(0)
    left = rng.uniform(0, 255, (48, 64)).astype(np.float32)
    right = np.roll(left, -3, axis=1)
    cfg = StereoConfig(disparity_range=[0, 8])
    from stereogrid.geometry import StereoRig

    geom = StereoRig(64, 48, 50.0, 50.0, 32.0, 24.0, 0.1)
    result = match_pair(left, right, geom, cfg, return_curves=True)
    triangulate(result, geom)
    check_vertical_alignment(left, right, geom, cfg)
    shift_config = StereoConfig(disparity_range=[0, 8])
    shift_config.correlator.window_shift = 0
    match_pair(left, right, geom, shift_config)
    # every window of both images: the interest kernel on whole images (the half scheme reads
    # views of them, another compiled specialisation)
    full = StereoConfig(disparity_range=[0, 8])
    full.interest.scheme = "full_both"
    match_pair(left, right, geom, full)
    # a raw rig's remap (the permute kernel on AVX-512 machines), from uint8 images as cameras give
    ys, xs = np.mgrid[0:48, 0:64].astype(np.float32)
    maps = ((xs + 0.5, ys + 0.25), (xs, ys))
    Rectifier(maps, (64, 48)).rectify(left.astype(np.uint8), right.astype(np.uint8))
    Rectifier(maps, (64, 48)).rectify(left, right)  # float32 sources (RGB, 16-bit, float)


__all__ = [
    "Alignment",
    "AlignmentConfig",
    "CorrelatorConfig",
    "Curves",
    "Evidence3D",
    "Features",
    "Hypotheses",
    "InterestConfig",
    "MatchResult",
    "Rectifier",
    "StereoConfig",
    "check_vertical_alignment",
    "correlate",
    "highpass",
    "interest_map",
    "match_pair",
    "match_pair_parts",
    "peaks",
    "points_in_left",
    "rectify_pair",
    "search_range",
    "select",
    "shift_rows",
    "triangulate",
    "warm_up",
]
