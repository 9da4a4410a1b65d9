"""The mapping pipeline over the bus: the local graph's camera, stereo, grid (and recorder) started
as separate processes by the runtime's Supervisor on a loopback router, watched from here.

The watcher subscribes to the grid's updates (one per sensing, naming when the camera published
the frame it came from), to its snapshots and to the camera's NodeStatus, so it measures the
latency from frame published to grid updated (and to snapshot published), the sustained rate, and
it keeps the last snapshot: the map the services built.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.pipeline.config import PipelineConfig
from stereogrid.runtime import keys, recording
from stereogrid.runtime.bus import (
    BusConfig,
    Publisher,
    Subscriber,
    alive_keys,
    fetch_all,
    fetch_latest,
    free_port,
    loopback,
    open_session,
)
from stereogrid.runtime.config import to_dict
from stereogrid.runtime.graph import Graph, ServiceSpec, Supervisor
from stereogrid.v1 import calibration_pb2, grid_pb2, status_pb2

ROBOT = "robot1"
SERVICES = ("camera", "stereo", "grid")


def node_configs(
    config: PipelineConfig,
    spec: GridSpec,
    rig,
    *,
    source: str = "sim:office",
    seed: int = 0,
    rate_hz: float = 0.0,
    count: int = 0,
    width: int = 0,
    snapshot_period_s: float = 0.05,
    lockstep: bool = False,
) -> dict[str, dict]:
    """The camera, stereo and grid node configs that run the in-process pipeline's settings.
    lockstep: the camera sends each frame once the grid's update for the one before it is out
    (no idle gaps, no drops, as the in-process pipeline maps pairs back to back)."""
    return {
        "camera": {
            "source": source,
            "seed": seed,
            "rate_hz": rate_hz,
            "count": count,
            "width": width,
            "height": width * 3 // 4 if width else 0,
            "wait_for_subscriber_s": 20.0,
            "settle_s": 1.0,  # time for the calibration to reach stereo before frame 0
            "exit_at_end": False,  # keep serving the calibration until the graph stops
            "pace_topic": keys.topic(ROBOT, "grid", "updates") if lockstep else "",
            # every frame reaches stereo even at a fixed rate: a 600 KB frame meeting a busy
            # link is otherwise dropped by zenoh, uncounted (a loaded machine lost one this way)
            "congestion": "block",
        },
        # every pair, in order, as the in-process pipeline maps them (a slow first pair while
        # a cold machine loads the kernels must not cost the map a pair)
        "stereo": {
            "stereo": to_dict(config.stereo),
            "queue_size": 64,
            "in_order": True,
            "rerun_curves": 2,
        },
        "grid": {
            "origin": list(spec.origin),
            "cell_size": spec.cell_size,
            "dims": list(spec.dims),
            "rays": config.rays,
            "threads": config.threads,
            "model": {
                "focal_px": float(rig.fx),
                "baseline_m": float(rig.baseline_m),
                **to_dict(config.model),
            },
            # the map keeps everything it saw, as the in-process pipeline does
            "forgetting": {"enabled": False},
            "queue_size": 64,
            "snapshot_period_s": snapshot_period_s,
            "snapshot_compression": "zstd",
            "rerun_period_s": 1.0,
            "thresholds": to_dict(config.thresholds),
        },
    }


def _T(name: str) -> str:
    """The full message type name, as graph files resolve them."""
    return f"stereogrid.v1.{name}"


def local_graph(
    endpoint: str,
    out: Path,
    configs: dict[str, dict],
    *,
    recorder: bool = True,
    rerun: bool = True,
    base: Graph | None = None,
) -> Graph:
    """camera, stereo, grid (and the recorder); with a "calibrate" config, the calibrate service
    too, first, and stereo takes its calibration from it (a raw rig calibrated on the bus).

    base: a graph file's graph (deploy/local.json5), run as it is: its services, commands and
    wiring, each service's config from configs, on this run's router, rerun folder and MCAP file
    (out/bus.mcap)."""
    if base is not None:
        return _run_of(base, endpoint, out, configs, recorder=recorder, rerun=rerun)
    calib_from = configs["stereo"].get("calibration_service") or "camera"
    pace = configs["camera"].get("pace_topic")
    pace_key = keys.parse(pace) if pace else None
    services = [
        ServiceSpec(
            id="camera",
            command=["stereogrid", "camera"],
            inputs={f"{pace_key.service}/{pace_key.name}": _T("GridUpdate")} if pace_key else {},
            outputs={"frames": _T("StereoFrame"), "calibration": _T("StereoCalibration")},
            config=configs["camera"],
        ),
        ServiceSpec(
            id="stereo",
            command=["stereogrid", "stereo"],
            inputs={
                "camera/frames": _T("StereoFrame"),
                f"{calib_from}/calibration": _T("StereoCalibration"),
            },
            outputs={"evidence": _T("StereoEvidence")},
            config=configs["stereo"],
        ),
        ServiceSpec(
            id="grid",
            command=["stereogrid", "grid"],
            inputs={"stereo/evidence": _T("StereoEvidence")},
            outputs={"snapshot": _T("GridSnapshot"), "updates": _T("GridUpdate")},
            config=configs["grid"],
        ),
    ]
    if "calibrate" in configs:
        services.insert(
            0,
            ServiceSpec(
                id="calibrate",
                command=["stereogrid", "calibrate", "node"],
                outputs={"calibration": _T("StereoCalibration")},
                config=configs["calibrate"],
            ),
        )
    if recorder:
        services.append(
            ServiceSpec(
                id="recorder",
                command=["stereogrid", "record"],
                inputs={"*/*": "*"},
                outputs={"status": _T("NodeStatus")},
                config={"output": str(out / "bus.mcap")},
            )
        )
    return Graph(
        name="local",
        robot=ROBOT,
        router=endpoint,
        rerun_dir=str(out / "rerun") if rerun else "",
        services=services,
    )


def _run_of(
    base: Graph, endpoint: str, out: Path, configs: dict[str, dict], *, recorder: bool, rerun: bool
) -> Graph:
    services = []
    for spec in base.services:
        if spec.id == "recorder" and not recorder:
            continue
        config = dict(configs.get(spec.id, spec.config))
        if spec.id == "recorder":
            config["output"] = str(out / "bus.mcap")
        services.append(dataclasses.replace(spec, config=config))
    return dataclasses.replace(
        base, router=endpoint, rerun_dir=str(out / "rerun") if rerun else "", services=services
    )


@dataclass
class BusRun:
    frames_published: int = 0
    sensings: int = 0
    latencies_ms: list[float] = field(default_factory=list)  # frame published -> grid updated
    snapshot_latencies_ms: list[float] = field(default_factory=list)  # ... -> snapshot out
    first_update_s: float = 0.0
    last_update_s: float = 0.0
    elapsed_s: float = 0.0
    snapshot: grid_pb2.GridSnapshot | None = None
    statuses: dict[str, status_pb2.NodeStatus] = field(default_factory=dict)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    alive: list[str] = field(default_factory=list)
    startup_s: float = 0.0

    @property
    def pairs_per_s(self) -> float:
        span = self.last_update_s - self.first_update_s
        return (self.sensings - 1) / span if self.sensings > 1 and span > 0 else 0.0

    @property
    def latency_p50_ms(self) -> float:
        return float(np.median(self.latencies_ms)) if self.latencies_ms else float("nan")

    @property
    def snapshot_latency_p50_ms(self) -> float:
        lat = self.snapshot_latencies_ms
        return float(np.median(lat)) if lat else float("nan")


class _Watcher:
    """The grid's per-sensing updates (each names when the camera published the frame it came
    from), its snapshots (the map, and when each went out) and the camera's NodeStatus (frames
    published). It does not take the frames themselves (600 KB each): measuring should not load
    the cores the services share."""

    def __init__(self, session):
        self.frames_published = 0
        self.frame_published: dict[int, int] = {}  # evidence stamp -> frame published (wall ns)
        self.latencies: list[float] = []
        self.snapshot_latencies: list[float] = []
        self.sensings = 0
        self.first_update = 0.0
        self.last_update = 0.0
        self.snapshot = None
        self._snapshot_sensings = 0
        self._lock = threading.Lock()
        self._camera = Subscriber(
            session,
            keys.topic(ROBOT, "camera", "status"),
            status_pb2.NodeStatus,
            callback=self._on_camera,
        )
        self._updates = Subscriber(
            session,
            keys.topic(ROBOT, "grid", "updates"),
            grid_pb2.GridUpdate,
            callback=self._on_update,
        )
        self._snaps = Subscriber(
            session,
            keys.topic(ROBOT, "grid", "snapshot"),
            grid_pb2.GridSnapshot,
            callback=self._on_snapshot,
        )

    def _on_camera(self, item) -> None:
        with self._lock:
            told = int(item.message.metrics.get("frames_published", 0))
            self.frames_published = max(self.frames_published, told)

    def _on_update(self, item) -> None:
        msg = item.message
        with self._lock:
            if msg.sensings <= self.sensings:
                return
            now = time.monotonic()
            if self.sensings == 0:
                self.first_update = now
            self.last_update = now
            # both ends are the publishers' zenoh timestamps: the camera's put, the grid's put
            if msg.frame_published_ns and item.publish_ns:
                self.frame_published[msg.header.stamp_ns] = msg.frame_published_ns
                self.latencies.append((item.publish_ns - msg.frame_published_ns) * 1e-6)
            self.sensings = int(msg.sensings)

    def _on_snapshot(self, item) -> None:
        msg = item.message
        with self._lock:
            if msg.updates > self._snapshot_sensings:
                sent = self.frame_published.get(msg.header.stamp_ns)
                if sent is not None and item.publish_ns:
                    self.snapshot_latencies.append((item.publish_ns - sent) * 1e-6)
                self._snapshot_sensings = int(msg.updates)
            self.snapshot = msg

    def close(self) -> None:
        self._camera.close()
        self._updates.close()
        self._snaps.close()


def run_graph(
    out: Path,
    configs: dict[str, dict],
    *,
    expected: int,
    recording_id: str | None = None,
    recorder: bool = True,
    rerun: bool = True,
    timeout_s: float = 110.0,
    idle_s: float = 5.0,
    on_progress=None,
    prepare=None,
    attach=None,
    base: Graph | None = None,
) -> BusRun:
    """Start the graph, wait until the grid has folded in `expected` pairs (or every frame is
    published and the grid has been quiet for idle_s, or timeout_s), then stop it.

    With a "calibrate" config the calibrate service starts first and prepare(session) runs once it
    is alive (e.g. calls its procedure); prepare returns config updates per service id, merged into
    configs before the other services start. attach(session), when given, runs once the consumers
    are alive and before the camera starts (e.g. a participant the camera is paced by); it returns
    a function run before the session closes. base: the graph file to run (see local_graph)."""
    out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    graph = local_graph(endpoint, out, configs, recorder=recorder, rerun=rerun, base=base)
    # this graph's files from an earlier run (the caller's own .rrd beside them stays)
    for stale in [out / "bus.mcap", *(out / "rerun" / f"{s.id}.rrd" for s in graph.services)]:
        stale.unlink(missing_ok=True)
    recording_id = recording_id or recording.new_recording_id()
    router = open_session(
        BusConfig(mode="router", listen=[endpoint], connect=[], multicast_scouting=False)
    )
    result = BusRun()
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    watcher = None
    detach = None
    started = []

    def start_alive(session, stage: Graph, wait: bool = True) -> None:
        sup = Supervisor(stage, run_dir=out / "run", recording_id=recording_id)
        sup.start()
        started.append(sup)
        if not wait:
            return
        wanted = {s.id for s in stage.services}
        while time.monotonic() < deadline:
            sup.poll()
            alive = {
                keys.parse(k).service
                for k in alive_keys(session, keys.liveliness_all(ROBOT), timeout=0.5)
            }
            if wanted <= alive:
                return

    def stage(ids) -> Graph:
        return Graph(**{**graph.__dict__, "services": [s for s in graph.services if s.id in ids]})

    try:
        with open_session(loopback(port, listen=False)) as session:
            watcher = _Watcher(session)
            calib_from = "camera"
            if "calibrate" in configs:
                calib_from = "calibrate"
                start_alive(session, stage({"calibrate"}))
                updates = prepare(session) if prepare is not None else {}
                for sid, values in (updates or {}).items():
                    configs[sid] = {**configs[sid], **values}
                graph = local_graph(
                    endpoint, out, configs, recorder=recorder, rerun=rerun, base=base
                )
            # The consumers next: the camera starts once stereo, grid (and the recorder) are
            # alive, so that no frame or evidence is published before its subscriber exists.
            start_alive(session, stage({s.id for s in graph.services} - {"camera", "calibrate"}))
            result.startup_s = time.monotonic() - t0
            detach = attach(session) if attach is not None else None
            start_alive(session, stage({"camera"}), wait=False)
            _reannounce_calibration(session, deadline, calib_from)
            done = -1
            while time.monotonic() < deadline:
                for sup in started:
                    sup.poll()
                if watcher.sensings != done:
                    done = watcher.sensings
                    if on_progress is not None:
                        on_progress(done)
                if watcher.sensings >= expected:
                    break
                # every frame is out and the grid has gone quiet: some were dropped on the way
                if (
                    watcher.frames_published >= expected
                    and watcher.sensings > 0
                    and time.monotonic() - watcher.last_update > idle_s
                ):
                    break
                time.sleep(0.05)
            result.elapsed_s = time.monotonic() - t0
            time.sleep(1.2)  # the last NodeStatus of every service reaches the bus and the files
            for _, status in fetch_all(session, keys.status_all(ROBOT), status_pb2.NodeStatus):
                result.statuses[status.service] = status
            result.alive = alive_keys(session, keys.liveliness_all(ROBOT))
            if detach is not None:
                detach()
                detach = None
            watcher.close()
    finally:
        if detach is not None:
            detach()
        for sup in reversed(started):
            result.exit_codes.update(sup.stop())
        router.close()
    # the camera's own count, from its last status
    seen = watcher.frames_published if watcher else 0
    camera = result.statuses.get("camera")
    told = int(camera.metrics.get("frames_published", 0)) if camera is not None else 0
    result.frames_published = max(seen, told)
    result.sensings = watcher.sensings if watcher else 0
    result.latencies_ms = list(watcher.latencies) if watcher else []
    result.snapshot_latencies_ms = list(watcher.snapshot_latencies) if watcher else []
    result.first_update_s = watcher.first_update if watcher else 0.0
    result.last_update_s = watcher.last_update if watcher else 0.0
    result.snapshot = watcher.snapshot if watcher else None
    return result


def _reannounce_calibration(session, deadline: float, service: str = "camera") -> None:
    """Once the camera is alive, put the latched calibration (the camera's or the calibrate
    service's) on its key again.

    Workaround: the camera puts the calibration once, right after its session opens, and that
    put can be lost before zenoh has routed the stereo node's subscription to it; the stereo node
    fetches the latched value only when it starts (it was up first), so it would reject every
    frame. The bytes put here are the camera's own message, fetched from its latched queryable."""
    key = keys.topic(ROBOT, service, "calibration")
    while time.monotonic() < deadline:
        latest = fetch_latest(session, key, calibration_pb2.StereoCalibration, timeout=0.5)
        if latest:
            publisher = Publisher(session, key, calibration_pb2.StereoCalibration)
            for msg in latest.values():
                publisher.put(msg)
            publisher.close()
            return
        time.sleep(0.02)


def merge_recordings(out: Path, name: str) -> Path:
    """Every process's .rrd (one recording id) merged into out/name."""
    return recording.merge_rrd(sorted((out / "rerun").glob("*.rrd")), out / name)
