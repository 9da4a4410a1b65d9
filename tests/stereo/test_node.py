"""The stereo node over a real zenoh session on loopback."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg, msg_to_calibration
from stereogrid.messages.evidence import EvidenceJoiner, join_evidence, msg_to_evidence
from stereogrid.messages.frame import stereo_frame_to_msg
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import NodeConfig
from stereogrid.stereo.config import StereoNodeConfig
from stereogrid.stereo.node import Calibration, StereoNode
from stereogrid.v1 import calibration_pb2, evidence_pb2, status_pb2, stereo_frame_pb2
from tests.conftest import wait_connected, wait_until
from tests.stereo.test_matching import shifted, texture

ROBOT = "robot1"
FX, BASE, DISP = 200.0, 0.1, 8.0  # depth = FX * BASE / DISP = 2.5 m


def calibration(calibration_id="cal1", baseline=BASE, shift=0.0):
    msg = calibration_pb2.StereoCalibration(
        calibration_id=calibration_id, rig_id="rig1", baseline_m=baseline, method="test"
    )
    msg.rectified.CopyFrom(
        calibration_pb2.RectifiedGeometry(width=320, height=240, fx=FX, fy=FX, cx=160, cy=120)
    )
    msg.vertical_shift_px = shift
    return msg


def frame(index, dy=0.0, calibration_id="cal1"):
    left = texture(seed=index % 3)
    right = shifted(left, DISP, dy)
    to8 = lambda im: np.clip(np.round(im), 0, 255).astype(np.uint8)  # noqa: E731
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.0]
    return stereo_frame_to_msg(
        to8(left),
        to8(right),
        header=codec.header(1_000_000_000 + index, index, "rig", "test"),
        T_world_rig=T,
        rig_id="rig1",
        calibration_id=calibration_id,
        frame_index=index,
    )


class Running:
    """A StereoNode on its own thread, listening on the port; a client session connected to it."""

    def __init__(self, port, settings=None):
        config = NodeConfig(robot=ROBOT, bus=bus.loopback(port, listen=True), status_period_s=0.1)
        self.node = StereoNode(config, settings or StereoNodeConfig(calibration_fetch_s=0.5))
        self.thread = threading.Thread(target=self.node.run, kwargs={"install_signals": False})

    def __enter__(self):
        self.thread.start()
        wait_until(lambda: self.node._frames is not None, timeout=30)
        return self.node

    def __exit__(self, *exc):
        self.node.request_stop()
        self.thread.join(10)
        assert not self.thread.is_alive()


@pytest.fixture
def client(bus_port):
    holder = {}

    def connect():
        s = bus.open_session(bus.loopback(bus_port, listen=False))
        wait_connected(s)
        holder["s"] = s
        return s

    yield connect
    if "s" in holder:
        holder["s"].close()


def _evidence_sink(session):
    got = []
    sub = bus.Subscriber(
        session,
        keys.topic(ROBOT, "stereo", "evidence"),
        evidence_pb2.StereoEvidence,
        queue_size=64,
        policy="block",
    )
    return sub, got


def _frames_pub(session):
    pub = bus.Publisher(
        session,
        keys.topic(ROBOT, "camera", "frames"),
        stereo_frame_pb2.StereoFrame,
        block_when_congested=True,
    )
    wait_until(lambda: pub.has_subscribers, timeout=30)
    return pub


def _latched_calibration(session, node):
    """The camera's latched calibration, once the node holds it."""
    latched = bus.Latched(
        session, keys.topic(ROBOT, "camera", "calibration"), calibration_pb2.StereoCalibration
    )
    latched.put(calibration())
    wait_until(lambda: node.calibration is not None, timeout=30)
    return latched


