"""A planner that keeps the shape of the contract (liveliness, a latched NodeStatus, the snapshot
subscription, check_path and plan) but validates nothing: any GridSnapshot that parses becomes
its map, a request that does not parse gets an `internal` error. `stereogrid fuzz planner` must
find it out. Run by tests/fuzz/test_fuzz.py with SG_CONNECT and SG_ROBOT."""

from __future__ import annotations

import os
import signal
import threading
import time
import zlib

import zenoh

from stereogrid.messages import codec
from stereogrid.runtime import bus, keys
from stereogrid.v1 import grid_pb2, planner_pb2, status_pb2


def main() -> None:
    robot = os.environ["SG_ROBOT"]
    conf = bus.BusConfig(
        mode="peer", listen=["tcp/127.0.0.1:0"], connect=os.environ["SG_CONNECT"].split(",")
    )
    session = zenoh.open(bus.zenoh_config(conf))
    node_id = f"broken_{os.getpid()}"
    counts = {"received": 0, "processed": 0, "rejected": 0}
    state = {"map_stamp": 0, "map_digest": 0.0, "last_error": ""}
    token = session.liveliness().declare_token(keys.liveliness(robot, "planner", node_id))
    status = bus.Latched(session, keys.topic(robot, "planner", "status"), status_pb2.NodeStatus)

    def on_snapshot(sample):
        counts["received"] += 1
        try:
            msg = codec.decode(grid_pb2.GridSnapshot, sample.payload.to_bytes())
        except codec.MessageError as exc:
            counts["rejected"] += 1
            state["last_error"] = str(exc)
            return
        # the fault: whatever parses is the map (its answers depend on every byte of it)
        state["map_stamp"] = msg.header.stamp_ns
        state["map_digest"] = zlib.crc32(sample.payload.to_bytes()) / 2**32

    def on_check(query):
        counts["received"] += 1
        enc = bus.encoding_for(status_pb2.ErrorReply)
        try:
            codec.decode(planner_pb2.PathQuery, query.payload.to_bytes() if query.payload else b"")
        except codec.MessageError as exc:  # the other fault: no bad_request, no count
            query.reply_err(
                codec.encode(status_pb2.ErrorReply(code="internal", message=str(exc))), encoding=enc
            )
            return
        reply = planner_pb2.PathCheck(collision_free=True, first_conflict_index=-1,
                                      probabilities=[state["map_digest"]])  # fmt: skip
        reply.header.stamp_ns = state["map_stamp"]
        query.reply(
            query.key_expr, codec.encode(reply), encoding=bus.encoding_for(planner_pb2.PathCheck)
        )
        counts["processed"] += 1

    subs = [session.declare_subscriber(keys.topic(robot, "grid", "snapshot"), on_snapshot)]
    qs = [
        session.declare_queryable(keys.procedure(robot, "planner", n), on_check)
        for n in ("check_path", "plan")
    ]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    n = 0
    while not stop.is_set():
        m = status_pb2.NodeStatus(service="planner", node_id=node_id, state=status_pb2.NODE_STATE_RUNNING,
                                  last_error=state["last_error"], **counts)  # fmt: skip
        m.header.CopyFrom(codec.header(time.time_ns(), n, "", f"planner/{node_id}"))
        status.put(m)
        n += 1
        stop.wait(0.05)
    for x in subs + qs:
        x.undeclare()
    token.undeclare()
    status.close()
    session.close()


if __name__ == "__main__":
    main()
