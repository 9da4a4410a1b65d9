"""One variant of an A/B replay: its services as processes (the runtime's Supervisor) on a loopback
router of their own, under the variant's robot name, fed the log's inputs in lock-step.

Lock-step: input i (a frame, or a pair's recorded evidence parts) is put with congestion control
BLOCK only once the grid's GridUpdate for input i-1 is out and the whole grid has been fetched
through its snapshot procedure; so every input is delivered, none waits in a queue, and each
output can be timed and scored on its own. Per frame the driver notes when it put the input,
when the last evidence part came (stereo's output) and when the grid's update came, on its own
monotonic clock, and digests every output (volatile fields cleared: publish times, insert times)
for the determinism check.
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
from stereogrid.v1 import calibration_pb2, evidence_pb2, grid_pb2, status_pb2, stereo_frame_pb2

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

    @property
    def delivered(self) -> bool:
        return self.update_s is not None

    def ms(self, stage: str) -> float | None:
        if stage == "stereo":
            a, b = self.put_s, self.evidence_s
        elif stage == "grid":
            a, b = self.evidence_s if self.evidence_s is not None else self.put_s, self.update_s
        else:
            a, b = self.put_s, self.update_s
        return None if b is None or a is None else (b - a) * 1e3


@dataclass
class VariantRun:
    variant: Variant
    stages: tuple[str, ...]
    robot: str
    frames: list[FrameRecord] = field(default_factory=list)
    statuses: dict[str, dict] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    evidence: np.ndarray | None = None  # the final whole grid
    evidence_scale: float = 256.0
    spec: object = None
    snapshot_digest: str = ""
    startup_s: float = 0.0
    replay_s: float = 0.0
    inputs_put: int = 0
    classify_units: tuple[float, float] | None = None  # from the grid's NodeStatus, if it says
    commands: dict[str, list[str]] = field(default_factory=dict)


def _digest_evidence(payload: bytes) -> str:
    m = evidence_pb2.StereoEvidence.FromString(payload)
    m.frame_published_ns = 0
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
    out = []
    for stage in stages:
        command = impls.command_for(stage, variant.impl(stage))
        config = dict(configs.get(stage, {}))
        if stage == "grid":
            config["snapshot_period_s"] = 0.0  # the driver fetches the grid itself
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

    def __init__(self, session, robot: str, stereo: bool):
        self.lock = threading.Condition()
        self.parts: dict[int, list[tuple[float, str]]] = {}
        self.updates: dict[int, tuple[float, grid_pb2.GridUpdate]] = {}
        self._subs = [bus.Subscriber(session, keys.topic(robot, "grid", "updates"),
                                     grid_pb2.GridUpdate, callback=self._on_update)]  # fmt: skip
        if stereo:
            self._subs.append(bus.RawSubscriber(
                session, keys.topic(robot, "stereo", "evidence"), self._on_evidence))  # fmt: skip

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
) -> VariantRun:
    """Replay the log through one variant. score(evidence, scale, classify_units) -> (quality
    dict or None, occupied cells) scores the whole grid after each frame; on_frame(record)
    reports progress."""
    robot = robot or variant.robot
    stereo = "stereo" in stages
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
            outs = _Outputs(session, robot, stereo)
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
            for i, item in enumerate(inputs):
                if stereo:
                    stamp, payload = item
                    rec = FrameRecord(i, stamp)
                    rec.put_s = time.monotonic()
                    pub.put_bytes(payload)
                    result.inputs_put += 1
                else:
                    stamp, parts = item
                    rec = FrameRecord(i, stamp)
                    rec.put_s = time.monotonic()
                    for payload in parts:
                        pub.put_bytes(payload)
                        result.inputs_put += 1
                    rec.evidence_s = time.monotonic()
                    rec.parts = len(parts)
                    rec.evidence_digest = hashlib.sha256(
                        "".join(_digest_evidence(p) for p in parts).encode()).hexdigest()  # fmt: skip
                if outs.wait_update(stamp, startup_s if i == 0 else step_s):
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
                    snap = msg_to_snapshot(bus.call(session, snap_key, grid_pb2.GridRegionQuery(),
                                                    grid_pb2.GridSnapshot, timeout=60))  # fmt: skip
                    result.evidence, result.spec = snap.evidence, snap.spec
                    result.evidence_scale = snap.evidence_scale
                    if score is not None:
                        rec.quality, rec.cells = score(
                            snap.evidence, snap.evidence_scale, result.classify_units
                        )
                result.frames.append(rec)
                if on_frame is not None:
                    on_frame(rec)
            result.replay_s = time.monotonic() - t_replay
            cpu1 = {sid: _cpu_s(pid) for sid, pid in pids.items()}
            result.cpu_s = {sid: cpu1[sid] - cpu0[sid] for sid in pids}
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
