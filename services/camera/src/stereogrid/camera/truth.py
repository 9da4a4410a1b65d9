"""Ground truth that travels with a sim run's log: the truth grid of the run's spec as one int8
array of codes, and back.

A cell's code is a sum of flags: OCCUPIED (a surface passes through it, seen or not), FREE (seen
and in front of the first surface) and VISIBLE (its centre is in some camera's view of the run and
not hidden), the three masks of Scene.ground_truth_grid. The camera node sends the codes as a
GridSnapshot (map_id "truth", evidence_scale 1) on sg/@v1/{robot}/camera/truth_grid, latched, and
each frame's true pose beside its odometry as a PoseEstimate (prior = odometry, estimate = truth)
on sg/@v1/{robot}/camera/truth_pose, so a recorded run can be scored without rendering it again.
"""

from __future__ import annotations

import numpy as np

OCCUPIED, FREE, VISIBLE = 1, 2, 4
TRUTH_MAP_ID = "truth"


def truth_codes(occupied: np.ndarray, free: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """int8 codes of the three boolean masks (all of one shape)."""
    occ, fr, vis = (np.asarray(a, dtype=bool) for a in (occupied, free, visible))
    if not occ.shape == fr.shape == vis.shape:
        raise ValueError(f"truth masks differ in shape: {occ.shape}, {fr.shape}, {vis.shape}")
    return (occ * OCCUPIED + fr * FREE + vis * VISIBLE).astype(np.int8)


def truth_masks(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(occupied, free, visible) of an int8 code array."""
    c = np.asarray(codes)
    if c.ndim != 3 or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"truth codes must be a 3D integer array, got {c.shape} of {c.dtype}")
    if ((c < 0) | (c > OCCUPIED + FREE + VISIBLE)).any():
        raise ValueError("truth codes hold values outside 0..7: not a truth grid")
    return (c & OCCUPIED) > 0, (c & FREE) > 0, (c & VISIBLE) > 0


def truth_grid_for(scene, spec, poses) -> np.ndarray:
    """The codes of scene's truth over spec (a GridSpec), seen from the rig poses given."""
    occ, free, vis = scene.ground_truth_grid(
        spec.origin, spec.cell_size, spec.dims, poses=[np.asarray(T) for T in poses]
    )
    return truth_codes(occ, free, vis)
