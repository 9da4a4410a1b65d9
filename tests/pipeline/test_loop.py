"""The loop closed over the bus: camera (sim:office_moving with drifting odometry) -> stereo ->
grid (forgetting on, use_localized_poses) and localize (against the grid's live snapshots), each
node on its own thread with its own zenoh session, all through a loopback router.

Scored against the sim's exact truth: localize's per-frame error, the raw odometry's, and the map
the grid built at the corrected poses beside maps of the same evidence (recorded off the bus)
thrown at the true poses and at the odometry, with the same forgetting."""

from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import pytest

from stereogrid.camera import open_source
from stereogrid.camera.config import CameraConfig
from stereogrid.camera.node import CameraNode
from stereogrid.geometry import invert
from stereogrid.grid import EvidenceGrid, Forgetting
from stereogrid.grid.config import GridModelConfig, GridNodeConfig
from stereogrid.grid.node import GridNode
from stereogrid.localize import errors
from stereogrid.localize.config import LocalizeNodeConfig
from stereogrid.localize.node import LocalizeNode
from stereogrid.messages import codec
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.pipeline import PipelineConfig, score_map
from stereogrid.pipeline.grids import parse_grid
from stereogrid.runtime import bus, keys
from stereogrid.runtime.config import to_dict
from stereogrid.runtime.node import NodeConfig
from stereogrid.stereo.config import StereoNodeConfig
from stereogrid.stereo.node import StereoNode
from stereogrid.v1 import evidence_pb2, grid_pb2, pose_pb2

ROBOT = "robot1"
FRAMES = 20  # the whole office route (14.2 m)
# placement error off: frame 0's odometry then is the truth, so the live map's frame (which
# starts at the odometry) is the truth's, and errors against the truth are the loop's own
SOURCE = (
    "sim:office_moving?odometry_drift_fraction=0.02&odometry_drift_deg_per_m=0.5"
    f"&placement_error_m=0&placement_error_deg=0&frames={FRAMES}"
)


def _wait(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _thrown(spec, messages, poses, model, forgetting, rays) -> EvidenceGrid:
    """The recorded evidence (odometry-placed) thrown frame by frame at the given poses."""
    grid = EvidenceGrid(spec, forgetting=forgetting)
    for index in sorted(messages):
        grid.begin_sensing()
        for msg in messages[index]:
            ev = msg_to_evidence(msg)
            ev = ev.moved(poses[index] @ invert(ev.T_world_rig))
            grid.insert_stereo(ev.left_origin, ev.right_origin, ev.endpoints, ev.weights,
                               ev.disparities, model, rays=rays)  # fmt: skip
        grid.end_sensing()
    return grid


@pytest.fixture(scope="module")
def loop():
    t_start = time.monotonic()
    cfg = PipelineConfig()
    src = open_source(SOURCE)  # poses only: nothing rendered here
    spec = parse_grid(cfg.grid, src, cfg)
    port = bus.free_port()
    router = bus.open_session(
        bus.BusConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], connect=[],
                      multicast_scouting=False)
    )  # fmt: skip
    grid_cfg = GridNodeConfig(
        origin=tuple(spec.origin), cell_size=spec.cell_size, dims=tuple(spec.dims),
        rays=cfg.rays, thresholds=cfg.thresholds, queue_size=64, snapshot_period_s=0.05,
        model=GridModelConfig(focal_px=float(src.rig.fx), baseline_m=float(src.rig.baseline_m),
                              **to_dict(cfg.model)),
        use_localized_poses=True,
    )  # fmt: skip
    assert grid_cfg.forgetting.enabled, "the live grid forgets (a moved chair must clear)"

    def config(name):
        return NodeConfig(robot=ROBOT, node_id=name, bus=bus.loopback(port, listen=False),
                          status_period_s=0.5)  # fmt: skip

    nodes = {
        "grid": GridNode(config("grid"), grid_cfg),
        "localize": LocalizeNode(config("localize"), LocalizeNodeConfig(model=cfg.model)),
        "stereo": StereoNode(
            config("stereo"),
            StereoNodeConfig(stereo=cfg.stereo, queue_size=64, in_order=True, rerun_curves=0),
        ),
        "camera": CameraNode(
            config("camera"),
            CameraConfig(source=SOURCE, rate_hz=0.0, congestion="block", exit_at_end=False,
                         wait_for_subscriber_s=60.0, settle_s=1.0,
                         pace_topic=keys.topic(ROBOT, "grid", "updates"), pace_timeout_s=20.0),
        ),
    }  # fmt: skip
    client = bus.open_session(bus.loopback(port, listen=False))
    estimates: dict[int, pose_pb2.PoseEstimate] = {}
    evidence: dict[int, list] = defaultdict(list)
    subs = [
        bus.Subscriber(client, keys.topic(ROBOT, "localize", "pose"), pose_pb2.PoseEstimate,
                       callback=lambda r: estimates.__setitem__(r.message.frame_index, r.message)),
        bus.Subscriber(client, keys.topic(ROBOT, "stereo", "evidence"),
                       evidence_pb2.StereoEvidence, queue_size=1000,
                       callback=lambda r: evidence[r.message.frame_index].append(r.message)),
    ]  # fmt: skip
    threads = []
    try:
        for name in ("grid", "localize", "stereo", "camera"):  # the camera once the rest listen
            t = threading.Thread(target=nodes[name].run, kwargs={"install_signals": False},
                                 daemon=True, name=name)  # fmt: skip
            t.start()
            threads.append(t)
            ready = {"grid": "_sub", "localize": "_rpc", "stereo": "_frames"}.get(name)
            if ready:  # subscribed (warm_up compiles first)
                assert _wait(lambda n=nodes[name], a=ready: getattr(n, a) is not None, 120), name
        grid = nodes["grid"]
        done = _wait(lambda: grid.grid is not None and grid.grid.updates >= FRAMES, 300)
        assert done, {n: (x.counters.received, x.counters.last_error) for n, x in nodes.items()}
        assert _wait(lambda: len(estimates) >= FRAMES - 1, 30), sorted(estimates)
        snap = bus.call(client, keys.procedure(ROBOT, "grid", "snapshot"),
                        grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot, timeout=30)  # fmt: skip
        yield {
            "src": src, "spec": spec, "cfg": cfg, "grid_cfg": grid_cfg, "nodes": nodes,
            "estimates": dict(estimates), "evidence": dict(evidence),
            "snapshot": msg_to_snapshot(snap), "wall_s": time.monotonic() - t_start,
        }  # fmt: skip
    finally:
        for s in subs:
            s.close()
        for n in nodes.values():
            n.request_stop()
        for t in threads:
            t.join(30)
        client.close()
        router.close()