def test_frame_without_calibration_is_rejected_then_evidence_flows(bus_port, client):
    with Running(bus_port) as node:
        session = client()
        sub, _ = _evidence_sink(session)
        frames = _frames_pub(session)
        frames.put(frame(0))
        wait_until(lambda: node.counters.rejected >= 1, timeout=30)
        assert "no calibration" in node.counters.last_error
        assert keys.topic(ROBOT, "camera", "calibration") in node.counters.last_error
        # a bad calibration is refused with its reason; a good one is taken
        latched = bus.Latched(
            session, keys.topic(ROBOT, "camera", "calibration"), calibration_pb2.StereoCalibration
        )
        time.sleep(0.2)
        latched.put(calibration(baseline=0.0))
        wait_until(lambda: "baseline" in node.counters.last_error, timeout=30)
        assert node.calibration is None
        latched.put(calibration())
        wait_until(lambda: node.calibration is not None, timeout=30)
        frames.put(frame(1))
        item = sub.get(timeout=120)  # the first pair may compile the kernels (a cold cache)
        assert item is not None
        ev = msg_to_evidence(item.message)
        assert item.message.frame_index == 1 and item.message.header.stamp_ns == 1_000_000_001
        assert ev.disparities.size > 200
        assert (ev.weights > 0).all() and (ev.weights <= 1).all()
        # the rig is at (1, 2, 0) with identity rotation: z of the endpoints is the depth, 2.5 m
        best = np.abs(ev.disparities - DISP) < 0.5
        assert best.mean() > 0.9
        assert np.median(ev.endpoints[best, 2]) == pytest.approx(2.5, abs=0.05)
        np.testing.assert_allclose(ev.left_origin, [1, 2, 0])
        np.testing.assert_allclose(ev.right_origin, [1.1, 2, 0])
        assert (ev.depth_bounds[:, 0] < ev.endpoints[:, 2] + 1e-4).all()
        # a frame from another calibration is refused and says so
        frames.put(frame(2, calibration_id="other"))
        wait_until(lambda: "other" in node.counters.last_error, timeout=30)

        def latest_status():
            found = bus.fetch_latest(
                session, keys.topic(ROBOT, "stereo", "status"), status_pb2.NodeStatus
            )
            return [s for s in found.values() if s.rejected >= 3]

        (s,) = wait_until(latest_status, timeout=30)
        assert s.processed >= 1 and "other" in s.last_error
        assert s.metrics["hypotheses"] > 200
        sub.close()
        latched.close()
        frames.close()


def test_in_order_takes_every_queued_frame(bus_port, client):
    settings = StereoNodeConfig(queue_size=16, in_order=True, evidence_parts=1)
    with Running(bus_port, settings) as node:
        session = client()
        latched = _latched_calibration(session, node)
        sub, _ = _evidence_sink(session)
        frames = _frames_pub(session)
        frames.put(frame(0))
        wait_until(lambda: node.counters.processed >= 1, timeout=30)
        # the node falls behind (held, as a slow first pair would hold it) while 5 frames queue
        with node._lock:
            for i in range(1, 6):
                frames.put(frame(i))
            wait_until(lambda: node.counters.received >= 6, timeout=10)
        seen = []
        while len(seen) < 6:
            item = sub.get(timeout=30)
            assert item is not None, f"evidence for frames {seen} only"
            seen.append(item.message.frame_index)
        assert seen == list(range(6))  # every frame, in the order sent
        assert node.counters.dropped == 0
        sub.close()
        latched.close()
        frames.close()


def test_latched_calibration_newest_first_drops_and_alignment(bus_port, client):
    # the calibration is latched before the node starts: the node fetches it at start
    pre = bus.open_session(bus.loopback(bus_port, listen=False))
    try:
        with Running(bus_port, StereoNodeConfig(queue_size=2, calibration_fetch_s=0.5)) as node:
            session = client()
            latched = bus.Latched(
                session,
                keys.topic(ROBOT, "camera", "calibration"),
                calibration_pb2.StereoCalibration,
            )
            latched.put(calibration())
            wait_until(lambda: node.calibration is not None, timeout=5)
            sub, _ = _evidence_sink(session)
            frames = _frames_pub(session)
            # the right image sits one row lower than the calibration says
            burst = [frame(i, dy=1.0) for i in range(12)]
            frames.put(burst[0])
            wait_until(lambda: node.counters.processed >= 1, timeout=30)
            # hold the node (as a slow frame would) while the rest arrive: it falls behind
            with node._lock:
                for msg in burst[1:]:
                    frames.put(msg)
                wait_until(lambda: node.counters.received >= 12, timeout=10)
            seen = []
            while True:
                item = sub.get(timeout=30)
                if item is None:
                    break
                seen.append(item.message.frame_index)
                if item.message.frame_index == 11:
                    break
            assert seen and seen[-1] == 11  # the newest frame is always processed
            assert seen == sorted(seen)
            assert node.counters.dropped >= 1  # it fell behind: older frames dropped, counted
            # every frame is either processed or counted as dropped (the counters follow the put)
            wait_until(lambda: node.counters.dropped + node.counters.processed == 12, timeout=5)
            assert node.metrics["vertical_shift_px"] == pytest.approx(1.0, abs=0.2)
            # on demand: after the correction the residual is small
            reply = bus.call(
                session,
                keys.procedure(ROBOT, "stereo", "check_alignment"),
                status_pb2.Empty(),
                status_pb2.NodeStatus,
                timeout=10,
            )
            assert abs(reply.metrics["vertical_residual_px"]) < 0.2
            assert reply.metrics["vertical_shift_px"] == pytest.approx(1.0, abs=0.2)
            sub.close()
            frames.close()
            latched.close()
    finally:
        pre.close()


