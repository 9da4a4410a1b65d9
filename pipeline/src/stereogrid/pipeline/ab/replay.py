"""One variant of an A/B replay: its services as processes (the runtime's Supervisor) on a loopback
router of their own, under the variant's robot name, fed the log's inputs in lock-step.

Lock-step: input i (a frame, or a pair's recorded evidence parts) is put with congestion control
BLOCK only once the grid's GridUpdate for input i-1 is out and the whole grid has been fetched
through its snapshot procedure; so every input is delivered, none waits in a queue, and each
output can be timed and scored on its own. Per frame the driver notes when it put the input,
when the last evidence part came (stereo's output) and when the grid's update came, on its own
monotonic clock, and digests every output (volatile fields cleared: publish times, insert times)
for the determinism check.

With localize in the variant the grid publishes its snapshots (the map localize holds) and input
i+1 also waits for localize's PoseEstimate of pair i and for the grid's snapshot that folds pair
i in (seen here, as localize sees it), so each pair is registered against the map of the pairs
before it (pair 0, held by localize until the first map comes, against its own), whatever the
machine's speed.
"""

from __future__ import annotations

import hashlib
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.runtime import bus, impls, keys
from stereogrid.runtime.graph import Graph, ServiceSpec, Supervisor
from stereogrid.v1 import (
    calibration_pb2,
    evidence_pb2,
    grid_pb2,
    pose_pb2,
    status_pb2,
    stereo_frame_pb2,
)

from .log import ABError, RecordedRun
from .variants import Variant

T = "stereogrid.v1."


@dataclass
class FrameRecord:
    index: int
    stamp_ns: int
    put_s: float = 0.0
    evidence_s: float | None = None  # last evidence part seen (stereo's output)
    update_s: float | None = None  # the grid's GridUpdate
    parts: int = 0
    evidence_digest: str = ""
    update_digest: str = ""
    quality: dict | None = None
    cells: np.ndarray | None = None  # the map's occupied cells after this frame (i, j, k)
    pose_s: float | None = None  # localize's PoseEstimate of this pair
    pose_digest: str = ""
    estimate: np.ndarray | None = None  # its T_world_rig
    prior: np.ndarray | None = None  # the odometry it started from

    @property
    def delivered(self) -> bool:
        return self.update_s is not None

    def ms(self, stage: str) -> float | None:
        """The stage's latency: stereo from the frame put to its last evidence part here, grid
        and localize from that to the GridUpdate / PoseEstimate, total from the put to the
        later of those."""
        after_stereo = self.evidence_s if self.evidence_s is not None else self.put_s
        if stage == "stereo":
            a, b = self.put_s, self.evidence_s
        elif stage == "grid":
            a, b = after_stereo, self.update_s
        elif stage == "localize":
            a, b = after_stereo, self.pose_s
        else:
            a = self.put_s
            b = self.update_s if self.pose_s is None or self.update_s is None \
                else max(self.update_s, self.pose_s)  # fmt: skip
        return None if b is None or a is None else (b - a) * 1e3


@dataclass
class VariantRun:
    variant: Variant
    stages: tuple[str, ...]
    robot: str
    frames: list[FrameRecord] = field(default_factory=list)
    statuses: dict[str, dict] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)  # the grid's without the fetches
    fetch_cpu_s: float = 0.0  # the grid's CPU serving the driver's whole-grid fetches
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    evidence: np.ndarray | None = None  # the final whole grid
    evidence_scale: float = 256.0
    spec: object = None
    snapshot_digest: str = ""
    startup_s: float = 0.0
    replay_s: float = 0.0
    inputs_put: int = 0
    resent: int = 0  # inputs put again: none of them reached the first service (replay.py)
    classify_units: tuple[float, float] | None = None  # from the grid's NodeStatus, if it says
    commands: dict[str, list[str]] = field(default_factory=dict)


def _digest_evidence(payload: bytes) -> str:
    m = evidence_pb2.StereoEvidence.FromString(payload)
    m.frame_published_ns = 0
    return hashlib.sha256(m.SerializeToString(deterministic=True)).hexdigest()


