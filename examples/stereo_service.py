"""A stereo service written from proto/contracts/stereo.md alone: zenoh, the generated protobuf
code and numpy; none of stereogrid's runtime. Block matching (7 x 7 SAD) at textured pixels, one
hypothesis each. Run it as `python examples/stereo_service.py` with SG_CONNECT and SG_ROBOT set;
`stereogrid conform stereo --start examples/stereo_service.py` checks it."""

# fmt: off
import os, signal, threading, time  # noqa: E401, I001

import numpy as np
import zenoh

from stereogrid.v1 import array_pb2, calibration_pb2, evidence_pb2, status_pb2, stereo_frame_pb2

ROBOT = os.environ.get("SG_ROBOT", "robot1")
NODE = f"example_{os.getpid()}"
KEY = f"sg/@v1/{ROBOT}"
lock, stop = threading.Lock(), threading.Event()
state = {"calib": None, "seq": 0, "received": 0, "processed": 0, "rejected": 0, "error": "", "lat": []}


def encoding(cls):
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(cls.DESCRIPTOR.full_name)


def decode(sample, cls):
    if str(sample.encoding) != str(encoding(cls)):
        raise ValueError(f"encoding {sample.encoding}, expected {encoding(cls)}")
    msg = cls()
    msg.ParseFromString(sample.payload.to_bytes())  # DecodeError is a ValueError too
    return msg


