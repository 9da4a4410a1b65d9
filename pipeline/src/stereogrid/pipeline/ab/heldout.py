"""Held-out image agreement on a real log (no truth grid): every N-th recorded frame is left out of
the replay, and each variant's final map is scored against those frames' OpenCV SGBM points at
the frames' own poses, with `eval heldout`'s scoring (pipeline/evaluate.py: `sgbm_matcher`,
`sgbm_points`, `heldout_scores`): the fraction of points in or next to an occupied cell (hit) and
the fraction in a cell the map calls empty (contradict)."""

from __future__ import annotations

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.pipeline.evaluate import heldout_scores, sgbm_matcher, sgbm_points
from stereogrid.v1 import calibration_pb2, stereo_frame_pb2

from .log import ABError, RecordedRun


def split(log: RecordedRun, frames: int, every: int) -> tuple[list, list]:
    """(replayed, held out) of the log's first `frames` frames (0: all): index % every == 0 held."""
    chosen = log.frames[: frames or None]
    held = [f for i, f in enumerate(chosen) if i % every == 0]
    kept = [f for i, f in enumerate(chosen) if i % every != 0]
    if not held or not kept:
        raise ABError(f"--heldout {every}: {len(chosen)} frames leave nothing to hold out or map")
    return kept, held


def points(log: RecordedRun, held: list, configs: dict[str, dict]) -> tuple[np.ndarray, dict]:
    """The held-out frames' SGBM points in the world (the frames' poses: the dataset's truth where
    the frame carries it, else its odometry), with the graph's stereo depth range and the grid's
    evidence range; and what they came from."""
    from stereogrid.grid import SensorModelConfig
    from stereogrid.runtime.config import validated
    from stereogrid.stereo import search_range
    from stereogrid.stereo.config import StereoNodeConfig

    rig = msg_to_calibration(calibration_pb2.StereoCalibration.FromString(log.calibration))
    if not rig.rectified:
        raise ABError("--heldout: the log's calibration is of a raw rig; the held-out scoring "
                      "takes rectified frames (a dataset's)")  # fmt: skip
    stereo = validated(StereoNodeConfig, dict(configs.get("stereo", {})), "stereo").stereo
    d_range = search_range(rig, stereo)
    max_range = float((configs["grid"].get("model") or {}).get(
        "max_range_m", SensorModelConfig.max_range_m))  # fmt: skip
    matcher = sgbm_matcher(d_range)
    pts, used = [], []
    for stamp, payload in held:
        f = msg_to_stereo_frame(stereo_frame_pb2.StereoFrame.FromString(payload))
        T = f["T_world_rig_truth"] if f["T_world_rig_truth"] is not None else f["T_world_rig"]
        if T is None:
            raise ABError(f"--heldout: frame {f['frame_index']} (stamp {stamp}) has no pose")
        pts.append(sgbm_points(matcher, f["left"], f["right"], rig, T, max_range)[0])
        used.append(int(f["frame_index"]))
    out = np.concatenate(pts) if pts else np.zeros((0, 3))
    return out, {"frames": used, "disparity_range": list(d_range), "max_range_m": max_range}


def score(pts: np.ndarray, evidence: np.ndarray, units: tuple[float, float], spec) -> dict:
    """eval heldout's hit / contradict of one map (classified by units: occupied at or above,
    free at or below, in evidence units)."""
    classes = np.zeros(evidence.shape, np.int8)
    classes[evidence >= units[0]] = 1
    classes[evidence <= units[1]] = -1
    if not isinstance(spec, GridSpec):
        spec = GridSpec(tuple(spec.origin), spec.cell_size, tuple(spec.dims))
    return heldout_scores(pts, classes, spec)
