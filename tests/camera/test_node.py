"""The camera node over a real zenoh loopback session: frames, pacing, back-pressure, the latched
calibration a late joiner fetches, and its rerun recording."""

from __future__ import annotations

import itertools
import subprocess
import threading
import time

import numpy as np
import pytest

from stereogrid.camera import SimSource, SourceError, open_source, write_folder
from stereogrid.camera.config import CameraConfig
from stereogrid.camera.node import CameraNode
from stereogrid.messages.calibration import msg_to_calibration
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.node import NodeConfig
from stereogrid.runtime.recording import RecordingConfig
from stereogrid.v1 import calibration_pb2, grid_pb2, stereo_frame_pb2

ROBOT = "robot1"


def _start(camera: CameraConfig, source, rerun: RecordingConfig | None = None):
    port = bus.free_port()
    cfg = NodeConfig(
        robot=ROBOT, node_id="cam_test", bus=bus.loopback(port, listen=True), status_period_s=0.2
    )
    if rerun is not None:
        cfg.rerun = rerun
    node = CameraNode(cfg, camera, source=source)
    result = {}

    def run():
        try:
            result["rc"] = node.run(install_signals=False)
        except Exception as exc:  # surfaced by the test
            result["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    # connect only once the node listens (after warm-up)
    deadline = time.monotonic() + 60
    while node._frames is None and t.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    return node, port, t, result


def _stop(node, t, result):
    node.request_stop()
    t.join(10)
    assert not t.is_alive(), "camera node did not stop"
    assert "error" not in result, result.get("error")


def _receive(sub, n, timeout=20.0):
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        item = sub.get(timeout=0.5)
        if item is not None:
            got.append(item)
    return got


def _consecutive(frames, n):
    """Frame indices follow each other (modulo the source length n) and seq numbers too: frames
    published before a joiner's routes were up may be missing at the start, none after."""
    idx = [f.message.frame_index for f in frames]
    seq = [f.message.header.seq for f in frames]
    return all((b - a) % n == 1 for a, b in itertools.pairwise(idx)) and all(
        b - a == 1 for a, b in itertools.pairwise(seq)
    )


def _frames_sub(session, **kw):
    return bus.Subscriber(
        session, keys.topic(ROBOT, "camera", "frames"), stereo_frame_pb2.StereoFrame, **kw
    )


def test_node_publishes_frames_and_a_latched_calibration_for_late_joiners():
    src = SimSource(scene="office", width=64, height=48, frames=5)
    node, port, t, result = _start(
        CameraConfig(rate_hz=50, loop=True, wait_for_subscriber_s=10), src
    )
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=16)
            got = _receive(sub, 8)
            assert len(got) == 8 and _consecutive(got, 5)
            for item in got:
                f = msg_to_stereo_frame(item.message)
                want = src[f["frame_index"]]
                assert (f["left"] == want.left).all() and (f["right"] == want.right).all()
                assert f["stamp_ns"] == want.stamp_ns
                np.testing.assert_allclose(f["T_world_rig"], want.T_world_rig, atol=1e-9)
                np.testing.assert_allclose(
                    f["T_world_rig_truth"], want.T_world_rig_truth, atol=1e-9
                )
                assert (
                    f["calibration_id"] == src.rig.calibration_id and f["rig_id"] == src.rig.rig_id
                )
            assert sub.counters.rejected == 0
            sub.close()
        # a late joiner: a new session, after the frames, asks for the latched calibration
        with bus.open_session(bus.loopback(port, listen=False)) as late:
            time.sleep(0.3)
            found = bus.fetch_latest(
                late, keys.topic(ROBOT, "camera", "calibration"), calibration_pb2.StereoCalibration
            )
            assert list(found) == [keys.topic(ROBOT, "camera", "calibration")]
            rig = msg_to_calibration(next(iter(found.values())))
            assert rig.calibration_id == src.rig.calibration_id
            assert (rig.width, rig.height) == (64, 48)
            assert rig.fx == pytest.approx(src.rig.fx) and rig.baseline_m == pytest.approx(0.156)
            np.testing.assert_allclose(rig.T_rig_left, src.rig.T_rig_left, atol=1e-9)
        assert node.published >= 8
    finally:
        _stop(node, t, result)


