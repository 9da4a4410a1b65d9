"""The localize contract (proto/contracts/localize.md) with small_gicp in place of our grid
matching: `stereogrid localize-gicp`.

The map's occupied cells (evidence > 0) become a point cloud; each pair's best hypotheses (the
highest weight of each feature, at least min_weight) are taken back into the rig frame through
the pair's odometry and registered onto it with GICP from the odometry, coarse to fine over the
correspondence distances. Keys, parts, rejections and the relocalize procedure are the localize
node's (LocalizeNode); the covariance is left unknown.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from annotated_types import Ge, Gt

from stereogrid.geometry import GridSpec
from stereogrid.localize.config import LocalizeNodeConfig
from stereogrid.localize.node import LocalizeNode
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.messages.pose import pose_estimate_to_msg
from stereogrid.runtime.bus import BadRequest, RpcError
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import evidence_pb2, pose_pb2


@dataclass
class GicpConfig:
    max_correspondence_m: list[float] = field(default_factory=lambda: [0.5, 0.15])
    downsample_m: Annotated[float, Gt(0)] = 0.05  # both clouds' voxel size
    min_weight: Annotated[float, Ge(0)] = 0.3
    max_iterations: Annotated[int, Ge(1)] = 50
    min_points: Annotated[int, Ge(3)] = 50


@dataclass
class GicpNodeConfig(LocalizeNodeConfig):
    gicp: GicpConfig = field(default_factory=GicpConfig)


class GicpLocalizeNode(LocalizeNode):
    service = "localize"

    def __init__(self, config: NodeConfig, settings: GicpNodeConfig | None = None):
        super().__init__(config, settings or GicpNodeConfig())
        self._map: tuple[GridSpec, np.ndarray, float, str] | None = None
        self._target = None
        self._last: tuple[np.ndarray, np.ndarray, int, int] | None = (
            None  # rig points, T, stamp, index
        )

    @property
    def has_map(self) -> bool:
        return self._target is not None

    def warm_up(self) -> None:
        import small_gicp  # noqa: F401  (fail at start, not at the first pair)

        if self.settings.map_file:
            from stereogrid.grid import EvidenceGrid

            grid = EvidenceGrid.load(self.settings.map_file)
            self.set_map(grid.spec, grid.data, map_id=self.settings.map_file)

    def set_map(
        self, spec, evidence, offset=(0, 0, 0), map_id: str = "", scale: float = 256.0
    ) -> None:
        import small_gicp

        with self._lock:
            if self._map is None:
                if tuple(offset) != (0, 0, 0) or evidence.shape != spec.dims:
                    raise ValueError(f"the first snapshot must hold the whole map ({spec.dims}), got a "
                                     f"region {evidence.shape} at {tuple(offset)}")  # fmt: skip
                if not (evidence > 0).any():
                    raise ValueError("map is empty: no cell holds positive evidence")
                full = np.array(evidence)
            else:
                mspec, full, mscale, _ = self._map
                if spec != mspec or scale != mscale:
                    raise ValueError(f"map mismatch: snapshot {spec.describe()} at {spec.origin}, scale "
                                     f"{scale}; the map's {mspec.describe()} at {mspec.origin}, {mscale}")  # fmt: skip
                i, j, k = offset
                a, b, c = evidence.shape
                full[i : i + a, j : j + b, k : k + c] = evidence
            ijk = np.argwhere(full > 0)
            pts = np.asarray(spec.origin) + (ijk + 0.5) * spec.cell_size
            self._target = small_gicp.preprocess_points(
                pts, downsampling_resolution=self.settings.gicp.downsample_m
            )
            self._map = (spec, full, scale, map_id)
            self.pyramid = None

    def _align(self, rig_points: np.ndarray, init: np.ndarray):
        import small_gicp

        g = self.settings.gicp
        src, _ = small_gicp.preprocess_points(rig_points, downsampling_resolution=g.downsample_m)
        T, result = np.asarray(init, np.float64), None
        for d in g.max_correspondence_m:
            result = small_gicp.align(
                self._target[0], src, self._target[1], init_T_target_source=T,
                registration_type="GICP", max_correspondence_distance=float(d),
                max_iterations=g.max_iterations,
            )  # fmt: skip
            T = np.asarray(result.T_target_source)
        return T, result, src.size()

    def handle_evidence(self, msg: evidence_pb2.StereoEvidence):
        t0 = time.perf_counter()
        ev = msg_to_evidence(msg)
        if ev.T_world_rig is None:
            raise MessageError("evidence has no t_world_rig (odometry pose)")
        if self._target is None:
            raise MessageError("no map yet: waiting for a grid snapshot (or a map file)")
        ids = ev.feature_id if ev.feature_id is not None else np.arange(len(ev.weights))
        order = np.lexsort((-ev.weights, ids))
        best = order[np.r_[True, ids[order][1:] != ids[order][:-1]]] if len(order) else order
        best = best[ev.weights[best] >= self.settings.gicp.min_weight]
        if len(best) < self.settings.gicp.min_points:
            raise MessageError(f"evidence: {len(best)} confident hypotheses, fewer than "
                               f"{self.settings.gicp.min_points} to register")  # fmt: skip
        Tinv = np.linalg.inv(ev.T_world_rig)
        rig = ev.endpoints[best].astype(np.float64) @ Tinv[:3, :3].T + Tinv[:3, 3]
        with self._lock:
            T, result, n = self._align(rig, ev.T_world_rig)
            map_id = self._map[3]
            self._last = (rig, T, ev.stamp_ns, ev.frame_index)
        score = float(result.num_inliers) / max(n, 1)
        self._pose.put(pose_estimate_to_msg(
            ev.T_world_rig, T, header=codec.header(ev.stamp_ns, self._seq, "world", self.source),
            score=score, converged=bool(result.converged), map_id=map_id, frame_index=ev.frame_index,
        ))  # fmt: skip
        self._seq += 1
        self.frames_done += 1
        self.counters.add(processed=1)
        self.counters.latency((time.perf_counter() - t0) * 1e3)
        self.metrics.update(score=score, converged=float(result.converged), points=float(n))
        return T

    def _relocalize(self, req: pose_pb2.RelocalizeRequest) -> pose_pb2.PoseEstimate:
        with self._lock:
            if self._target is None:
                raise RpcError("no_map", "no map yet: the localize node has had no grid snapshot")
            if self._last is None:
                raise RpcError("no_evidence", "no stereo evidence yet: nothing to match to the map")
            rig, T_last, stamp, index = self._last
            prior = T_last
            if req.HasField("prior"):
                try:
                    prior = codec.transform_to_matrix(req.prior, name="prior")
                except MessageError as exc:
                    raise BadRequest(str(exc)) from None
            T, result, n = self._align(rig, prior)
            map_id = self._map[3]
        return pose_estimate_to_msg(
            prior, T, header=codec.header(stamp, self._seq, "world", self.source),
            score=float(result.num_inliers) / max(n, 1), converged=bool(result.converged),
            map_id=map_id, frame_index=index,
        )  # fmt: skip

    def _log(self, est) -> None:
        """No rerun views of its own."""