def test_rerun_recording_holds_the_stage(bus_port, client, tmp_path):
    import subprocess

    from stereogrid.runtime import recording

    path = tmp_path / "stereo.rrd"
    config = NodeConfig(
        robot=ROBOT,
        bus=bus.loopback(bus_port, listen=True),
        status_period_s=0.1,
        rerun=recording.RecordingConfig(sink="file", path=str(path), recording_id="t1"),
    )
    node = StereoNode(config, StereoNodeConfig(calibration_fetch_s=0.3))
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False})
    thread.start()
    try:
        wait_until(lambda: node._frames is not None, timeout=30)
        session = client()
        latched = _latched_calibration(session, node)
        frames = _frames_pub(session)
        frames.put(frame(0))
        wait_until(lambda: node.counters.processed >= 1, timeout=20)
        frames.close()
        latched.close()
    finally:
        node.request_stop()
        thread.join(10)
    assert recording.verify_rrd(path).returncode == 0
    printed = subprocess.run(
        [recording.rerun_cli(), "rrd", "print", str(path)], capture_output=True, text=True
    ).stdout
    for entity in (
        "/world/rig/left/image",
        "/world/rig/right/image",
        "/world/rig/left/features",
        "/world/rig/right/features",
        "/world/evidence",
        "/stats/stereo/curve_0/match",
        "/stats/stereo/curve_0/peaks",
        "/stats/stereo/curve_0/probability",
        "/stats/stereo/vertical_offsets",
        "/stats/stereo/hypotheses",
    ):
        assert f"- {entity} -" in printed, entity


def calibration_from_msg(msg) -> Calibration:
    return Calibration.of(msg_to_calibration(msg))


def test_calibration_messages_to_rectifiers():
    from stereogrid.messages.codec import MessageError

    # a rectified rig: identity, whether the right model carries the residual shift or not
    msg = calibration(shift=0.75)
    cam = calibration_pb2.CameraModel(width=320, height=240, fx=FX, fy=FX, cx=160, cy=120)
    msg.left.CopyFrom(cam)
    cam.cy = 120.75
    msg.right.CopyFrom(cam)
    msg.rectified.r_rectleft_left.w = 1.0
    msg.rectified.r_rectright_right.w = 1.0
    cal = calibration_from_msg(msg)
    assert cal.rectifier.is_identity and cal.rectifier.vertical_shift_px == 0.75
    assert cal.geometry.baseline_m == BASE and cal.geometry.fx == FX
    # a raw rig with radial-tangential lenses: real maps
    raw = calibration()
    lens = calibration_pb2.CameraModel(width=320, height=240, fx=210, fy=210, cx=158, cy=121)
    lens.radial_tangential.coefficients.extend([-0.2, 0.05, 0.0, 0.0])
    raw.left.CopyFrom(lens)
    raw.right.CopyFrom(lens)
    cal = calibration_from_msg(raw)
    assert not cal.rectifier.is_identity
    a, _ = cal.rectifier.rectify(texture(), texture())
    assert a.shape == (240, 320) and np.isfinite(a[100:140, 140:180]).all()
    # what is wrong is said
    bad = calibration()
    bad.rectified.width = 0
    with pytest.raises(MessageError, match="rectified geometry"):
        calibration_from_msg(bad)
    fisheye = calibration()
    omni = calibration_pb2.CameraModel(width=320, height=240, fx=200, fy=200, cx=160, cy=120)
    omni.omnidirectional.c = 1.0
    fisheye.left.CopyFrom(omni)
    fisheye.right.CopyFrom(omni)
    with pytest.raises(MessageError, match="not supported"):
        calibration_from_msg(fisheye)


def test_flatfish_calibration_rectifies_with_the_calibrate_maps():
    """A rig the calibrate service calibrated (flatfish lens tables, which OpenCV has no builder
    for) is rectified by the stereo node through the calibrate service's own maps."""
    from stereogrid.calibrate import flatfish
    from stereogrid.calibrate.maps import rectification_maps
    from stereogrid.camera import render_spot_target_pair
    from stereogrid.geometry import fisheye

    cam = fisheye(320, 240, 100.0)
    img_l, img_r, tl, tr = render_spot_target_pair(
        cam, cam, 0.12, 2.0, aim=(0.2, 0.1), supersample=1, seed=0
    )
    cal, _, _ = flatfish.calibrate_rig(
        img_l,
        img_r,
        distance_m=2.0,
        spacing_m=tl.spacing_m,
        hfov_deg=60.0,
        aim_left=tl.aim,
        aim_right=tr.aim,
    )
    msg = calibration_to_msg(cal.rig, method=cal.method)
    assert msg.left.WhichOneof("distortion") == "flatfish"
    stereo_cal = calibration_from_msg(msg)
    assert not stereo_cal.rectifier.is_identity
    a, b = stereo_cal.rectifier.rectify(img_l, img_r)
    want_a, want_b = rectification_maps(cal).remap(
        img_l.astype(np.float32), img_r.astype(np.float32)
    )
    for got, want in ((a, want_a), (b, want_b)):
        known = np.isfinite(got)
        assert known.mean() > 0.9  # the 60 degree view lies inside the 100 degree lens
        np.testing.assert_allclose(got[known], want[known], atol=1e-3)
    assert stereo_cal.geometry.fx == pytest.approx(msg.rectified.fx)