def test_a_preloaded_camera_publishes_the_frames_it_rendered_before_going_live():
    src = SimSource(scene="office", width=64, height=48, frames=5)
    node, port, t, result = _start(
        # its four frames go out in 80 ms: settle 2 s once the subscriber is matched, so that
        # its routes are up under a loaded host's scheduling too (0.25 s lost them all, once)
        CameraConfig(rate_hz=50, count=4, preload=True, wait_for_subscriber_s=10, settle_s=2.0,
                     exit_at_end=False), src,
    )  # fmt: skip
    try:
        assert sorted(node._preloaded) == [0, 1, 2, 3]  # before the node listened
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=16)
            got = _receive(sub, 4)
            assert got and _consecutive(got, 5)
            for item in got:
                f = msg_to_stereo_frame(item.message)
                want = src[f["frame_index"]]
                assert (f["left"] == want.left).all() and f["stamp_ns"] == want.stamp_ns
            sub.close()
    finally:
        _stop(node, t, result)
    with pytest.raises(ValueError, match="preload: 300 frames is over 256"):
        CameraNode(NodeConfig(robot=ROBOT), CameraConfig(preload=True, count=300),
                   source=SimSource(scene="office", width=32, height=24, frames=300)).warm_up()  # fmt: skip


def test_node_paces_frames_at_the_set_rate():
    src = SimSource(scene="office", width=32, height=24, frames=6)
    node, port, t, result = _start(
        CameraConfig(rate_hz=10, loop=True, wait_for_subscriber_s=10), src
    )
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=16)
            got = _receive(sub, 7)
            assert len(got) == 7 and _consecutive(got, 6)
            span = (got[-1].recv_ns - got[1].recv_ns) * 1e-9  # five intervals
            assert 0.35 < span < 1.0, f"5 intervals at 10 Hz took {span:.2f} s"
            sub.close()
    finally:
        _stop(node, t, result)


def test_unpaced_node_waits_for_the_slowest_subscriber():
    src = SimSource(scene="office", width=32, height=24, frames=12)
    node, port, t, result = _start(
        CameraConfig(rate_hz=0, loop=True, wait_for_subscriber_s=10), src
    )
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=2, policy="block")
            got = []
            deadline = time.monotonic() + 20
            while len(got) < 16 and time.monotonic() < deadline:
                item = sub.get(timeout=0.5)
                if item is not None:
                    got.append(item)
                    time.sleep(0.03)  # a slow consumer
            # held back, not dropped: every frame after the first arrives, in order
            assert len(got) == 16 and _consecutive(got, 12)
            assert sub.counters.dropped == 0
            sub.close()
    finally:
        _stop(node, t, result)


@pytest.mark.parametrize(
    "congestion,rate_hz,blocks",
    [("auto", 10.0, False), ("auto", 0.0, True), ("block", 10.0, True), ("drop", 0.0, False)],
)
def test_congestion_mode_sets_how_frames_meet_a_busy_link(congestion, rate_hz, blocks):
    """A live camera at a fixed rate drops a frame that meets a congested link; the mapping
    graph's camera (congestion="block") and an unpaced one hold it back instead."""
    src = SimSource(scene="office", width=32, height=24, frames=2)
    cfg = CameraConfig(rate_hz=rate_hz, loop=True, wait_for_subscriber_s=0, congestion=congestion)
    node, _port, t, result = _start(cfg, src)
    try:
        deadline = time.monotonic() + 20
        while node._frames is None:
            assert time.monotonic() < deadline and "error" not in result, result
            time.sleep(0.05)
        assert node._frames.blocks_when_congested is blocks
    finally:
        _stop(node, t, result)


def test_unknown_congestion_mode_fails_before_subscribing():
    src = SimSource(scene="office", width=32, height=24, frames=2)
    node, _port, t, result = _start(CameraConfig(congestion="sometimes"), src)
    t.join(20)
    assert "congestion 'sometimes'" in str(result.get("error"))
    assert node.session is None


def test_lockstep_node_sends_each_frame_once_the_last_is_in_the_grid():
    src = SimSource(scene="office", width=32, height=24, frames=6)
    updates = keys.topic(ROBOT, "grid", "updates")
    node, port, t, result = _start(
        CameraConfig(rate_hz=0, wait_for_subscriber_s=10, pace_topic=updates, pace_timeout_s=1.5),
        src,
    )
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=16)
            acks = bus.Publisher(session, updates, grid_pb2.GridUpdate)
            assert acks.wait_for_subscribers()
            first = _receive(sub, 1)
            assert len(first) == 1
            # no update yet: the next frame waits ...
            assert sub.get(timeout=0.6) is None
            # ... an update for another frame does not release it; the one for this frame does
            stray = grid_pb2.GridUpdate(sensings=1)
            stray.header.stamp_ns = first[0].message.header.stamp_ns + 1
            acks.put(stray)
            assert sub.get(timeout=0.4) is None
            ack = grid_pb2.GridUpdate(sensings=1)
            ack.header.stamp_ns = first[0].message.header.stamp_ns
            t_ack = time.monotonic()
            acks.put(ack)
            second = _receive(sub, 1, timeout=5)
            assert len(second) == 1 and time.monotonic() - t_ack < 1.0
            assert second[0].message.frame_index == first[0].message.frame_index + 1
            # with no update at all the camera goes on after pace_timeout_s, and counts it
            t_wait = time.monotonic()
            third = _receive(sub, 1, timeout=5)
            assert len(third) == 1 and time.monotonic() - t_wait > 1.0
            assert node.metrics["pace_timeouts"] >= 1
            acks.close()
            sub.close()
    finally:
        _stop(node, t, result)


