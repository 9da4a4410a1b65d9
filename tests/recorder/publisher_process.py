"""A separate process that publishes a known sequence of messages (run by the recorder tests)."""

from __future__ import annotations

import sys
import time

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.frame import stereo_frame_to_msg
from stereogrid.runtime import bus, keys
from stereogrid.v1 import geometry_pb2, header_pb2, stereo_frame_pb2


def expected_messages(n: int) -> list[tuple[str, type, bytes]]:
    """The deterministic (key, type, payload) sequence: frames, headers and poses interleaved."""
    out = []
    for i in range(n):
        if i % 3 == 0:
            img = np.random.default_rng(i).integers(0, 256, (48, 64), dtype=np.uint8)
            msg = stereo_frame_to_msg(
                img, img[:, ::-1].copy(), header=codec.header(1000 + i, i, "rig", "pub")
            )
            out.append(
                (
                    keys.topic("robot1", "camera", "frames"),
                    stereo_frame_pb2.StereoFrame,
                    codec.encode(msg),
                )
            )
        elif i % 3 == 1:
            msg = header_pb2.Header(stamp_ns=i, seq=i, frame_id="world", source="pub")
            out.append(
                (keys.topic("robot1", "test", "headers"), header_pb2.Header, codec.encode(msg))
            )
        else:
            msg = geometry_pb2.Pose2(x=i, y=-i, yaw=0.01 * i)
            out.append(
                (keys.topic("robot1", "test", "poses"), geometry_pb2.Pose2, codec.encode(msg))
            )
    return out


def main(port: int, n: int, period_s: float) -> None:
    with bus.open_session(bus.loopback(port, listen=False)) as session:
        publishers = {}
        for key, cls, _ in expected_messages(n):
            if key not in publishers:
                publishers[key] = bus.Publisher(session, key, cls, block_when_congested=True)
        for p in publishers.values():
            if not p.wait_for_subscribers(timeout=10, settle=0.2):
                raise SystemExit(f"nobody subscribed to {p.key}")
        for key, _cls, payload in expected_messages(n):
            publishers[key].put_bytes(payload)
            time.sleep(period_s)
        time.sleep(0.3)
    print("published", n, flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]))
