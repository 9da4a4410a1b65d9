"""The localize commands are registered; the local grid builder and the evaluation helpers behave."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.cli.main import build_parser
from stereogrid.geometry import rig_pose
from stereogrid.grid import SensorModel
from stereogrid.localize import FrameEvidence, LocalGridBuilder, LocalGridConfig, errors
from stereogrid.localize.evaluate import drifting_odometry
from stereogrid.localize.node import model_from_evidence
from stereogrid.messages.evidence import StereoEvidence


def test_commands_are_registered():
    parser = build_parser()
    args = parser.parse_args(["eval", "localize", "--json", "kitti:/nowhere"])
    assert args.sources == ["kitti:/nowhere"] and args.json
    args = parser.parse_args(["bench", "localize", "--json", "--repeats", "3"])
    assert args.repeats == 3
    args = parser.parse_args(["localize", "--map", "m.sggrid"])
    assert args.map == "m.sggrid"
    args = parser.parse_args(["eval", "localize"])
    assert args.carpet == "weak" and args.floor_z is None
    args = parser.parse_args(["eval", "localize", "--carpet", "textured", "--floor-z", "0"])
    assert args.carpet == "textured" and args.floor_z == 0.0
    with pytest.raises(SystemExit):
        parser.parse_args(["eval", "localize", "--carpet", "shag"])


def test_eval_refuses_an_unknown_source():
    parser = build_parser()
    args = parser.parse_args(["eval", "localize", "--skip-office", "euroc:/x"])
    with pytest.raises(SystemExit, match="kitti:PATH"):
        args.func(args)


def test_drifting_odometry_drifts_as_asked():
    truth = [rig_pose(0.5 * k, 0.0, 1.0) for k in range(21)]  # 10 m straight
    odo = drifting_odometry(truth, scale_error=0.02, yaw_deg_per_m=0.5)
    dt, _dang, dyaw = errors(odo[-1], truth[-1])
    assert dyaw == pytest.approx(5.0, abs=1e-6)  # 0.5 deg/m over 10 m
    assert dt > 0.2  # the scale error alone is 20 cm
    assert errors(odo[0], truth[0])[0] == 0.0


def test_local_grid_builder_keeps_the_last_frames_in_the_rig_frame():
    model = SensorModel(focal_px=500.0, baseline_m=0.15, disparity_sigma_px=0.25)
    cfg = LocalGridConfig(frames=2, x_range=(-0.5, 4.0), y_range=(-2.0, 2.0), z_range=(-1.0, 1.0))
    b = LocalGridBuilder(model, 0.05, cfg)
    with pytest.raises(ValueError, match="no frames"):
        b.build()
    rng = np.random.default_rng(0)
    for k in range(3):
        T = rig_pose(10.0 + 0.2 * k, 5.0, 1.0, yaw=0.1)
        # a wall 3 m ahead of the rig, seen from both cameras
        p_rig = np.stack(
            [np.full(300, 3.0), rng.uniform(-1, 1, 300), rng.uniform(-0.5, 0.5, 300)], 1
        )
        p = p_rig @ T[:3, :3].T + T[:3, 3]
        left = T[:3, 3]
        right = left - T[:3, 1] * 0.15
        b.add(FrameEvidence(p, left, right, np.full(300, 0.9), np.full(300, model.fb / 3.0), T))
    assert len(b.frames) == 2
    _grid, cloud = b.build()
    assert cloud.n_occupied > 50 and cloud.n_free > 50
    occ = cloud.occupied_points
    # in the rig frame of the newest frame the walls sit at x = 3.0 (newest) and 3.2 (previous)
    assert np.percentile(occ[:, 0], 5) > 2.7 and np.percentile(occ[:, 0], 95) < 3.5
    assert not math.isnan(float(occ.mean()))


def test_model_from_evidence_recovers_focal_length_and_baseline():
    d = np.array([10.0, 20.0, 40.0], np.float32)
    fb = 500.0 * 0.15
    ev = StereoEvidence(
        left_origin=np.zeros(3), right_origin=np.array([0.0, -0.15, 0.0]),
        endpoints=np.zeros((3, 3)), weights=np.ones(3), disparities=d,
        depth_bounds=np.stack([fb / (d + 1), fb / (d - 1)], 1).astype(np.float32),
    )  # fmt: skip
    m = model_from_evidence(ev)
    assert m.baseline_m == pytest.approx(0.15) and m.focal_px == pytest.approx(500.0, rel=1e-5)