def test_localize_holds_the_drifting_robot_to_about_a_cell(loop):
    src, spec, est = loop["src"], loop["spec"], loop["estimates"]
    cell = spec.cell_size
    assert set(est) == set(range(FRAMES)), "every frame (those before the first map held for it)"
    err = {i: errors(codec.transform_to_matrix(m.estimate), src.poses_truth[i])[0] / cell
           for i, m in est.items()}  # fmt: skip
    odo = {i: errors(src.poses_odometry[i], src.poses_truth[i])[0] / cell for i in est}
    for i, m in est.items():  # the message's prior is the frame's odometry (T_world_odom)
        assert np.allclose(codec.transform_to_matrix(m.prior), src.poses_odometry[i], atol=1e-6)
    worst, worst_odo = max(err.values()), max(odo.values())
    print(f"\nloop: localize worst {worst:.2f} cells (mean {np.mean(list(err.values())):.2f}), "
          f"odometry worst {worst_odo:.2f} cells; {loop['wall_s']:.0f} s")  # fmt: skip
    grid = loop["nodes"]["grid"]
    assert grid.metrics["poses_applied_own"] >= FRAMES - 2, grid.metrics
    # The chair that rolls past the row ends pulls the registrations east, against a map that
    # still half holds it where it was: the static office stays within 0.9 cells (README); the
    # moving one within 1.5 (measured 1.1-1.4), against the odometry's 8
    assert worst <= 1.5, err
    assert worst_odo > 3 * worst


def test_the_map_at_corrected_poses_scores_as_the_true_poses_map(loop):
    src, spec, cfg, gc = loop["src"], loop["spec"], loop["cfg"], loop["grid_cfg"]
    snap = loop["snapshot"]
    assert snap.spec == spec and snap.updates == FRAMES
    assert len(loop["evidence"]) == FRAMES
    occ, free, vis = src.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    live = EvidenceGrid(spec)
    live.data[...] = snap.evidence

    def f1(grid):
        c = grid.classify(cfg.thresholds.occupied, cfg.thresholds.free)
        return score_map(c == 1, c == -1, occ, free, vis)["f1"]

    model, fg = gc.model.build(), Forgetting(**vars(gc.forgetting))
    truth = _thrown(spec, loop["evidence"], src.poses_truth, model, fg, gc.rays)
    odom = _thrown(spec, loop["evidence"], src.poses_odometry, model, fg, gc.rays)
    scores = {"loop": f1(live), "truth": f1(truth), "odometry": f1(odom)}
    print(f"\nloop F1 {scores['loop']:.4f}, true poses {scores['truth']:.4f}, "
          f"odometry {scores['odometry']:.4f}")  # fmt: skip
    assert scores["loop"] >= scores["truth"] - 0.02, scores
    assert scores["odometry"] < scores["loop"] - 0.05, scores
    # forgetting on does not ruin the map: the truth-pose map with it against one without
    kept = _thrown(spec, loop["evidence"], src.poses_truth, model, Forgetting(), gc.rays)
    assert scores["truth"] >= f1(kept) - 0.03, (scores, f1(kept))
