"""`stereogrid demo`: what exists so far, end to end over the bus.

The mapping pipeline (camera → stereo → grid) is not built yet. Until it is, the demo runs the
foundation: a graph runner starts the recorder as its own process, stereo frames go round the bus on
loopback, the recorder writes them to MCAP, every process logs into one rerun recording, and the MCAP
file is read back and checked byte for byte.
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from stereogrid.runtime import codec, keys, recording
from stereogrid.runtime.bus import (
    BusConfig,
    Publisher,
    Subscriber,
    alive_keys,
    free_port,
    loopback,
    open_session,
)
from stereogrid.runtime.graph import Graph, ServiceSpec, Supervisor
from stereogrid.runtime.mcap_log import read_bus_log
from stereogrid.runtime.recording import RecordingConfig
from stereogrid.v1 import stereo_frame_pb2

ROBOT = "robot1"


def pattern_pair(index: int, width: int = 640, height: int = 480) -> tuple[np.ndarray, np.ndarray]:
    """A textured test pair: the right image is the left shifted by a disparity that varies by row."""
    rng = np.random.default_rng(index)
    base = rng.integers(40, 216, (height // 4, (width + 64) // 4), dtype=np.uint8)
    texture = np.kron(base, np.ones((4, 4), dtype=np.uint8))[:height, : width + 64]
    shift = (index * 3) % 32
    left = texture[:, shift : shift + width]
    rows = np.arange(height)
    disparity = (8 + 24 * rows / height).astype(int)
    cols = np.clip(np.arange(width)[None, :] + disparity[:, None] + shift, 0, width + 63)
    right = texture[rows[:, None], cols]
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


def main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    rerun_dir = out / "rerun"
    mcap_path = out / "bus.mcap"
    for stale in [mcap_path, *rerun_dir.glob("*.rrd")]:
        stale.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    recording_id = recording.new_recording_id()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    graph = Graph(
        name="demo",
        robot=ROBOT,
        router=endpoint,
        rerun_dir=str(rerun_dir),
        services=[
            ServiceSpec(
                id="recorder", command=["stereogrid", "record", str(mcap_path)], inputs={"*/*": "*"}
            )
        ],
    )
    print("stereogrid demo: the mapping pipeline (camera → stereo → grid) is not built yet.")
    print("This demo runs what exists: a graph with the recorder, stereo frames round the bus on")
    print(
        "loopback, the bus recorded to MCAP, and every process logged into one rerun recording.\n"
    )

    rec = recording.open_recording(
        RecordingConfig(sink="file", path=str(rerun_dir / "demo.rrd"), recording_id=recording_id)
    )
    router = open_session(
        BusConfig(mode="router", listen=[endpoint], connect=[], multicast_scouting=False)
    )
    supervisor = Supervisor(graph, run_dir=out / "run", recording_id=recording_id)
    frames_key = keys.topic(ROBOT, "demo", "frames")
    sent: list[bytes] = []
    latencies: list[float] = []
    t_start = time.monotonic()
    try:
        supervisor.start()
        with open_session(loopback(port, listen=False)) as session:
            deadline = time.monotonic() + 20
            while not alive_keys(
                session, keys.liveliness(ROBOT, "recorder", "recorder"), timeout=0.5
            ):
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        f"the recorder did not come up; see {out / 'run' / 'recorder.log'}"
                    )
            publisher = Publisher(session, frames_key, stereo_frame_pb2.StereoFrame)
            subscriber = Subscriber(
                session, frames_key, stereo_frame_pb2.StereoFrame, queue_size=args.frames
            )
            time.sleep(0.3)
            for i in tqdm(range(args.frames), desc="frames round the bus", unit="pair"):
                left, right = pattern_pair(i)
                stamp = time.time_ns()
                T = np.eye(4)
                T[:3, 3] = (0.05 * i, 0.0, 1.25)
                msg = codec.stereo_frame_to_msg(
                    left,
                    right,
                    header=codec.header(stamp, i, "rig", "demo/publisher"),
                    T_world_rig=T,
                    rig_id="demo",
                    calibration_id="demo",
                    frame_index=i,
                )
                payload = codec.encode(msg)
                t0 = time.monotonic_ns()
                publisher.put_bytes(payload)
                got = subscriber.get(timeout=2.0)
                if got is None:
                    raise RuntimeError(f"frame {i} did not come back over the bus")
                latencies.append((got.recv_ns - t0) * 1e-6)
                sent.append(payload)
                frame = codec.msg_to_stereo_frame(got.message)
                recording.set_time(rec, frame["stamp_ns"], i)
                recording.log_pose(rec, "world/rig", frame["T_world_rig"])
                recording.log_image(rec, "world/rig/left/image", frame["left"])
                recording.log_image(rec, "world/rig/right/image", frame["right"])
                recording.log_stat(rec, "demo", "round_trip_ms", latencies[-1])
                time.sleep(1 / 30)
            time.sleep(1.5)  # let the recorder's status reach the recording too
    finally:
        codes = supervisor.stop()
        router.close()
        if rec is not None:
            rec.flush()
            rec.disconnect()

    frames_logged = [m for m in read_bus_log(mcap_path) if m.key == frames_key]
    identical = [m.payload for m in frames_logged] == sent
    check = subprocess.run(
        [recording.rerun_cli(), "mcap", "check", str(mcap_path)], capture_output=True, text=True
    )
    merged = recording.merge_rrd(sorted(rerun_dir.glob("*.rrd")), out / "demo.rrd")
    verify = recording.verify_rrd(merged)
    elapsed = time.monotonic() - t_start
    p50 = float(np.median(latencies))
    print(
        f"\npairs sent and received      {len(sent)} (640 × 480 mono8, {len(sent[0]):,} bytes each)"
    )
    print(f"bus round trip (loopback)    p50 {p50:.2f} ms, max {max(latencies):.2f} ms")
    print(f"recorded to MCAP             {len(frames_logged)} frames, byte-identical: {identical}")
    print(
        f"rerun mcap check             {'passed' if check.returncode == 0 and 'PROBLEM' not in check.stdout else 'FAILED'}"
    )
    print(
        f"rerun rrd verify             {'passed' if verify.returncode == 0 else 'FAILED: ' + verify.stderr.strip()[:200]}"
    )
    print(f"recorder exit                {codes.get('recorder')}")
    print(f"took                         {elapsed:.1f} s\n")
    print("outputs:")
    print(f"  {mcap_path}    replay with: stereogrid replay {mcap_path}")
    print(f"  {merged}       open with:   rerun {merged}")
    ok = identical and verify.returncode == 0 and codes.get("recorder") == 0
    return 0 if ok else 1