def test_a_pairs_evidence_in_parts_joins_to_the_whole_pair(bus_port, client):
    """The node publishes a pair's evidence in evidence_parts messages, in order, as it matches;
    joined they are match_pair + triangulate on the same rectified pair (feature ids go on
    across the parts)."""
    from stereogrid.stereo import match_pair, triangulate

    settings = StereoNodeConfig(calibration_fetch_s=0.5, evidence_parts=3)
    with Running(bus_port, settings) as node:
        session = client()
        sub, _ = _evidence_sink(session)
        latched = _latched_calibration(session, node)
        frames = _frames_pub(session)
        frames.put(frame(4))
        parts = []
        while len(parts) < 3:
            item = sub.get(timeout=20)
            assert item is not None, f"{len(parts)} parts came"
            parts.append(item.message)
        # the node keeps the pair once it has published every part (a moment after the last)
        left, right = wait_until(lambda: node._last_pair, timeout=10)
        g = node.calibration.geometry
        sub.close()
        latched.close()
        frames.close()
    assert [(m.part, m.parts, m.frame_index) for m in parts] == [(0, 3, 4), (1, 3, 4), (2, 3, 4)]
    # each part names when the frame was published (its zenoh timestamp, wall clock)
    assert len({m.frame_published_ns for m in parts}) == 1
    assert abs(parts[0].frame_published_ns - time.time_ns()) < 60e9
    assert all(len(msg_to_evidence(m).weights) > 50 for m in parts)
    whole = msg_to_evidence(join_evidence(parts))
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.0]
    want = triangulate(match_pair(left, right, g, settings.stereo), g, T)
    np.testing.assert_array_equal(whole.feature_id, want.feature_id)
    np.testing.assert_array_equal(whole.disparities, want.disparity.astype(np.float32))
    np.testing.assert_array_equal(whole.weights, want.weight.astype(np.float32))
    np.testing.assert_array_equal(whole.endpoints, want.endpoints.astype(np.float32))


def test_evidence_joiner_takes_whole_pairs_and_drops_broken_ones():
    from stereogrid.messages.codec import MessageError

    def part(frame_index, q, n, rows=2):
        m = evidence_pb2.StereoEvidence(frame_index=frame_index, part=q, parts=n)
        m.header.stamp_ns = 100 + frame_index
        for name, cols in (("feature_px", 2), ("endpoint", 3), ("depth_bounds", 2)):
            a = np.full((rows, cols), q, np.float32)
            getattr(m, name).CopyFrom(codec.array_to_msg(a))
        for name, dtype in (("disparity", np.float32), ("weight", np.float32)):
            getattr(m, name).CopyFrom(codec.array_to_msg(np.full(rows, 0.25 + 0.25 * q, dtype)))
        m.feature_id.CopyFrom(codec.array_to_msg(np.arange(rows, dtype=np.uint32) + 10 * q))
        m.left_origin.x, m.right_origin.x = 0.0, 0.1
        return m

    j = EvidenceJoiner()
    assert j.add(part(1, 0, 3)) is None and j.add(part(1, 1, 3)) is None
    whole = j.add(part(1, 2, 3))
    assert (whole.part, whole.parts, whole.frame_index) == (0, 1, 1) and j.dropped is None
    ev = msg_to_evidence(whole)
    assert ev.feature_id.tolist() == [0, 1, 10, 11, 20, 21]
    assert ev.endpoints.shape == (6, 3) and ev.endpoints[:, 0].tolist() == [0, 0, 1, 1, 2, 2]
    single = evidence_pb2.StereoEvidence(frame_index=7)  # parts unset: a whole pair
    assert j.add(single) is single
    # frame 2 loses its last part: frame 3's first part drops it, and frame 3 goes on
    assert j.add(part(2, 0, 2)) is None
    assert j.add(part(3, 0, 2)) is None and "frame 2 dropped: 1 of its 2 parts" in j.dropped
    assert j.add(part(3, 1, 2)).frame_index == 3
    # frame 4 without its first part
    assert j.add(part(4, 1, 2)) is None and "parts before 1 are missing" in j.dropped
    with pytest.raises(MessageError, match="part 2 of a pair in 2 parts"):
        j.add(part(5, 2, 2))
