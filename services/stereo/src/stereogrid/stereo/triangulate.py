"""Hypotheses to 3D: endpoints in the world frame, both camera origins, the depth span of ±1 px."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import StereoRig, back_project, check_rigid
from stereogrid.stereo._kernels import triangulate as triangulate_kernels


@dataclass
class Evidence3D:
    """One row per triangulated hypothesis (hypotheses with disparity <= 0 are left out)."""

    endpoints: np.ndarray  # (N, 3) float64 world
    left_origin: np.ndarray  # (3,) world
    right_origin: np.ndarray  # (3,) world
    depth: np.ndarray  # (N,) depth along the left optical axis (m)
    depth_bounds: np.ndarray  # (N, 2): depth at disparity + 1 px, at disparity - 1 px (inf if <= 0)
    feature_px: np.ndarray  # (N, 2) left rectified pixel
    disparity: np.ndarray  # (N,)
    weight: np.ndarray  # (N,)
    feature_id: np.ndarray  # (N,)
    dropped: int = 0  # hypotheses without a finite depth

    def __len__(self) -> int:
        return int(self.endpoints.shape[0])

    @staticmethod
    def concat(parts: list[Evidence3D]) -> Evidence3D:
        """The pieces of one pair (the same camera centres), in order, as one."""
        if not parts:
            raise ValueError("no parts to join")

        def cat(name):
            return np.concatenate([getattr(p, name) for p in parts])

        return Evidence3D(
            endpoints=cat("endpoints"),
            left_origin=parts[0].left_origin,
            right_origin=parts[0].right_origin,
            depth=cat("depth"),
            depth_bounds=cat("depth_bounds"),
            feature_px=cat("feature_px"),
            disparity=cat("disparity"),
            weight=cat("weight"),
            feature_id=cat("feature_id"),
            dropped=sum(p.dropped for p in parts),
        )


def points_in_left(feature_px: np.ndarray, disparity: np.ndarray, rig: StereoRig) -> np.ndarray:
    """(N, 3) points in the rectified left camera frame (x right, y down, z forward)."""
    return back_project(feature_px, disparity, rig.fx, rig.fy, rig.cx, rig.cy, rig.baseline_m)


def triangulate(result, rig: StereoRig, T_world_rig: np.ndarray | None = None) -> Evidence3D:
    """The 3D endpoint of every hypothesis of a MatchResult, in the world frame through T_world_rig
    (in the rig's rectified geometry; its T_rig_left places the left camera)."""
    rig.check_metric("triangulation")
    T_wr = np.eye(4) if T_world_rig is None else check_rigid(T_world_rig, "T_world_rig")
    T_wl = T_wr @ rig.T_rig_left
    d = np.asarray(result.disparity)
    px = np.asarray(result.feature_px).reshape(-1, 2)
    if d.shape[0] != px.shape[0]:
        raise ValueError("disparity and feature_px must have the same number of rows")
    px = np.array(px, dtype=np.float64, order="C")  # copies: the evidence owns its arrays
    d = np.array(d, dtype=np.float64)
    keep, endpoints, depth, depth_bounds = triangulate_kernels.triangulate_rows(
        px,
        d,
        float(rig.fx),
        float(rig.fy),
        float(rig.cx),
        float(rig.cy),
        float(rig.baseline_m),
        np.ascontiguousarray(T_wl, dtype=np.float64),
    )
    weight = np.array(result.weight, dtype=np.float64)
    feature_id = np.array(result.feature_id)
    if keep.shape[0] < d.shape[0]:  # some rows without a finite depth (else all kept, in order)
        px, d, weight, feature_id = px[keep], d[keep], weight[keep], feature_id[keep]
    finite = np.isfinite(endpoints).all(axis=1)
    if not finite.all():  # a finite depth whose endpoint overflows (a pixel far off the image,
        # found by tests/properties): no endpoint, no hypothesis
        px, d, weight, feature_id = px[finite], d[finite], weight[finite], feature_id[finite]
        endpoints, depth, depth_bounds = endpoints[finite], depth[finite], depth_bounds[finite]
        keep = keep[finite]
    left_origin = T_wl[:3, 3].copy()
    right_origin = T_wl[:3, :3] @ np.array([rig.baseline_m, 0.0, 0.0]) + T_wl[:3, 3]
    return Evidence3D(
        endpoints=endpoints,
        left_origin=left_origin,
        right_origin=right_origin,
        depth=depth,
        depth_bounds=depth_bounds,
        feature_px=px,
        disparity=d,
        weight=weight,
        feature_id=feature_id,
        dropped=int(np.asarray(result.disparity).shape[0] - keep.shape[0]),
    )