def test_node_ends_with_its_source_and_records_to_rerun(tmp_path):
    rrd = tmp_path / "camera.rrd"
    src = SimSource(scene="office", width=48, height=36, frames=3)
    cam = CameraConfig(rate_hz=0, exit_at_end=True, wait_for_subscriber_s=0, truth_grid_cell_m=0.2)
    node, _port, t, result = _start(
        cam, src, RecordingConfig(sink="file", path=str(rrd), recording_id="test-rec")
    )
    t.join(60)
    assert not t.is_alive() and result.get("rc") == 0, result
    assert node.published == 3
    assert rrd.exists() and rrd.stat().st_size > 10_000
    assert recording.verify_rrd(rrd).returncode == 0
    printed = subprocess.run(
        [recording.rerun_cli(), "rrd", "print", str(rrd)], capture_output=True, text=True
    ).stdout
    for path in (
        "world/rig",
        "world/rig_truth",
        "world/rig/left/image",
        "world/rig/right/image",
        "world/rig/left/image/depth_truth",
        "world/truth/occupied",
        "stats/camera/processed",
    ):
        assert path in printed, path
    assert "world/rig/right/image/depth_truth" not in printed  # the left eye's is enough


def test_true_depth_is_logged_in_millimetres_with_0_where_unknown():
    from stereogrid.camera.node import depth_mm

    depth = np.array([[1.2344, 0.0005, np.nan], [-1.0, 70.0, np.inf]])
    got = depth_mm(depth)
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, [[1234, 0, 0], [0, 0, 0]])
    assert depth_mm(np.full((2, 2), 65.534))[0, 0] == 65534


def test_node_reads_ground_truth_files_only_when_it_records(tmp_path):
    write_folder(SimSource(scene="office", width=48, height=36, frames=2), tmp_path / "seq")
    source = f"folder:{tmp_path / 'seq'}"
    plain = CameraNode(NodeConfig(robot=ROBOT), CameraConfig(source=source))
    plain.warm_up()
    assert plain.src.truth is False and plain.src[0].gt is None
    recorded = CameraNode(NodeConfig(robot=ROBOT), CameraConfig(source=source))
    recorded.rec = recording.open_recording(
        RecordingConfig(sink="file", path=str(tmp_path / "c.rrd"), recording_id="t")
    )
    try:
        recorded.warm_up()
        assert recorded.src.truth is True and recorded.src[0].gt is not None
    finally:
        recorded.rec.disconnect()
    # a source handed in is the caller's, left as it is
    given = open_source(source)
    CameraNode(NodeConfig(robot=ROBOT), CameraConfig(), source=given).warm_up()
    assert given.truth is True


def test_bad_source_fails_before_subscribing(tmp_path):
    node, _port, t, result = _start(CameraConfig(source=f"folder:{tmp_path / 'none'}"), None)
    t.join(20)
    assert isinstance(result.get("error"), SourceError)
    assert node.session is None  # warm_up failed before the bus was opened


def test_an_unreadable_frame_is_skipped_and_counted(tmp_path):
    from stereogrid.v1 import status_pb2

    root = write_folder(SimSource(scene="office", width=32, height=24, frames=4), tmp_path / "seq")
    (root / "left" / "000002.png").write_bytes(b"broken")
    src = open_source(f"folder:{root}")
    node, port, t, result = _start(
        CameraConfig(rate_hz=40, loop=True, wait_for_subscriber_s=10), src
    )
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = _frames_sub(session, queue_size=16)
            got = _receive(sub, 9)
            indices = [g.message.frame_index for g in got]
            assert len(indices) == 9 and 2 not in indices and {0, 1, 3} <= set(indices)
            assert node.counters.rejected >= 1 and "000002.png" in node.counters.last_error
            time.sleep(0.5)  # the next NodeStatus carries the count
            status = bus.fetch_latest(
                session, keys.topic(ROBOT, "camera", "status"), status_pb2.NodeStatus
            )
            assert next(iter(status.values())).rejected >= 1
            sub.close()
    finally:
        _stop(node, t, result)
