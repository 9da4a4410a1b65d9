"""The conformance kit (`stereogrid conform`) against our four services, run on threads of this
process beside the kit over a real loopback zenoh session, and against a deliberately broken
stereo service written here with zenoh alone: it must fail, on the line that names its fault."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
import zenoh

from stereogrid.cli import conform
from stereogrid.cli.conform import inputs
from stereogrid.grid.config import GridModelConfig, GridNodeConfig
from stereogrid.grid.node import GridNode
from stereogrid.localize.node import LocalizeNode
from stereogrid.messages import codec
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.messages.evidence import evidence_to_msg
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.planner.node import PlannerNode
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import NodeConfig
from stereogrid.stereo.node import StereoNode
from stereogrid.v1 import calibration_pb2, status_pb2, stereo_frame_pb2


def _office_grid() -> GridNodeConfig:
    s = inputs.OFFICE_SPEC
    return GridNodeConfig(origin=s.origin, cell_size=s.cell_size, dims=s.dims,
                          model=GridModelConfig(focal_px=554.2562584220408),
                          snapshot_period_s=0.5)  # fmt: skip


NODES = {
    "stereo": lambda c: StereoNode(c),
    "grid": lambda c: GridNode(c, _office_grid()),
    "localize": lambda c: LocalizeNode(c),
    "planner": lambda c: PlannerNode(c),
}


@pytest.fixture
def kit_session():
    port = bus.free_port()
    s = bus.open_session(bus.loopback(port, listen=True))
    yield s, port
    s.close()


@pytest.mark.parametrize("service", ["stereo", "grid", "localize", "planner"])
def test_our_service_passes_its_contract(service, kit_session):
    session, port = kit_session
    robot = f"conform_{service}"
    config = NodeConfig(robot=robot, bus=bus.loopback(port, listen=False), status_period_s=0.5)
    node = NODES[service](config)
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        report = conform.run(service, session, robot=robot, startup_s=120, step_s=30)
    finally:
        node.request_stop()
        thread.join(20)
    print(report.table())
    assert report.passed, report.failed
    names = [c.name for c in report.checks]
    for common in ("liveliness", "status latched", "latency reported", "rejects bad input",
                   "keeps running", "status periodic"):  # fmt: skip
        assert common in names
    assert len(report.checks) >= 12
    # the bad inputs were counted by the node itself, and it went on working
    assert node.counters.rejected >= 3 and node.counters.processed >= 3
    assert not thread.is_alive()


# ---------------------------------------------------------------- a broken stereo service


class BrokenStereo:
    """Keeps every part of the stereo contract but one: its endpoints are in millimetres."""

    def __init__(self, port: int, robot: str):
        conf = bus.loopback(port, listen=False)
        self.session = zenoh.open(bus.zenoh_config(conf))
        self.robot = robot
        self.calib = None
        self.counts = {"received": 0, "processed": 0, "rejected": 0}
        self.last_error = ""
        self.seq = 0
        self.node_id = f"broken_{os.getpid()}"
        self.token = self.session.liveliness().declare_token(
            keys.liveliness(robot, "stereo", self.node_id)
        )
        self.evidence = bus.Publisher(
            self.session, keys.topic(robot, "stereo", "evidence"), codec.message_type("stereogrid.v1.StereoEvidence")
        )  # fmt: skip
        self.status = bus.Latched(
            self.session, keys.topic(robot, "stereo", "status"), status_pb2.NodeStatus
        )
        self.subs = [
            self.session.declare_subscriber(keys.topic(robot, "camera", "calibration"), self._on_calib),
            self.session.declare_subscriber(keys.topic(robot, "camera", "frames"), self._on_frame),
        ]  # fmt: skip
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._status_loop, daemon=True)
        self.thread.start()

    def _on_calib(self, sample):
        self.calib = msg_to_calibration(
            codec.decode(calibration_pb2.StereoCalibration, sample.payload.to_bytes())
        )

    def _on_frame(self, sample):
        self.counts["received"] += 1
        t0 = time.monotonic()
        try:
            _, schema = bus.split_encoding(sample.encoding)
            f = msg_to_stereo_frame(
                codec.decode(stereo_frame_pb2.StereoFrame, sample.payload.to_bytes(), schema)
            )
        except ValueError as exc:
            self.counts["rejected"] += 1
            self.last_error = str(exc)
            return
        rig = self.calib
        v, u = np.mgrid[8 : rig.height : 16, 8 : rig.width : 16]
        u, v = u.ravel().astype(float), v.ravel().astype(float)
        d = np.full(u.size, 20.0)
        z = rig.fx * rig.baseline_m / d
        cam = np.stack([(u - rig.cx) / rig.fx * z, (v - rig.cy) / rig.fy * z, z], 1)
        T = f["T_world_rig"] @ rig.T_rig_left
        world = (cam @ T[:3, :3].T + T[:3, 3]) * 1000.0  # the fault: millimetres
        msg = evidence_to_msg(
            T[:3, 3], T[:3, :3] @ [rig.baseline_m, 0, 0] + T[:3, 3], world, np.full(u.size, 0.5), d,
            header=codec.header(f["stamp_ns"], self.seq, "world", f"stereo/{self.node_id}"),
            feature_px=np.stack([u, v], 1), feature_id=np.arange(u.size, dtype=np.uint32),
            T_world_rig=f["T_world_rig"], frame_index=f["frame_index"],
        )  # fmt: skip
        self.evidence.put(msg)
        self.seq += 1
        self.counts["processed"] += 1
        self.latency = (time.monotonic() - t0) * 1e3

    latency = 0.0

    def _status_loop(self):
        n = 0
        while not self.stop.is_set():
            m = status_pb2.NodeStatus(service="stereo", node_id=self.node_id,
                                      state=status_pb2.NODE_STATE_RUNNING, last_error=self.last_error,
                                      latency_ms_p50=self.latency, latency_ms_max=self.latency, **self.counts)  # fmt: skip
            m.header.CopyFrom(codec.header(time.time_ns(), n, "", f"stereo/{self.node_id}"))
            self.status.put(m)
            n += 1
            self.stop.wait(0.3)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        for s in self.subs:
            s.undeclare()
        self.token.undeclare()
        self.status.close()
        self.evidence.close()
        self.session.close()


def test_a_broken_service_fails_on_the_line_that_names_its_fault(kit_session):
    session, port = kit_session
    robot = "conform_broken"
    broken = BrokenStereo(port, robot)
    try:
        report = conform.run("stereo", session, robot=robot, startup_s=20, step_s=10)
    finally:
        broken.close()
    print(report.table())
    assert not report.passed
    failed = {c.name: c.detail for c in report.checks if not c.passed}
    assert "units" in failed, report.table()
    assert "not metres" in failed["units"]
    # everything it does keep, the kit finds kept
    passed = {c.name for c in report.checks if c.passed}
    assert {"liveliness", "status latched", "evidence per frame", "schema", "rejects bad input",
            "keeps running"} <= passed, report.table()  # fmt: skip
    summary = report.summary()
    assert summary["passed"] is False and summary["checks"] == len(report.checks)
    assert any(line.startswith("units: ") for line in summary["failed"])
    assert "FAILED" in report.table().splitlines()[-1]
