"""The stereo contract (proto/contracts/stereo.md) with OpenCV SGBM in place of our correlator:
`stereogrid stereo-sgbm`, or `impl: "sgbm"` in a graph's stereo service.

Frames, the latched calibration, rectification, queueing, rejections and the evidence's parts are
the stereo node's (StereoNode); only the matching differs (stereogrid.stereo.sgbm): one hypothesis
per sampled SGBM disparity, weighted by its uniqueness and left-right agreement.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.evidence import FAR_CAP_M, evidence_to_msg
from stereogrid.runtime.node import NodeConfig
from stereogrid.stereo.config import StereoNodeConfig, search_range
from stereogrid.stereo.node import StereoNode
from stereogrid.stereo.sgbm import SgbmConfig, match
from stereogrid.v1 import stereo_frame_pb2


@dataclass
class SgbmNodeConfig(StereoNodeConfig):
    sgbm: SgbmConfig = field(default_factory=SgbmConfig)


class SgbmStereoNode(StereoNode):
    service = "stereo"

    def __init__(self, config: NodeConfig, settings: SgbmNodeConfig | None = None):
        settings = settings or SgbmNodeConfig()
        settings.sgbm.validate()
        super().__init__(config, settings)

    def warm_up(self) -> None:
        """Nothing to compile: OpenCV's matcher is native (a raw rig's rectifier compiles on its
        first pair)."""

    def process(self, msg: stereo_frame_pb2.StereoFrame, recv_ns: int | None = None,
                published_ns: int | None = None) -> bool:  # fmt: skip
        recv_ns = recv_ns or time.monotonic_ns()
        admitted = self._admit(msg)
        if admitted is None:
            return False
        calib, frame, where = admitted
        g = calib.geometry
        T_world_rig = frame["T_world_rig"] if frame["T_world_rig"] is not None else np.eye(4)
        t0 = time.perf_counter()
        try:
            left, right = calib.rectifier.rectify(frame["left"], frame["right"])
            left = np.clip(np.rint(left), 0, 255).astype(np.uint8)
            right = np.clip(np.rint(right), 0, 255).astype(np.uint8)
            r = match(left, right, search_range(g, self.settings.stereo), self.settings.sgbm)
        except ValueError as exc:
            self.counters.reject(f"{where}: {exc}")
            return False
        t_match = time.perf_counter()
        fb = g.fx * g.baseline_m
        d = r.disparity.astype(np.float64)
        z = fb / d
        u, v = r.feature_px[:, 0].astype(np.float64), r.feature_px[:, 1].astype(np.float64)
        cam = np.stack([(u - g.cx) / g.fx * z, (v - g.cy) / g.fy * z, z], axis=1)
        T = T_world_rig @ g.T_rig_left
        endpoints = cam @ T[:3, :3].T + T[:3, 3]
        right_origin = T[:3, :3] @ np.array([g.baseline_m, 0.0, 0.0]) + T[:3, 3]
        with np.errstate(divide="ignore"):
            bounds = np.stack([fb / (d + 1.0), np.where(d > 1.0, fb / (d - 1.0), FAR_CAP_M)], 1)
        ids = np.arange(len(d), dtype=np.uint32)
        parts = self.settings.evidence_parts
        chunks = np.array_split(np.arange(len(d)), parts)
        header = codec.header(frame["stamp_ns"], self._frames_done, "world", self.source)
        for q, rows in enumerate(chunks):
            self._evidence.put(evidence_to_msg(
                T[:3, 3], right_origin, endpoints[rows], r.weight[rows], r.disparity[rows],
                header=header, feature_px=r.feature_px[rows], feature_id=ids[rows],
                depth_bounds=np.minimum(bounds[rows], FAR_CAP_M), T_world_rig=T_world_rig,
                rig_id=frame["rig_id"] or calib.rig_id, frame_index=frame["frame_index"], part=q,
                parts=parts, frame_published_ns=published_ns or 0,
            ))  # fmt: skip
        t_end = time.perf_counter()
        self._frames_done += 1
        self.counters.add(processed=1)
        self.counters.latency((time.monotonic_ns() - recv_ns) / 1e6)
        self.metrics.update(
            hypotheses=len(d), valid_pixels=r.valid_pixels, match_ms=(t_match - t0) * 1e3,
            stereo_ms=(t_end - t0) * 1e3,
            mean_weight=float(r.weight.mean()) if len(d) else 0.0,
        )  # fmt: skip
        return True
