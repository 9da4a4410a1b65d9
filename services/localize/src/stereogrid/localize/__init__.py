"""stereogrid localize service: coarse-to-fine grid-to-grid registration, continuous localization and
relocalization (the 1996 report's proposed registration, built).

    from stereogrid.localize import MapPyramid, cloud_from_grid, register, global_localize
    pyr = MapPyramid.from_grid(map_grid)                 # occupied / free fields, mean + max pyramids
    cloud = cloud_from_grid(local.spec, local.data)      # occupied and free cells of a local grid
    reg = register(pyr, cloud, prior, window_m=0.5, window_deg=20)   # B&B 3-DoF, then 6-DoF refine
    reg.pose, reg.covariance, reg.converged
    lost = global_localize(pyr, cloud)                   # whole map, every heading

    loc = ContinuousLocalizer(pyr, sensor_model)         # frames in order: evidence + odometry
    est = loc.step(FrameEvidence(...))

Pure numpy/numba; the bus lives in node.py, the commands in cli.py.
"""

from stereogrid.localize.cloud import FREE, OCCUPIED, LocalCloud, cloud_from_grid
from stereogrid.localize.continuous import ContinuousConfig, ContinuousLocalizer, Estimate
from stereogrid.localize.local import FrameEvidence, LocalGridBuilder, LocalGridConfig, local_grid
from stereogrid.localize.poses import errors, perturb
from stereogrid.localize.pyramid import FieldConfig, MapPyramid
from stereogrid.localize.search import (
    RefineConfig,
    RefineResult,
    Registration,
    SearchConfig,
    SearchResult,
    global_localize,
    refine_6dof,
    register,
    score_pose,
    score_surfaces,
    search_3dof,
)


def warm_up() -> None:
    """Compile every kernel (numba caches them on disk) on a tiny map."""
    import numpy as np

    from stereogrid.geometry import GridSpec

    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (16, 16, 8))
    ev = np.zeros(spec.dims, np.int16)
    ev[4:12, 8, 2:6] = 800
    ev[4:12, 2:8, 1] = -400
    pyr = MapPyramid(spec, ev)
    pyr.update(ev[:4, :4, :4], (0, 0, 0))
    pts = spec.cell_to_world(np.argwhere(ev != 0))
    kinds = (ev[ev != 0] > 0).astype(np.int8)
    cloud = LocalCloud(pts, kinds, np.ones(len(pts)))
    T = np.eye(4)
    search_3dof(pyr, cloud, T, window_m=0.3, window_deg=5)
    search_3dof(pyr, cloud, T, window_m=0.3, leaf_level=1, full_turn=True)
    refine_6dof(pyr, cloud, T)
    score_pose(pyr, cloud, T, trilinear=False)
    score_surfaces(pyr, cloud, T, window_m=0.3)


__all__ = [
    "FREE",
    "OCCUPIED",
    "ContinuousConfig",
    "ContinuousLocalizer",
    "Estimate",
    "FieldConfig",
    "FrameEvidence",
    "LocalCloud",
    "LocalGridBuilder",
    "LocalGridConfig",
    "MapPyramid",
    "RefineConfig",
    "RefineResult",
    "Registration",
    "SearchConfig",
    "SearchResult",
    "cloud_from_grid",
    "errors",
    "global_localize",
    "local_grid",
    "perturb",
    "refine_6dof",
    "register",
    "score_pose",
    "score_surfaces",
    "search_3dof",
    "warm_up",
]
