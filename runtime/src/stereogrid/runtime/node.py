"""Node lifecycle: config, warm-up, liveliness, periodic NodeStatus, clean shutdown.

A service subclasses Node and fills in `warm_up` (compile kernels before subscribing), `start`
(declare its subscribers, publishers and procedures) and `step` (one unit of work from its queues).
`run()` drives them until SIGINT or SIGTERM.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from stereogrid import simd
from stereogrid.messages import codec
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.bus import BusConfig, Counters, Latched
from stereogrid.runtime.config import write_resolved
from stereogrid.runtime.recording import RecordingConfig
from stereogrid.v1 import status_pb2

log = logging.getLogger("stereogrid.node")

ROBOT_ENV = "SG_ROBOT"
ZENOH_CONFIG_ENV = "SG_ZENOH_CONFIG"
CONNECT_ENV = "SG_CONNECT"
NODE_ID_ENV = "SG_NODE_ID"
HOST_ENV = "SG_HOST"  # the graph host a supervisor started this node on, reported in its status
MODE_ENV = "SG_ZENOH_MODE"  # the zenoh mode a supervisor asks its nodes for (peer by default)
# The pid of the graph supervisor that started this node: the node stops (cleanly, as on SIGTERM)
# when that process is gone, so a supervisor killed with SIGKILL leaves no orphans on the bus.
SUPERVISOR_PID_ENV = "SG_SUPERVISOR_PID"
# How often the node publishes its NodeStatus (seconds) when the config leaves the default: a test
# kit (`stereogrid fuzz`) that reads a count after every input asks for a short period.
STATUS_PERIOD_ENV = "SG_STATUS_PERIOD_S"


def _status_period(default: float) -> float:
    text = os.environ.get(STATUS_PERIOD_ENV, "")
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0.01 <= value <= 3600):
        log.warning("%s=%r is not a period in [0.01, 3600] s; %g s it is", STATUS_PERIOD_ENV,
                    text, default)  # fmt: skip
        return default
    return value


def supervisor_pid() -> int | None:
    """The supervisor's pid when it is this process's parent (a grandchild that inherited the
    variable, or a node whose supervisor died before it started, watches nothing)."""
    try:
        pid = int(os.environ.get(SUPERVISOR_PID_ENV, ""))
    except ValueError:
        return None
    return pid if pid == os.getppid() else None


class _StoppedDuringWarmUp(BaseException):
    """Raised by the stop signal's handler while warm_up runs (BaseException: no handler eats it)."""


@dataclass
class NodeConfig:
    robot: str = "robot1"
    node_id: str = ""  # empty: {service}_{pid}
    status_period_s: float = 1.0
    bus: BusConfig = field(default_factory=BusConfig)
    rerun: RecordingConfig = field(default_factory=RecordingConfig)
    # Where the resolved config is written at start ("" = nowhere).
    resolved_config_path: str = ""
    # The SIMD switch for this process, set through stereogrid.simd.configure() when the node
    # starts: "auto" (vector kernels where the target has them) or "off" (the portable twins);
    # "" = STEREOGRID_SIMD from the environment, else auto.
    simd: str = ""


def node_config_from_env(config: NodeConfig) -> NodeConfig:
    """Fill what a graph runner hands down (robot, zenoh endpoints, rerun sink) into config."""
    robot = os.environ.get(ROBOT_ENV, config.robot)
    node_id = os.environ.get(NODE_ID_ENV, config.node_id)
    bus_cfg = config.bus
    if os.environ.get(ZENOH_CONFIG_ENV) and not bus_cfg.config_file:
        bus_cfg = BusConfig(**{**bus_cfg.__dict__, "config_file": os.environ[ZENOH_CONFIG_ENV]})
    if os.environ.get(CONNECT_ENV) and not bus_cfg.connect:
        mode = bus_cfg.mode or os.environ.get(MODE_ENV) or "peer"
        bus_cfg = BusConfig(
            **{**bus_cfg.__dict__, "connect": os.environ[CONNECT_ENV].split(","), "mode": mode}
        )
        if bus_cfg.listen is None:
            bus_cfg.listen = [] if mode == "client" else ["tcp/127.0.0.1:0"]
    return NodeConfig(
        robot=robot,
        node_id=node_id,
        status_period_s=_status_period(config.status_period_s),
        bus=bus_cfg,
        rerun=recording.from_env(config.rerun),
        resolved_config_path=config.resolved_config_path,
        simd=config.simd,
    )


