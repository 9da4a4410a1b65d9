"""The kits' inputs: the synthetic office's frames with their exact depth, and what our own
upstream would send from them (evidence, a map), so that every contract is driven by data whose
truth the kit knows."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from stereogrid.camera import StereoPair, open_source
from stereogrid.geometry import GridSpec, StereoRig
from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg
from stereogrid.messages.evidence import evidence_to_msg
from stereogrid.messages.frame import stereo_frame_to_msg
from stereogrid.v1 import calibration_pb2, evidence_pb2, stereo_frame_pb2

SOURCE = "sim:office"
# the office (6 x 6 x 2 m) at 4.7 cm cells: what deploy/local.json5's grid covers
OFFICE_SPEC = GridSpec((0.0, 0.0, 0.0), 0.046875, (128, 128, 43))


@dataclass(frozen=True)
class Office:
    rig: StereoRig
    pairs: tuple[StereoPair, ...]

    def calibration(self) -> calibration_pb2.StereoCalibration:
        return calibration_to_msg(self.rig, header=codec.header(self.pairs[0].stamp_ns))

    def frame(self, i: int) -> stereo_frame_pb2.StereoFrame:
        p = self.pairs[i]
        return stereo_frame_to_msg(
            p.left, p.right, header=codec.header(p.stamp_ns, i, "rig", "camera/conform"),
            T_world_rig=p.T_world_rig, rig_id=self.rig.rig_id,
            calibration_id=self.rig.calibration_id, frame_index=p.index,
        )  # fmt: skip

    def T_world_left(self, i: int, truth: bool = False) -> np.ndarray:
        p = self.pairs[i]
        T = p.T_world_rig_truth if truth else p.T_world_rig
        return T @ self.rig.T_rig_left


@functools.lru_cache(maxsize=4)
def office(frames: int = 3, seed: int = 0, every: int = 3) -> Office:
    """`frames` office pairs, `every` poses apart (so that they see different parts of it)."""
    src = open_source(SOURCE, seed=seed)
    pairs = tuple(src[i * every] for i in range(frames))
    return Office(src.rig, pairs)


@dataclass
class TruthEvidence:
    """One hypothesis per sampled pixel at its exact depth, placed as a stereo stage would place
    it (at the frame's odometry, or at the truth)."""

    left_origin: np.ndarray
    right_origin: np.ndarray
    endpoints: np.ndarray  # N x 3 world
    disparity: np.ndarray
    feature_px: np.ndarray
    depth: np.ndarray


def truth_evidence(o: Office, i: int, *, stride: int = 8, truth_pose: bool = False,
                   max_depth: float = 8.0) -> TruthEvidence:  # fmt: skip
    rig, p = o.rig, o.pairs[i]
    depth = p.gt.depth_left
    v, u = np.mgrid[stride // 2 : rig.height : stride, stride // 2 : rig.width : stride]
    z = depth[v, u]
    ok = np.isfinite(z) & (z > 0.3) & (z < max_depth)
    u, v, z = u[ok].astype(np.float64), v[ok].astype(np.float64), z[ok].astype(np.float64)
    pts = np.stack([(u - rig.cx) / rig.fx * z, (v - rig.cy) / rig.fy * z, z], axis=1)
    T = o.T_world_left(i, truth=truth_pose)
    world = pts @ T[:3, :3].T + T[:3, 3]
    right = T[:3, :3] @ np.array([rig.baseline_m, 0, 0]) + T[:3, 3]
    return TruthEvidence(
        T[:3, 3].copy(), right, world, rig.fx * rig.baseline_m / z, np.stack([u, v], axis=1), z
    )


def evidence_message(o: Office, i: int, ev: TruthEvidence, *, seq: int, part: int = 0,
                     parts: int = 1, rows: slice | None = None) -> evidence_pb2.StereoEvidence:  # fmt: skip
    """The evidence (or the rows of one part of it) as our stereo service sends it."""
    rows = rows or slice(None)
    d = ev.disparity[rows]
    fb = o.rig.fx * o.rig.baseline_m
    bounds = np.stack([fb / (d + 1.0), np.where(d > 1.0, fb / np.maximum(d - 1.0, 1e-9), 1e6)], 1)
    p = o.pairs[i]
    ids = np.arange(len(ev.disparity), dtype=np.uint32)[rows]
    return evidence_to_msg(
        ev.left_origin, ev.right_origin, ev.endpoints[rows], np.full(len(d), 0.9), d,
        header=codec.header(p.stamp_ns, seq, "world", "stereo/conform"),
        feature_px=ev.feature_px[rows], feature_id=ids, depth_bounds=np.minimum(bounds, 1e6),
        T_world_rig=p.T_world_rig, rig_id=o.rig.rig_id, frame_index=p.index, part=part,
        parts=parts,
    )  # fmt: skip


def truth_map(o: Office, spec: GridSpec = OFFICE_SPEC):
    """The office's exact map as evidence (int16 log-odds units, and their scale) on `spec`:
    occupied cells strongly positive, the free cells its cameras see negative, the rest 0."""
    from stereogrid.grid import EVIDENCE_SCALE

    scene = open_source(SOURCE, seed=0).scene
    poses = [p.T_world_rig_truth for p in o.pairs]
    occ, free, _ = scene.ground_truth_grid(
        spec.origin, spec.cell_size, spec.dims, poses=poses, rig=o.rig
    )
    ev = np.zeros(spec.dims, np.int16)
    ev[np.asarray(free)] = int(-2 * EVIDENCE_SCALE)
    ev[np.asarray(occ)] = int(4 * EVIDENCE_SCALE)
    return ev, float(EVIDENCE_SCALE)
