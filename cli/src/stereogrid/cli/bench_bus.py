"""`stereogrid bench bus`: a 640×480 StereoFrame between two processes over zenoh TCP loopback.

Phases: paced at --rate (latency p50/p99), then as fast as possible (max rate), then the paced phase
again through zenoh shared memory when zenoh-python's SHM API works here. Latency is measured from
just before put() to the subscriber's callback, on CLOCK_MONOTONIC (shared by both processes).
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import time

import numpy as np

from stereogrid.messages import codec
from stereogrid.messages.frame import msg_to_stereo_frame, stereo_frame_to_msg
from stereogrid.runtime import keys
from stereogrid.runtime.bus import encoding_for, free_port, loopback, open_session
from stereogrid.v1 import stereo_frame_pb2

KEY = keys.topic("bench", "camera", "frames")
_ATTACH = struct.Struct("<BQq")  # phase, index, send monotonic ns
PHASES = {1: "paced", 2: "fast", 3: "shm"}
SHM_EXTRA = {"transport/shared_memory/enabled": True}


def bench_frame(width: int = 640, height: int = 480) -> stereo_frame_pb2.StereoFrame:
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (height, width), dtype=np.uint8)
    right = np.roll(left, -8, axis=1)
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 1.25)
    return stereo_frame_to_msg(
        left,
        right,
        header=codec.header(time.time_ns(), 0, "rig", "bench/pub"),
        T_world_rig=T,
        rig_id="bench",
        calibration_id="bench",
    )


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# ---------------------------------------------------------------- subscriber process


def _subscriber(port: int, expect: dict[int, int], shm: bool, timeout_s: float) -> None:
    bus = loopback(port, listen=True)
    if shm:
        bus.extra.update(SHM_EXTRA)
    lat: dict[int, list[float]] = {p: [] for p in expect}
    first_last: dict[int, list[int]] = {}
    sizes: set[int] = set()

    def on_sample(sample) -> None:
        now = time.monotonic_ns()
        phase, _index, sent = _ATTACH.unpack(sample.attachment.to_bytes())
        sizes.add(len(sample.payload.to_bytes()))  # a real receiver copies the payload to decode it
        lat[phase].append((now - sent) * 1e-6)
        fl = first_last.setdefault(phase, [now, now])
        fl[1] = now

    with open_session(bus) as session:
        sub = session.declare_subscriber(KEY, on_sample)
        print("ready", flush=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(len(lat[p]) < n for p, n in expect.items()):
            time.sleep(0.01)
        sub.undeclare()
    out = {
        str(p): {
            "received": len(lat[p]),
            "latencies_ms": lat[p],
            "span_s": (first_last[p][1] - first_last[p][0]) * 1e-9 if p in first_last else 0.0,
        }
        for p in expect
    }
    out["sizes"] = sorted(sizes)
    print(json.dumps(out), flush=True)


# ---------------------------------------------------------------- publisher (the bench itself)


def _shm_policy():
    import zenoh.shm as zshm

    # When the pool is full, reclaim buffers the subscriber has released, waiting if need be.
    return zshm.BlockOn(zshm.GarbageCollect())


def _publish(
    session, payload: bytes, phase: int, count: int, rate_hz: float | None, shm_provider=None
) -> None:
    import zenoh

    pub = session.declare_publisher(
        KEY,
        encoding=encoding_for(stereo_frame_pb2.StereoFrame),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    period = 1.0 / rate_hz if rate_hz else 0.0
    t0 = time.monotonic()
    for i in range(count):
        if period:
            delay = t0 + i * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if shm_provider is not None:
            buf = shm_provider.alloc(len(payload), _shm_policy())
            buf[:] = payload
            data = buf
        else:
            data = payload
        pub.put(data, attachment=_ATTACH.pack(phase, i, time.monotonic_ns()))
    pub.undeclare()


def _run_phases(payload: bytes, count: int, rate: float, shm: bool) -> dict:
    port = free_port()
    expect = {3: count} if shm else {1: count, 2: count}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "stereogrid.cli.bench_bus",
            "--sub",
            str(port),
            json.dumps(expect),
            str(int(shm)),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        if proc.stdout.readline().strip() != "ready":
            raise RuntimeError("bench subscriber did not start")
        bus = loopback(port, listen=False)
        provider = None
        if shm:
            import zenoh.shm as zshm

            bus.extra.update(SHM_EXTRA)
            provider = zshm.ShmProvider.default_backend(16 * 1024 * 1024)
        with open_session(bus) as session:
            probe = session.declare_publisher(KEY)
            deadline = time.monotonic() + 10
            while not probe.matching_status and time.monotonic() < deadline:
                time.sleep(0.01)
            probe.undeclare()
            time.sleep(0.2)
            if shm:
                _publish(session, payload, 3, count, rate, provider)
            else:
                _publish(session, payload, 1, count, rate)
                time.sleep(0.5)
                _publish(session, payload, 2, count, None)
            out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return json.loads(out.strip().splitlines()[-1])


def sleep_jitter_ms(count: int = 150, period_s: float = 1 / 30) -> list[float]:
    """How late a plain sleep wakes up here: the floor under any latency percentile on this host."""
    late = []
    for _ in range(count):
        t = time.monotonic()
        time.sleep(period_s)
        late.append((time.monotonic() - t - period_s) * 1e3)
    return late


def main(args: argparse.Namespace) -> int:
    frame = bench_frame()
    payload = codec.encode(frame)
    # codec: encode + decode (with validation) of one frame, median of many.
    times = []
    for _ in range(200):
        t = time.perf_counter()
        msg_to_stereo_frame(codec.decode(stereo_frame_pb2.StereoFrame, codec.encode(frame)))
        times.append((time.perf_counter() - t) * 1e3)
    codec_ms = float(np.median(times))

    result = _run_phases(payload, args.count, args.rate, shm=False)
    paced, fast = result["1"], result["2"]
    out = {
        "payload_bytes": len(payload),
        "count": args.count,
        "rate_hz": args.rate,
        "received": paced["received"],
        "p50_ms": round(percentile(paced["latencies_ms"], 50), 4),
        "p99_ms": round(percentile(paced["latencies_ms"], 99), 4),
        "max_rate_hz": round((fast["received"] - 1) / fast["span_s"], 1)
        if fast["span_s"] > 0
        else 0.0,
        "fast_received": fast["received"],
        "codec_ms": round(codec_ms, 4),
    }
    jitter = sleep_jitter_ms()
    out["host_sleep_late_p50_ms"] = round(percentile(jitter, 50), 4)
    out["host_sleep_late_p99_ms"] = round(percentile(jitter, 99), 4)
    out["codec_share"] = round(codec_ms / out["p50_ms"], 3) if out["p50_ms"] > 0 else None
    if not args.no_shm:
        try:
            shm = _run_phases(payload, args.count, args.rate, shm=True)["3"]
            out["shm_p50_ms"] = round(percentile(shm["latencies_ms"], 50), 4)
            out["shm_p99_ms"] = round(percentile(shm["latencies_ms"], 99), 4)
            out["shm_received"] = shm["received"]
        except Exception as exc:  # the SHM API is marked unstable in zenoh-python
            out["shm"] = f"unavailable: {type(exc).__name__}: {exc}"
    if not args.json:
        print(
            f"StereoFrame {out['payload_bytes']} bytes, {args.count} messages at {args.rate:g} Hz over TCP loopback"
        )
        print(
            f"  latency p50 {out['p50_ms']:.3f} ms, p99 {out['p99_ms']:.3f} ms; max rate {out['max_rate_hz']:.0f} Hz"
        )
        print(f"  codec (encode + decode) {out['codec_ms']:.3f} ms")
        print(
            f"  a plain {1000 / 30:.1f} ms sleep wakes late by p50 {out['host_sleep_late_p50_ms']:.3f} ms,"
            f" p99 {out['host_sleep_late_p99_ms']:.3f} ms on this host (the floor under p99)"
        )
        if "shm_p50_ms" in out:
            print(
                f"  shared memory: p50 {out['shm_p50_ms']:.3f} ms, p99 {out['shm_p99_ms']:.3f} ms"
            )
    from stereogrid.runtime.cli_common import print_json

    print_json(out)
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--sub":
        _subscriber(
            int(sys.argv[2]),
            {int(k): v for k, v in json.loads(sys.argv[3]).items()},
            bool(int(sys.argv[4])),
            timeout_s=180,
        )