class Node:
    service: str = "node"

    def __init__(self, config: NodeConfig, service_config: object | None = None):
        self.config = config
        self.service_config = service_config
        self.node_id = config.node_id or f"{self.service}_{os.getpid()}"
        self.robot = config.robot
        self.host = os.environ.get(HOST_ENV, "")
        self.counters = Counters()
        self.metrics: dict[str, float] = {}
        self.stop_event = threading.Event()
        # set by the node's subscribers (bus.Subscriber(wake=...)) and by a stop request: an idle
        # loop waits on it, so a message starts work at once, not at the next 10 ms poll
        self.wake = threading.Event()
        self.session: zenoh.Session | None = None
        self.rec = None
        self._status: Latched[status_pb2.NodeStatus] | None = None
        self._token = None
        self._started_ns = time.monotonic_ns()
        self._state = status_pb2.NODE_STATE_STARTING
        self._status_seq = 0

    # ------------------------------------------------------------ hooks for services
    def warm_up(self) -> None:
        """Compile kernels and load anything slow, before any subscription exists."""

    def start(self) -> None:
        """Declare subscribers, publishers and procedures (self.session is open)."""

    def step(self) -> bool:
        """Do one unit of work; return False when there was nothing to do (the loop then waits)."""
        return False

    def stop(self) -> None:
        """Release what start() declared and save what must survive (called once)."""

    # ------------------------------------------------------------ helpers
    def topic(self, output: str) -> str:
        return keys.topic(self.robot, self.service, output)

    def procedure(self, name: str) -> str:
        return keys.procedure(self.robot, self.service, name)

    @property
    def source(self) -> str:
        return f"{self.service}/{self.node_id}"

    def status_message(self) -> status_pb2.NodeStatus:
        msg = status_pb2.NodeStatus(
            service=self.service, node_id=self.node_id, state=self._state, host=self.host
        )
        msg.header.CopyFrom(codec.header(time.time_ns(), self._status_seq, "", self.source))
        self._status_seq += 1
        self.counters.fill(msg)
        msg.uptime_s = (time.monotonic_ns() - self._started_ns) * 1e-9
        for name, value in self.metrics.items():
            msg.metrics[name] = float(value)
        return msg

    def publish_status(self) -> None:
        if self._status is None:
            return
        msg = self.status_message()
        self._status.put(msg)
        if self.rec is not None:
            # Status is wall-clock; data sits on capture_time, which a replayed or simulated source
            # may put years away. Status figures get their own timeline.
            self.rec.reset_time()
            self.rec.set_time("wall_time", timestamp=np.datetime64(msg.header.stamp_ns, "ns"))
            for name in ("received", "processed", "dropped", "rejected"):
                recording.log_stat(self.rec, self.service, name, getattr(msg, name))
            for name, value in msg.metrics.items():
                recording.log_stat(self.rec, self.service, name, value)

    _stop_requested_at = None

    _warming_up = False

    _signalled = False

    def request_stop(self, *_args) -> None:
        if self._stop_requested_at is None:  # no logging here: it may run as a signal handler
            self._stop_requested_at = time.monotonic()
        if _args:
            # As a signal handler this runs on the main thread, perhaps inside an Event's wait
            # that holds the Event's lock: Event.set here deadlocks (a recorder hung for good on
            # SIGTERM that way). Only a flag; the loop, which polls it, sets the events.
            self._signalled = True
            if self._warming_up:
                # a cold numba cache compiles for seconds: nothing is declared or accumulated
                # yet, so end now rather than be killed after the supervisor's grace
                raise _StoppedDuringWarmUp
            return
        self.stop_event.set()
        self.wake.set()

    # ------------------------------------------------------------ the loop
    def run(self, install_signals: bool = True) -> int:
        if install_signals:
            signal.signal(signal.SIGINT, self.request_stop)
            signal.signal(signal.SIGTERM, self.request_stop)
        if self.config.resolved_config_path:
            resolved = {"node": self.config, "service": self.service_config}
            write_resolved(resolved, Path(self.config.resolved_config_path))
        supervisor = supervisor_pid()
        # a port in use or a malformed endpoint is said now, not after a long warm-up
        bus.check_session_config(self.config.bus)
        if self.config.simd:
            simd.configure(self.config.simd)  # before warm_up compiles the chosen kernels
        self.rec = recording.open_recording(self.config.rerun)
        self._warming_up = True
        try:
            self.warm_up()
        except _StoppedDuringWarmUp:
            pass
        finally:
            self._warming_up = False
        if self._signalled or self.stop_event.is_set():
            log.info("%s: stopped during its warm-up", self.source)
            if self.rec is not None:
                self.rec.disconnect()
            return 0
        self.session = bus.open_session(self.config.bus)
        stopped = False
        try:
            self._status = Latched(self.session, self.topic("status"), status_pb2.NodeStatus)
            self._token = self.session.liveliness().declare_token(
                keys.liveliness(self.robot, self.service, self.node_id)
            )
            self.start()
            # What warm-up and start built (compiled kernels, sessions, tables) lives as long as
            # the node: out of the collector's sight, a full collection takes under a millisecond
            # instead of 25-45 ms in the middle of some frame. No collection first: in a process
            # shared with other work (tests), it would run their finalizers on this thread.
            gc.freeze()
            self._state = status_pb2.NODE_STATE_RUNNING
            self.publish_status()
            log.info("%s running on %s", self.source, self.robot)
            next_status = time.monotonic() + self.config.status_period_s
            while not self.stop_event.is_set():
                if self._signalled:
                    self.request_stop()  # sets the events the signal handler may not touch
                    break
                self.wake.clear()  # before step: a message that comes during it wakes the wait
                worked = self.step()
                now = time.monotonic()
                if now >= next_status:
                    self.publish_status()
                    next_status = now + self.config.status_period_s
                    if supervisor is not None and os.getppid() != supervisor:
                        log.warning("%s: its supervisor (pid %d) is gone; stopping", self.source,
                                    supervisor)  # fmt: skip
                        break
                if not worked:
                    self.wake.wait(0.01)
            self._state = status_pb2.NODE_STATE_STOPPING
            self.publish_status()
            t_stop = time.monotonic()
            asked = self._stop_requested_at
            self.stop()
            stopped = True
            # without a request the loop ended by itself (its supervisor gone): no delay to give
            after = f" {t_stop - asked:.2f} s after the stop request" if asked is not None else ""
            log.info(
                "%s: the loop ended%s, its work stopped in %.2f s",
                self.source,
                after,
                time.monotonic() - t_stop,
            )
        finally:
            t_close = time.monotonic()
            if not stopped:
                try:
                    self.stop()
                except Exception:
                    log.exception("stop() failed during shutdown")
            if self._token is not None:
                self._token.undeclare()
            if self._status is not None:
                self._status.close()
            t_session = time.monotonic()
            self.session.close()
            t_rec = time.monotonic()
            if self.rec is not None:
                self.rec.flush()
                self.rec.disconnect()
            # a supervisor kills a node that takes more than its grace period (5 s) to stop:
            # these say where a slow shutdown spent its time
            log.info(
                "%s closed in %.2f s (session %.2f s, recording %.2f s)",
                self.source,
                time.monotonic() - t_close,
                t_rec - t_session,
                time.monotonic() - t_rec,
            )
        return 0