def _digest_pose(m: pose_pb2.PoseEstimate) -> str:
    return hashlib.sha256(m.SerializeToString(deterministic=True)).hexdigest()


def _digest_update(m: grid_pb2.GridUpdate) -> str:
    c = grid_pb2.GridUpdate()
    c.CopyFrom(m)
    c.insert_ms = 0.0
    c.frame_published_ns = 0
    return hashlib.sha256(c.SerializeToString(deterministic=True)).hexdigest()


_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (0 when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _TICK


def _status_dict(s: status_pb2.NodeStatus) -> dict:
    return {
        "received": int(s.received), "processed": int(s.processed), "dropped": int(s.dropped),
        "rejected": int(s.rejected), "last_error": s.last_error,
        "latency_ms_p50": float(s.latency_ms_p50), "latency_ms_max": float(s.latency_ms_max),
        "metrics": {k: float(v) for k, v in s.metrics.items()},
    }  # fmt: skip


def services_of(
    variant: Variant, stages: tuple[str, ...], configs: dict[str, dict]
) -> list[ServiceSpec]:
    from .variants import localize_config

    out = []
    for stage in stages:
        command = impls.command_for(stage, variant.impl(stage))
        config = dict(configs.get(stage, {}))
        if stage == "grid" and "localize" in stages:
            # localize's map: the grid's snapshots, at the graph's period (a small one if it
            # has none); the driver fetches the whole grid for scoring itself
            config["snapshot_period_s"] = config.get("snapshot_period_s") or 0.05
        elif stage == "grid":
            config["snapshot_period_s"] = 0.0  # the driver fetches the grid itself
        if stage == "localize":
            out.append(ServiceSpec(
                id="localize", command=[*command, "--rerun", "off"],
                config=localize_config(configs),
                inputs={"stereo/evidence": T + "StereoEvidence", "grid/snapshot": T + "GridSnapshot"},
                outputs={"pose": T + "PoseEstimate"},
            ))  # fmt: skip
            continue
        if stage == "stereo":
            out.append(ServiceSpec(
                id="stereo", command=[*command, "--rerun", "off"], config=config,
                inputs={"camera/frames": T + "StereoFrame", "camera/calibration": T + "StereoCalibration"},
                outputs={"evidence": T + "StereoEvidence"},
            ))  # fmt: skip
        else:
            out.append(ServiceSpec(
                id="grid", command=[*command, "--rerun", "off"], config=config,
                inputs={"stereo/evidence": T + "StereoEvidence"},
                outputs={"updates": T + "GridUpdate", "snapshot": T + "GridSnapshot"},
            ))  # fmt: skip
    return out


class _Outputs:
    """What the variant publishes, noted as it arrives (zenoh's threads)."""

    def __init__(self, session, robot: str, stereo: bool, localize: bool = False):
        self.lock = threading.Condition()
        self.parts: dict[int, list[tuple[float, str]]] = {}
        self.updates: dict[int, tuple[float, grid_pb2.GridUpdate]] = {}
        self.poses: dict[int, tuple[float, pose_pb2.PoseEstimate]] = {}
        self.snapshot_updates = 0  # the most pairs a published snapshot folded in
        self._subs = [bus.Subscriber(session, keys.topic(robot, "grid", "updates"),
                                     grid_pb2.GridUpdate, callback=self._on_update)]  # fmt: skip
        if stereo:
            self._subs.append(bus.RawSubscriber(
                session, keys.topic(robot, "stereo", "evidence"), self._on_evidence))  # fmt: skip
        if localize:
            self._subs.append(bus.Subscriber(session, keys.topic(robot, "localize", "pose"),
                                             pose_pb2.PoseEstimate, callback=self._on_pose))  # fmt: skip
            self._subs.append(bus.RawSubscriber(
                session, keys.topic(robot, "grid", "snapshot"), self._on_snapshot))  # fmt: skip

    def _on_pose(self, item) -> None:
        with self.lock:
            self.poses.setdefault(item.message.header.stamp_ns, (time.monotonic(), item.message))
            self.lock.notify_all()

    def _on_snapshot(self, sample) -> None:
        try:
            n = int(grid_pb2.GridSnapshot.FromString(sample.payload.to_bytes()).updates)
        except Exception:  # localize's to reject
            return
        with self.lock:
            self.snapshot_updates = max(self.snapshot_updates, n)
            self.lock.notify_all()

    def wait_for(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self.lock:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.lock.wait(min(left, 0.1))
            return True

    def _on_evidence(self, sample) -> None:
        now = time.monotonic()
        payload = sample.payload.to_bytes()
        try:
            m = evidence_pb2.StereoEvidence.FromString(payload)
            digest = _digest_evidence(payload)
        except Exception:  # a broken output is the grid's to reject; not timed
            return
        with self.lock:
            self.parts.setdefault(m.header.stamp_ns, []).append(
                (now, m.part, max(1, m.parts), digest)
            )
            self.lock.notify_all()

    def wait_parts(self, stamp: int, timeout: float) -> list[tuple[float, int, int, str]]:
        """The pair's evidence parts once all of them came here (the grid's update can overtake
        the last part on its way to this session), in part order."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                got = self.parts.get(stamp, [])
                if got and len({p for _, p, _, _ in got}) >= got[0][2]:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.lock.wait(min(left, 0.1))
            return sorted(got, key=lambda g: g[1])

    def _on_update(self, item) -> None:
        with self.lock:
            self.updates.setdefault(item.message.header.stamp_ns, (time.monotonic(), item.message))
            self.lock.notify_all()

    def wait_update(self, stamp: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self.lock:
            while stamp not in self.updates:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.lock.wait(min(left, 0.2))
            return True

    def close(self) -> None:
        for s in self._subs:
            s.close()


def _statuses_line(session, robot: str) -> str:
    """Each service's counters, for a sentence on a replay that stalled."""
    parts = []
    for _, s in bus.fetch_all(session, keys.status_all(robot), status_pb2.NodeStatus):
        parts.append(f"{s.service}: received {s.received}, processed {s.processed}, dropped "
                     f"{s.dropped}, rejected {s.rejected}"
                     + (f" ({s.last_error})" if s.last_error else ""))  # fmt: skip
    return "; ".join(parts) or "no service status"


def _lost(session, robot: str, service: str, before: int, put_ns: int) -> bool:
    """Whether the service's NodeStatus, published over a second after the put, still counts
    exactly the inputs it had before it (none of the put arrived)."""
    for s in bus.fetch_latest(session, keys.topic(robot, service, "status"),
                              status_pb2.NodeStatus, timeout=2.0).values():  # fmt: skip
        if s.header.stamp_ns > put_ns + 1_000_000_000 and s.received == before:
            return True
    return False


def _await_localize(outs: _Outputs, rec: FrameRecord, i: int, pose_s: float,
                    step_s: float) -> None:  # fmt: skip
    """Localize's estimate of pair i, and the grid's snapshot with pair i folded in (localize's
    map for pair i+1)."""
    stamp = rec.stamp_ns
    if outs.wait_for(lambda: stamp in outs.poses, pose_s):
        with outs.lock:
            rec.pose_s, msg = outs.poses[stamp]
        rec.pose_digest = _digest_pose(msg)
        from stereogrid.messages.pose import msg_to_pose_estimate

        est = msg_to_pose_estimate(msg)
        rec.estimate, rec.prior = est.estimate, est.prior
    outs.wait_for(lambda: outs.snapshot_updates >= i + 1, step_s)


def run_variant(
    log: RecordedRun,
    variant: Variant,
    stages: tuple[str, ...],
    configs: dict[str, dict],
    out: Path,
    *,
    robot: str | None = None,
    frames: int = 0,
    on_frame=None,
    score=None,
    startup_s: float = 180.0,
    step_s: float = 120.0,
    pose_s: float = 20.0,
) -> VariantRun:
    """Replay the log through one variant. score(evidence, scale, classify_units) -> (quality
    dict or None, occupied cells) scores the whole grid after each frame; on_frame(record)
    reports progress. With localize, a pair with no PoseEstimate within pose_s (a rejected
    pair) is recorded without one."""
    robot = robot or variant.robot
    stereo = "stereo" in stages
    localize = "localize" in stages
    if stereo:
        inputs = log.frames[: frames or None]
        if not inputs:
            raise ABError(f"{log.path}: no frames to replay")
    else:
        inputs = list(log.evidence.items())[: frames or None]
        if not inputs:
            raise ABError(f"{log.path}: no stereo evidence to replay into the grid")
    result = VariantRun(variant, stages, robot)
    run_dir = out / f"run_{robot}"
    run_dir.mkdir(parents=True, exist_ok=True)
    port = bus.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    services = services_of(variant, stages, configs)
    result.commands = {s.id: s.command for s in services}
    g = Graph(name=f"ab_{robot}", robot=robot, router=endpoint, services=services)
    router = bus.open_session(
        bus.BusConfig(mode="router", listen=[endpoint], connect=[], multicast_scouting=False)
    )
    sup = None
    t0 = time.monotonic()
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            latched = None
            if stereo:
                latched = bus.Latched(session, keys.topic(robot, "camera", "calibration"),
                                      calibration_pb2.StereoCalibration)  # fmt: skip
                latched.put(calibration_pb2.StereoCalibration.FromString(log.calibration))
                pub = bus.Publisher(session, keys.topic(robot, "camera", "frames"),
                                    stereo_frame_pb2.StereoFrame, block_when_congested=True)  # fmt: skip
            else:
                pub = bus.Publisher(session, keys.topic(robot, "stereo", "evidence"),
                                    evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
            outs = _Outputs(session, robot, stereo, localize)
            sup = Supervisor(g, run_dir=run_dir)
            sup.start()
            wanted = {s.id for s in services}
            deadline = time.monotonic() + startup_s
            while True:
                sup.poll()
                alive = {keys.parse(k).service
                         for k in bus.alive_keys(session, keys.liveliness_all(robot), timeout=0.5)}  # fmt: skip
                if wanted <= alive:
                    break
                if time.monotonic() > deadline:
                    logs = ", ".join(str(run_dir / f"{s}.log") for s in sorted(wanted - alive))
                    raise ABError(f"variant {variant.label} ({variant.describe()}): "
                                  f"{', '.join(sorted(wanted - alive))} not alive within "
                                  f"{startup_s:g} s (see {logs})")  # fmt: skip
            if not pub.wait_for_subscribers(timeout=60, settle=0.3):
                raise ABError(f"variant {variant.label}: nobody subscribed to {pub.key}")
            # how the grid classifies its cells, where its status says (OctoMap's does)
            for s in bus.fetch_latest(session, keys.topic(robot, "grid", "status"),
                                      status_pb2.NodeStatus, timeout=2.0).values():  # fmt: skip
                m = s.metrics
                if "classify_occupied_units" in m and "classify_free_units" in m:
                    result.classify_units = (m["classify_occupied_units"], m["classify_free_units"])
            result.startup_s = time.monotonic() - t0
            pids = {c.spec.id: c.proc.pid for c in sup.children if c.proc is not None}
            cpu0 = {sid: _cpu_s(pid) for sid, pid in pids.items()}
            t_replay = time.monotonic()
            snap_key = keys.procedure(robot, "grid", "snapshot")
            first = stages[0]
            received = 0  # what the first service should have received, once every put came
            for i, item in enumerate(inputs):
                if stereo:
                    stamp, payload = item
                    payloads = [payload]
                    rec = FrameRecord(i, stamp)
                    rec.put_s = time.monotonic()
                    put_ns = time.time_ns()
                    pub.put_bytes(payload)
                    result.inputs_put += 1
                else:
                    stamp, parts = item
                    payloads = list(parts)
                    rec = FrameRecord(i, stamp)
                    rec.put_s = time.monotonic()
                    put_ns = time.time_ns()
                    for payload in parts:
                        pub.put_bytes(payload)
                        result.inputs_put += 1
                    rec.evidence_s = time.monotonic()
                    rec.parts = len(parts)
                    rec.evidence_digest = hashlib.sha256(
                        "".join(_digest_evidence(p) for p in parts).encode()).hexdigest()  # fmt: skip
                received += len(payloads)
                deadline = time.monotonic() + step_s
                while not (got := outs.wait_update(stamp, min(5.0, step_s))):
                    if time.monotonic() > deadline:
                        break
                    if _lost(session, robot, first, received - len(payloads), put_ns):
                        # zenoh matched the subscriber before its route carried data (the
                        # first put of a variant, on a loaded machine): nothing of this input
                        # came, by the service's own count, so it is put again
                        # (timed from this put: the one that arrived)
                        rec.put_s, put_ns = time.monotonic(), time.time_ns()
                        for payload in payloads:
                            pub.put_bytes(payload)
                        if not stereo:
                            rec.evidence_s = time.monotonic()
                        result.resent += 1
                if got:
                    with outs.lock:
                        rec.update_s, update = outs.updates[stamp]
                    rec.update_digest = _digest_update(update)
                    if stereo:
                        got = outs.wait_parts(stamp, step_s)  # a loaded host: long
                        rec.parts = len(got)
                        # the last part's arrival here, bounded by the update it led to
                        last = max((g[0] for g in got), default=rec.update_s)
                        rec.evidence_s = min(last, rec.update_s)
                        rec.evidence_digest = hashlib.sha256(
                            "".join(g[3] for g in got).encode()).hexdigest()  # fmt: skip
                    if localize:
                        _await_localize(outs, rec, i, pose_s, step_s)
                    # the driver's own fetch (for scoring) is not the grid's work: its CPU is
                    # taken out of the grid's figure (an OctoMap rasterises its tree for it)
                    fetch0 = _cpu_s(pids["grid"]) if "grid" in pids else 0.0
                    snap = msg_to_snapshot(bus.call(session, snap_key, grid_pb2.GridRegionQuery(),
                                                    grid_pb2.GridSnapshot, timeout=60))  # fmt: skip
                    if "grid" in pids:
                        result.fetch_cpu_s += _cpu_s(pids["grid"]) - fetch0
                    result.evidence, result.spec = snap.evidence, snap.spec
                    result.evidence_scale = snap.evidence_scale
                    if score is not None:
                        rec.quality, rec.cells = score(
                            snap.evidence, snap.evidence_scale, result.classify_units
                        )
                else:
                    raise ABError(f"variant {variant.label} ({variant.describe()}): no grid "
                                  f"update for input {i} within {step_s:g} s; "
                                  + _statuses_line(session, robot))  # fmt: skip
                result.frames.append(rec)
                if on_frame is not None:
                    on_frame(rec)
            result.replay_s = time.monotonic() - t_replay
            cpu1 = {sid: _cpu_s(pid) for sid, pid in pids.items()}
            result.cpu_s = {sid: cpu1[sid] - cpu0[sid] for sid in pids}
            if "grid" in result.cpu_s:
                result.cpu_s["grid"] = max(0.0, result.cpu_s["grid"] - result.fetch_cpu_s)
            time.sleep(2.2)  # every service's NodeStatus after its last input
            for _, s in bus.fetch_all(session, keys.status_all(robot), status_pb2.NodeStatus):
                result.statuses[s.service] = _status_dict(s)
            if result.evidence is not None:
                result.snapshot_digest = hashlib.sha256(
                    np.ascontiguousarray(result.evidence).tobytes()).hexdigest()  # fmt: skip
            outs.close()
            pub.close()
            if latched is not None:
                latched.close()
    finally:
        if sup is not None:
            result.exit_codes = sup.stop()
        router.close()
    return result