def matrix(t):  # a Transform as 4 x 4
    w, x, y, z = t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z
    n = np.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                 [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                 [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
    return T


def image(img, r):
    if img.pixel_format != 1 or (img.width, img.height) != (r.width, r.height) or len(img.data) != r.width * r.height:
        raise ValueError(f"image {img.width} x {img.height} format {img.pixel_format} ({len(img.data)} bytes): "
                         f"expected MONO8 {r.width} x {r.height}")
    return np.frombuffer(img.data, np.uint8).reshape(r.height, r.width).astype(np.float32)


def box(a, k=7):  # k x k window sums, same shape (zero beyond the border)
    c = np.pad(a, ((k // 2 + 1, k // 2), (k // 2 + 1, k // 2))).cumsum(0).cumsum(1)
    return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]


def match(left, right, fb):
    lo, hi = int(fb / 20.0), min(int(np.ceil(fb / 0.5)), left.shape[1] // 2)
    grad = box(np.abs(np.diff(left, axis=1, prepend=left[:, :1])))
    v, u = np.mgrid[4 : left.shape[0] - 4 : 4, hi + 4 : left.shape[1] - 4 : 4]
    keep = grad[v, u] > 49 * 4.0  # textured windows only
    v, u = v[keep], u[keep]
    cost = np.stack([box(np.abs(left[:, d:] - right[:, : right.shape[1] - d]))[v, u - d] for d in range(lo, hi + 1)])
    best = cost.argmin(0)
    cols = np.arange(len(u))
    far = np.abs(np.arange(lo, hi + 1)[:, None] - (best + lo)[None]) > 2
    ok = (cost[best, cols] < 0.7 * np.where(far, cost, np.inf).min(0)) & (best > 0) & (best < hi - lo)
    b, c = best[ok], cols[ok]
    c0, c1, c2 = cost[b - 1, c], cost[b, c], cost[b + 1, c]
    sub = 0.5 * (c0 - c2) / np.maximum(c0 - 2 * c1 + c2, 1e-6)
    return u[ok].astype(np.float32), v[ok].astype(np.float32), (b + lo + np.clip(sub, -0.5, 0.5)).astype(np.float32)


def array(a, dtype):
    a = np.ascontiguousarray(a, dtype="<f4" if dtype == array_pb2.D_TYPE_FLOAT32 else "<u4")
    return array_pb2.NdArray(dtype=dtype, shape=a.shape, compression=array_pb2.COMPRESSION_NONE, data=a.tobytes())


def on_frame(sample):
    t0 = time.monotonic()
    with lock:
        state["received"] += 1
    try:
        f = decode(sample, stereo_frame_pb2.StereoFrame)
        cal = state["calib"]
        if cal is None or (f.calibration_id and f.calibration_id != cal.calibration_id):
            raise ValueError(f"frame {f.frame_index}: its calibration {f.calibration_id!r} is not held")
        r = cal.rectified
        u, v, d = match(image(f.left, r), image(f.right, r), r.fx * cal.baseline_m)
    except Exception as exc:  # bad input never stops the service
        with lock:
            state["rejected"] += 1
            state["error"] = f"{KEY}/camera/frames: {exc}"
        return
    z = r.fx * cal.baseline_m / d
    T = (matrix(f.t_world_rig) if f.HasField("t_world_rig") else np.eye(4)) @ matrix(cal.t_rig_left)
    cam = np.stack([(u - r.cx) / r.fx * z, (v - r.cy) / r.fy * z, z], 1)
    ev = evidence_pb2.StereoEvidence(rig_id=f.rig_id, frame_index=f.frame_index, part=0, parts=1)
    ev.header.stamp_ns, ev.header.seq, ev.header.frame_id, ev.header.source = f.header.stamp_ns, state["seq"], "world", f"stereo/{NODE}"
    ev.t_world_rig.CopyFrom(f.t_world_rig)
    for field, p in (("left_origin", T[:3, 3]), ("right_origin", T[:3, :3] @ [cal.baseline_m, 0, 0] + T[:3, 3])):
        getattr(ev, field).x, getattr(ev, field).y, getattr(ev, field).z = map(float, p)
    fb = r.fx * cal.baseline_m
    for field, a, dt in (("feature_px", np.stack([u, v], 1), 10), ("disparity", d, 10), ("weight", np.full(len(d), 0.8), 10),
                         ("endpoint", cam @ T[:3, :3].T + T[:3, 3], 10), ("feature_id", np.arange(len(d)), 6),
                         ("depth_bounds", np.stack([fb / (d + 1), np.where(d > 1, fb / np.maximum(d - 1, 1e-6), 1e6)], 1), 10)):
        getattr(ev, field).CopyFrom(array(a, dt))
    evidence.put(ev.SerializeToString(), encoding=encoding(evidence_pb2.StereoEvidence))
    with lock:
        state["seq"] += 1
        state["processed"] += 1
        state["lat"] = ([*state["lat"], (time.monotonic() - t0) * 1e3])[-64:]


def on_calibration(sample):
    try:
        state["calib"] = decode(sample, calibration_pb2.StereoCalibration)
    except Exception as exc:
        with lock:
            state["rejected"] += 1
            state["error"] = f"calibration: {exc}"


def status():
    with lock:
        lat = sorted(state["lat"]) or [0.0]
        m = status_pb2.NodeStatus(service="stereo", node_id=NODE, state=status_pb2.NODE_STATE_RUNNING, received=state["received"],
                                  processed=state["processed"], rejected=state["rejected"], last_error=state["error"],
                                  latency_ms_p50=lat[len(lat) // 2], latency_ms_max=lat[-1])
    m.header.stamp_ns, m.header.source = time.time_ns(), f"stereo/{NODE}"
    return m.SerializeToString()


conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", str(os.environ.get("SG_CONNECT", "tcp/127.0.0.1:7447").split(",")).replace("'", '"'))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("scouting/multicast/enabled", "false")
signal.signal(signal.SIGTERM, lambda *_: stop.set())
signal.signal(signal.SIGINT, lambda *_: stop.set())
with zenoh.open(conf) as session:
    evidence = session.declare_publisher(f"{KEY}/stereo/evidence", congestion_control=zenoh.CongestionControl.BLOCK)
    status_pub = session.declare_publisher(f"{KEY}/stereo/status")
    latched = session.declare_queryable(f"{KEY}/stereo/status", lambda q: q.reply(f"{KEY}/stereo/status", status(), encoding=encoding(status_pb2.NodeStatus)))
    for reply in session.get(f"{KEY}/camera/calibration", timeout=1.0):  # the latched calibration
        if reply.ok is not None:
            on_calibration(reply.ok)
    subs = [session.declare_subscriber(f"{KEY}/camera/calibration", on_calibration), session.declare_subscriber(f"{KEY}/camera/frames", on_frame)]
    token = session.liveliness().declare_token(f"{KEY}/stereo/@alive/{NODE}")
    while not stop.wait(0.5):
        status_pub.put(status(), encoding=encoding(status_pb2.NodeStatus))
