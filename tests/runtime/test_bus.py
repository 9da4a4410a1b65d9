"""The bus runtime on a real zenoh loopback session: queues, drops, rejections, procedures, liveliness."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest

from stereogrid.messages import codec
from stereogrid.messages.frame import msg_to_stereo_frame, stereo_frame_to_msg
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import geometry_pb2, grid_pb2, header_pb2, status_pb2, stereo_frame_pb2
from tests.conftest import wait_until


def frame(i: int) -> stereo_frame_pb2.StereoFrame:
    img = np.full((8, 10), i % 256, np.uint8)
    return stereo_frame_to_msg(img, img, header=codec.header(i, i, "rig", "test"))


def test_slow_subscriber_keeps_the_newest_and_counts_drops(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "camera", "frames")
    sub = bus.Subscriber(b, key, stereo_frame_pb2.StereoFrame, queue_size=3, policy="drop_oldest")
    pub = bus.Publisher(a, key, stereo_frame_pb2.StereoFrame, block_when_congested=True)
    assert pub.wait_for_subscribers()
    for i in range(10):
        pub.put(frame(i))
    wait_until(lambda: sub.counters.received == 10)
    seqs = [sub.get(timeout=1).message.header.seq for _ in range(3)]
    assert seqs == [7, 8, 9]
    assert sub.counters.dropped == 7
    assert sub.get(timeout=0.05) is None


def test_blocking_queue_loses_nothing(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "stereo", "evidence")
    sub = bus.Subscriber(b, key, header_pb2.Header, queue_size=2, policy="block")
    pub = bus.Publisher(a, key, header_pb2.Header, block_when_congested=True)
    assert pub.wait_for_subscribers()
    got = []

    def slow_reader():
        while len(got) < 20:
            item = sub.get(timeout=5)
            if item is None:
                return
            got.append(item.message.seq)
            time.sleep(0.005)

    reader = threading.Thread(target=slow_reader)
    reader.start()
    for i in range(20):
        pub.put(header_pb2.Header(seq=i))
    reader.join(10)
    assert got == list(range(20))
    assert sub.counters.dropped == 0


def test_a_valid_message_wakes_the_node_loop_and_a_bad_one_does_not(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "stereo", "evidence")
    wake = threading.Event()
    sub = bus.Subscriber(b, key, header_pb2.Header, queue_size=4, policy="block", wake=wake)
    pub = bus.Publisher(a, key, header_pb2.Header, block_when_congested=True)
    assert pub.wait_for_subscribers()
    raw = a.declare_publisher(key)
    raw.put(b"\x08\x96\x01 not protobuf", encoding=bus.encoding_for(header_pb2.Header))
    wait_until(lambda: sub.counters.rejected == 1)
    assert not wake.is_set()
    pub.put(header_pb2.Header(seq=7))
    assert wake.wait(5.0)
    assert sub.get(timeout=0).message.seq == 7
    node = Node(NodeConfig(robot="robot1"))
    assert not node.wake.is_set()
    node.request_stop()
    assert node.wake.is_set() and node.stop_event.is_set()


def test_malformed_payloads_are_rejected_counted_and_the_subscriber_goes_on(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "camera", "frames")
    got = []
    sub = bus.Subscriber(
        b,
        key,
        stereo_frame_pb2.StereoFrame,
        callback=got.append,
        validate=msg_to_stereo_frame,
    )
    good = bus.Publisher(a, key, stereo_frame_pb2.StereoFrame)
    assert good.wait_for_subscribers()
    a.put(key, b"\xff\xfe garbage", encoding=bus.encoding_for(stereo_frame_pb2.StereoFrame))
    a.put(key, codec.encode(header_pb2.Header()), encoding=bus.encoding_for(header_pb2.Header))
    a.put(key, b"text", encoding="text/plain")
    broken = frame(1)
    broken.right.width = 3  # sizes no longer match the data
    good.put(broken)
    good.put(frame(2))
    wait_until(lambda: got)
    wait_until(lambda: sub.counters.rejected == 4)
    assert [g.message.header.seq for g in got] == [2]
    assert "right image" in sub.counters.last_error


def test_procedure_replies_errors_and_timeouts(session_pair):
    a, b = session_pair
    key = keys.procedure("robot1", "grid", "snapshot")

    def handler(query: grid_pb2.GridRegionQuery) -> grid_pb2.GridSnapshot:
        if query.min_corner.x > query.max_corner.x:
            raise bus.BadRequest("min_corner.x is above max_corner.x")
        if query.min_corner.x < -100:
            raise RuntimeError("boom")
        return grid_pb2.GridSnapshot(map_id="m", updates=3)

    proc = bus.Procedure(a, key, grid_pb2.GridRegionQuery, grid_pb2.GridSnapshot, handler)
    time.sleep(0.2)
    reply = bus.call(b, key, grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot, timeout=2)
    assert reply.map_id == "m" and reply.updates == 3
    bad = grid_pb2.GridRegionQuery()
    bad.min_corner.x = 2.0
    with pytest.raises(bus.RpcError) as err:
        bus.call(b, key, bad, grid_pb2.GridSnapshot, timeout=2)
    assert err.value.code == "bad_request" and "min_corner.x is above" in err.value.message
    boom = grid_pb2.GridRegionQuery()
    boom.min_corner.x = -1000
    with pytest.raises(bus.RpcError) as err:
        bus.call(b, key, boom, grid_pb2.GridSnapshot, timeout=2)
    assert err.value.code == "internal" and "boom" in err.value.message
    with pytest.raises(bus.RpcError) as err:  # a request of the wrong type
        bus.call(b, key, geometry_pb2.Pose2(x=1), grid_pb2.GridSnapshot, timeout=2)
    assert (
        err.value.code == "bad_request"
        and "expected 'stereogrid.v1.GridRegionQuery'" in err.value.message
    )
    t0 = time.monotonic()
    with pytest.raises(bus.RpcError) as err:
        bus.call(
            b,
            keys.procedure("robot1", "grid", "absent"),
            grid_pb2.GridRegionQuery(),
            grid_pb2.GridSnapshot,
            timeout=0.3,
        )
    assert err.value.code == "timeout" and time.monotonic() - t0 < 2.0
    assert proc.counters.rejected == 2
    proc.close()


def test_latched_value_reaches_a_late_joiner(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "camera", "calibration")
    latched = bus.Latched(a, key, status_pb2.NodeStatus)
    latched.put(status_pb2.NodeStatus(service="camera", node_id="n1"))
    time.sleep(0.1)
    found = bus.fetch_latest(b, key, status_pb2.NodeStatus, timeout=1.0)
    assert found[key].node_id == "n1"
    latched.close()


def test_latched_put_again_reaches_a_subscriber_that_joined_after_the_put(session_pair):
    a, b = session_pair
    key = keys.topic("robot1", "camera", "calibration")
    latched = bus.Latched(a, key, status_pb2.NodeStatus)
    latched.put_again()  # nothing yet: nothing sent
    latched.put(status_pb2.NodeStatus(service="camera", node_id="n1"))
    sub = bus.Subscriber(b, key, status_pb2.NodeStatus)
    time.sleep(0.3)
    assert sub.get(timeout=0) is None  # the first put went before the subscriber existed
    latched.put_again()
    item = sub.get(timeout=2.0)
    assert item is not None and item.message.node_id == "n1"
    assert sub.get(timeout=0.3) is None  # once
    sub.close()
    latched.close()


class EchoNode(Node):
    service = "echo"

    def start(self):
        self.sub = bus.Subscriber(
            self.session, self.topic("input"), header_pb2.Header, counters=self.counters
        )
        self.pub = bus.Publisher(self.session, self.topic("output"), header_pb2.Header)

    def step(self):
        item = self.sub.get(timeout=0)
        if item is None:
            return False
        self.pub.put(item.message)
        self.counters.add(processed=1)
        return True

    def stop(self):
        self.stopped = True


def test_node_lifecycle_status_liveliness_and_rejection(bus_port, tmp_path):
    node = EchoNode(
        NodeConfig(
            robot="robot1",
            node_id="echo_1",
            status_period_s=0.1,
            bus=bus.loopback(bus_port, listen=True),
            resolved_config_path=str(tmp_path / "resolved.json"),
        )
    )
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False})
    thread.start()
    client = bus.open_session(bus.loopback(bus_port, listen=False))
    try:
        alive = keys.liveliness("robot1", "echo", "echo_1")
        wait_until(
            lambda: alive in bus.alive_keys(client, keys.liveliness_all(), timeout=0.3), timeout=10
        )
        out = []
        bus.Subscriber(
            client, keys.topic("robot1", "echo", "output"), header_pb2.Header, callback=out.append
        )
        pub = bus.Publisher(client, keys.topic("robot1", "echo", "input"), header_pb2.Header)
        assert pub.wait_for_subscribers()
        pub.put_bytes(b"\x08\xff\xff")  # truncated varint: does not decode
        pub.put(header_pb2.Header(seq=41))
        wait_until(lambda: out)
        assert out[0].message.seq == 41

        def status():
            found = bus.fetch_latest(
                client, keys.status_all("robot1"), status_pb2.NodeStatus, timeout=0.5
            )
            s = found.get(keys.topic("robot1", "echo", "status"))
            return s if s is not None and s.processed == 1 and s.rejected == 1 else None

        s = wait_until(status, timeout=5)
        assert s.state == status_pb2.NODE_STATE_RUNNING and s.received == 2
        assert gc.get_freeze_count() > 0  # what the node built at start is out of gc's sight
        assert "does not decode" in s.last_error
        assert (tmp_path / "resolved.json").exists()
    finally:
        node.request_stop()
        thread.join(10)
    assert not thread.is_alive() and node.stopped
    gone = keys.liveliness("robot1", "echo", "echo_1")
    wait_until(
        lambda: gone not in bus.alive_keys(client, keys.liveliness_all(), timeout=0.3), timeout=5
    )
    client.close()


def test_a_late_subscriber_gets_the_publishers_backlog_and_only_its_bound(session_pair):
    a, b = session_pair
    pub = bus.Publisher(a, "sg/@v1/robot1/test/backlog", status_pb2.NodeStatus, backlog=5)
    for i in range(12):
        pub.put(status_pb2.NodeStatus(received=i))
    # "late" means the publisher is already known to b: its token has crossed (on a loaded host
    # that takes longer than declaring the subscriber does)
    wait_until(
        lambda: list(b.liveliness().get("sg/@v1/robot1/test/backlog/@adv/**", timeout=1.0)),
        timeout=10,
    )
    late = bus.Subscriber(
        b, "sg/@v1/robot1/test/backlog", status_pb2.NodeStatus, recover=True, queue_size=64
    )
    got = []
    deadline = time.monotonic() + 10
    while len(got) < 5 and time.monotonic() < deadline:
        item = late.get(timeout=0.2)
        if item is not None:
            got.append(item.message.received)
    assert got == [7, 8, 9, 10, 11]  # the newest five, in order; the older ones were let go
    pub.put(status_pb2.NodeStatus(received=12))
    item = late.get(timeout=5)
    assert item is not None and item.message.received == 12
    late.close()
    pub.close()
