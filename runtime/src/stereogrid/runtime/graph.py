"""Deploy graphs: which service runs where, what it consumes and produces, with which settings.

A graph is a json5 file (see deploy/local.json5). A file may name a `base` graph (a path relative
to it) and hold only its changes: top-level keys and each service (matched by id) are merged into
the base's as a JSON merge patch (RFC 7386: tables merge key by key, null removes a key), and a
service the base lacks is added (deploy/local_fisheye.json5 is local.json5 with a calibrate
service). A service may name an implementation instead of a command, `impl: "sgbm"`
(stereogrid.runtime.impls: its command; an unknown one is refused, naming the known ones).
`simd` ("auto" or "off"), at the top or per service, is handed to each node as `--simd`, which it
applies with stereogrid.simd.configure() as it starts; unset, a node follows STEREOGRID_SIMD in
the runner's environment.

A graph of several machines names them under `hosts`: each host's runner opens a zenoh router that
its own services connect to (`router`, on loopback), may listen for other hosts' routers (`listen`,
the link endpoints) and dials the link endpoints of the hosts it names under `connect`. `link`
holds the link's settings (certificates, access control, lease and retry, what crosses it at which
rate); stereogrid.runtime.routers turns them into each router's zenoh config. A graph without
`hosts` is one host whose runner listens on `zenoh.router`.

`validate` checks that every input has a producer of the right message type and that the hosts are
linked; `crossings` lists what crosses between hosts; `Supervisor` starts a host's services as
processes, restarts a crashed one with back-off and stops them all on request.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from stereogrid import simd
from stereogrid.messages import codec
from stereogrid.runtime import impls, keys, node, recording
from stereogrid.runtime.config import ConfigError, read_json5, unknown_key_message

log = logging.getLogger("stereogrid.graph")


class GraphError(ValueError):
    """A graph file that does not load or does not hold together."""


@dataclass
class ServiceSpec:
    id: str
    command: list[str]
    host: str = "localhost"
    # "{service id}/{output}" (or "*/*") -> expected message type (full name, or "*").
    inputs: dict[str, str] = field(default_factory=dict)
    # output name -> message type.
    outputs: dict[str, str] = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    simd: str = ""  # the node's SIMD setting ("" = the graph's)
    impl: str = ""  # the implementation named in the graph (runtime.impls), "" = by its command


@dataclass
class HostSpec:
    """One machine of a deployment and its zenoh router."""

    name: str
    router: str  # the endpoint this host's services connect to (loopback)
    listen: list[str] = field(default_factory=list)  # link endpoints other hosts' routers dial
    connect: list[str] = field(default_factory=list)  # hosts whose link endpoints this one dials


@dataclass
class LinkSpec:
    """The link between hosts' routers."""

    certs: str = ""  # a `stereogrid certs init` folder: mutual TLS on the link ("" = none)
    access_control: bool = False  # zenoh's ACL, default deny, subjects by certificate name
    lease_ms: int = 3000  # a silent link is declared down after this
    retry_init_ms: int = 250  # the dialling router retries from this period ...
    retry_max_ms: int = 2000  # ... growing to this one
    # camera frames cross a TLS link for review at most this often (Hz); everything else the
    # other host subscribes to crosses at its own rate
    frames_hz: float = 1.0


@dataclass
class Graph:
    name: str
    robot: str
    services: list[ServiceSpec]
    router: str = ""  # single-host graphs: the endpoint the runner listens on; children connect
    zenoh_config: str = ""
    rerun_dir: str = ""
    # each service logs one frame's views to rerun per this many seconds (0: every frame): an hour
    # at 3 Hz of every frame's images was 40 GB of .rrd
    rerun_period_s: float = 0.0
    # each service starts a new .rrd part per this many seconds (0: one file; RotatingRecording)
    rerun_rotate_s: float = 0.0
    path: Path | None = None
    simd: str = ""  # every node's SIMD setting ("" = the runner's environment)
    hosts: dict[str, HostSpec] = field(default_factory=dict)
    link: LinkSpec = field(default_factory=LinkSpec)

    def for_host(self, host: str) -> list[ServiceSpec]:
        return [s for s in self.services if s.host == host]

    def host_of(self, service_id: str) -> str:
        for s in self.services:
            if s.id == service_id:
                return s.host
        raise KeyError(service_id)

    def router_for(self, host: str) -> str:
        """The endpoint host's services connect to."""
        if host in self.hosts:
            return self.hosts[host].router
        return self.router


def _type_name(name: str) -> str:
    if name == "*":
        return name
    full = name if "." in name else f"stereogrid.v1.{name}"
    if full not in codec.MESSAGE_TYPES:
        raise GraphError(f"unknown message type {name!r}")
    return full


def merge_patch(target, patch):
    """target with patch applied as a JSON merge patch (RFC 7386): tables merge key by key, null
    removes a key, anything else replaces."""
    if not isinstance(patch, dict):
        return patch
    out = dict(target) if isinstance(target, dict) else {}
    for key, value in patch.items():
        if value is None:
            out.pop(key, None)
        else:
            out[key] = merge_patch(out.get(key), value)
    return out


def _read(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """A graph file's contents with its base graphs' applied under it."""
    try:
        data = read_json5(path, "graph file")
    except ConfigError as exc:
        raise GraphError(str(exc)) from None
    if not isinstance(data, dict) or not isinstance(data.get("services"), list):
        raise GraphError(f"{path}: expected a table with a 'services' list")
    base = data.pop("base", None)
    if base is None:
        return data
    base_path = (path.parent / str(base)).resolve()
    if base_path in chain or base_path == path.resolve():
        raise GraphError(f"{path}: base {base!r} leads back to itself")
    under = _read(base_path, (*chain, path.resolve()))
    services = [dict(s) for s in under["services"] if isinstance(s, dict)]
    index = {s.get("id"): i for i, s in enumerate(services)}
    for i, change in enumerate(data.pop("services")):
        if not isinstance(change, dict) or "id" not in change:
            raise GraphError(f"{path}: services[{i}]: each service needs an 'id'")
        if change["id"] in index:
            j = index[change["id"]]
            services[j] = merge_patch(services[j], change)
        else:
            services.append(change)
    out = merge_patch({k: v for k, v in under.items() if k != "services"}, data)
    out["services"] = services
    return out


RERUN_KEYS = ("dir", "period_s", "rotate_s")


def _rerun_seconds(rerun: dict, key: str, where: str, zero_means: str) -> float:
    unknown = set(rerun) - set(RERUN_KEYS)
    if unknown:
        raise GraphError(f"{where}: rerun: {unknown_key_message(sorted(unknown)[0], RERUN_KEYS)}")
    value = rerun.get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1e6:
        raise GraphError(f"{where}: rerun.{key} is {value!r}; give seconds >= 0 (0: {zero_means})")
    return float(value)


def _simd(value, where: str) -> str:
    if value in (None, ""):
        return ""
    if value not in simd.MODES:
        raise GraphError(f"{where}: simd is {value!r}; expected one of {', '.join(simd.MODES)}")
    return str(value)


def load(path: str | Path) -> Graph:
    path = Path(path)
    data = _read(path)
    services = []
    for i, raw in enumerate(data["services"]):
        where = f"{path}: services[{i}]"
        if isinstance(raw, dict) and raw.get("impl") not in (None, "") and "id" in raw:
            # an implementation by name: its command, in place of any command given (a base
            # graph's own included)
            try:
                raw = {**raw, "command": impls.command_for(str(raw["id"]), str(raw["impl"]))}
            except ValueError as exc:
                raise GraphError(f"{where} ({raw['id']}): {exc}") from None
        if not isinstance(raw, dict) or "id" not in raw or "command" not in raw:
            raise GraphError(f"{where}: each service needs an 'id' and a 'command' (or an 'impl')")
        command = raw["command"]
        if isinstance(command, str):
            command = shlex.split(command)
        if not command or not all(isinstance(c, str) for c in command):
            raise GraphError(
                f"{where} ({raw['id']}): command must be a non-empty string or list of strings"
            )
        try:
            keys._chunk(raw["id"], "service id")
            inputs = {str(k): _type_name(str(v)) for k, v in (raw.get("inputs") or {}).items()}
            outputs = {
                keys._chunk(str(k), "output"): _type_name(str(v))
                for k, v in (raw.get("outputs") or {}).items()
            }
        except (GraphError, keys.KeySpaceError) as exc:
            raise GraphError(f"{where} ({raw['id']}): {exc}") from None
        services.append(
            ServiceSpec(
                id=raw["id"],
                command=command,
                host=str(raw.get("host", "localhost")),
                inputs=inputs,
                outputs=outputs,
                config=dict(raw.get("config") or {}),
                simd=_simd(raw.get("simd"), f"{where} ({raw['id']})"),
                impl=str(raw.get("impl") or ""),
            )
        )
    zenoh_part = data.get("zenoh") or {}
    hosts = _hosts(data.get("hosts"), str(path))
    link = _link(data.get("link"), str(path))
    return Graph(
        name=str(data.get("name", path.stem)),
        robot=str(data.get("robot", "robot1")),
        services=services,
        router=str(zenoh_part.get("router", "")),
        zenoh_config=str(zenoh_part.get("config", "")),
        rerun_dir=str((data.get("rerun") or {}).get("dir", "")),
        rerun_period_s=_rerun_seconds(
            data.get("rerun") or {}, "period_s", str(path), "every frame"
        ),
        rerun_rotate_s=_rerun_seconds(data.get("rerun") or {}, "rotate_s", str(path), "one file"),
        path=path,
        simd=_simd(data.get("simd"), str(path)),
        hosts=hosts,
        link=link,
    )


def _endpoints(value, where: str) -> list[str]:
    if value in (None, ""):
        return []
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(e, str) and "/" in e for e in items):
        raise GraphError(
            f"{where}: expected an endpoint like 'tls/10.0.0.1:7448' or a list of them"
        )
    return list(items)


def _hosts(raw, where: str) -> dict[str, HostSpec]:
    if raw in (None, {}):
        return {}
    if not isinstance(raw, dict):
        raise GraphError(f"{where}: hosts must be a table of host name -> its router")
    hosts = {}
    known = {"router", "listen", "connect"}
    for name, part in raw.items():
        at = f"{where}: hosts.{name}"
        if not isinstance(part, dict):
            raise GraphError(f"{at}: expected a table with 'router' (and 'listen', 'connect')")
        unknown = sorted(set(part) - known)
        if unknown:
            raise GraphError(
                f"{at}: unknown setting {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )
        router = _endpoints(part.get("router"), f"{at}.router")
        if len(router) != 1:
            raise GraphError(f"{at}: 'router' must be one endpoint, e.g. 'tcp/127.0.0.1:7447'")
        connect = part.get("connect") or []
        connect = [connect] if isinstance(connect, str) else connect
        if not isinstance(connect, list) or not all(isinstance(c, str) for c in connect):
            raise GraphError(f"{at}.connect: expected a host name or a list of host names")
        hosts[str(name)] = HostSpec(
            name=str(name),
            router=router[0],
            listen=_endpoints(part.get("listen"), f"{at}.listen"),
            connect=list(connect),
        )
    return hosts


def _link(raw, where: str) -> LinkSpec:
    if raw in (None, {}):
        return LinkSpec()
    if not isinstance(raw, dict):
        raise GraphError(f"{where}: link must be a table")
    known = set(LinkSpec.__dataclass_fields__)
    unknown = sorted(set(raw) - known)
    if unknown:
        raise GraphError(
            f"{where}: link: unknown setting {unknown[0]!r} (known: {', '.join(sorted(known))})"
        )
    link = LinkSpec(**raw)
    for name in ("lease_ms", "retry_init_ms", "retry_max_ms"):
        value = getattr(link, name)
        if not isinstance(value, int) or value <= 0:
            raise GraphError(
                f"{where}: link.{name} must be a positive integer of ms, got {value!r}"
            )
    if link.retry_max_ms < link.retry_init_ms:
        raise GraphError(f"{where}: link.retry_max_ms is below link.retry_init_ms")
    if not isinstance(link.frames_hz, (int, float)) or not link.frames_hz > 0:
        raise GraphError(f"{where}: link.frames_hz must be > 0, got {link.frames_hz!r}")
    return link


def validate(graph: Graph) -> list[str]:
    """Problems with the graph, as sentences; an empty list means it holds together."""
    problems = []
    ids = [s.id for s in graph.services]
    for dup in sorted({i for i in ids if ids.count(i) > 1}):
        problems.append(f"service id {dup!r} is used more than once")
    produced = {(s.id, out): t for s in graph.services for out, t in s.outputs.items()}
    for s in graph.services:
        for source, want in s.inputs.items():
            producer, sep, output = source.partition("/")
            if not sep:
                problems.append(f"{s.id}: input {source!r} is not of the form service/output")
                continue
            if producer == "*" or output == "*":
                continue
            if producer not in ids:
                problems.append(
                    f"{s.id}: input {source!r} names service {producer!r}, which is not in the graph"
                )
            elif (producer, output) not in produced:
                outs = ", ".join(o for (p, o) in produced if p == producer) or "nothing"
                problems.append(
                    f"{s.id}: input {source!r}: {producer} does not produce {output!r} (it produces {outs})"
                )
            elif want != "*" and produced[(producer, output)] != want:
                problems.append(
                    f"{s.id}: input {source!r} expects {want}, but {producer} produces {produced[(producer, output)]}"
                )
    problems += _host_problems(graph)
    return problems


def _host_problems(graph: Graph) -> list[str]:
    if not graph.hosts:
        return []
    problems = []
    for s in graph.services:
        if s.host not in graph.hosts:
            problems.append(
                f"{s.id}: host {s.host!r} is not among the graph's hosts ({', '.join(graph.hosts)})"
            )
    for h in graph.hosts.values():
        for other in h.connect:
            if other not in graph.hosts:
                problems.append(f"host {h.name}: connects to {other!r}, which is not a host here")
            elif not graph.hosts[other].listen:
                problems.append(
                    f"host {h.name}: connects to {other}, which listens on no link endpoint"
                )
            elif other == h.name:
                problems.append(f"host {h.name}: connects to itself")
    # every host must reach every other one over the links (either direction carries traffic)
    names = list(graph.hosts)
    linked = {n: set() for n in names}
    for h in graph.hosts.values():
        for other in h.connect:
            if other in linked:
                linked[h.name].add(other)
                linked[other].add(h.name)
    seen, todo = set(), names[:1]
    while todo:
        n = todo.pop()
        if n not in seen:
            seen.add(n)
            todo += linked[n] - seen
    for n in names:
        if n not in seen:
            problems.append(f"host {n}: no link joins it to host {names[0]}")
    if graph.link.certs and any(
        not e.startswith("tls/") for h in graph.hosts.values() for e in h.listen
    ):
        problems.append("link.certs is set, but a link endpoint is not tls/...")
    if graph.link.access_control and not graph.link.certs:
        problems.append("link.access_control names subjects by certificate: it needs link.certs")
    return problems


@dataclass(frozen=True)
class Crossing:
    """Something that crosses between hosts: a service's output consumed on another host."""

    producer: str
    output: str
    message_type: str
    source_host: str
    target_host: str
    consumers: tuple[str, ...]

    def key(self, robot: str) -> str:
        return keys.topic(robot, self.producer, self.output)


def crossings(graph: Graph) -> list[Crossing]:
    """Every output consumed on a host other than its producer's, with its consumers there (an
    input "*/*" takes every output of every other host's services)."""
    by_id = {s.id: s for s in graph.services}
    found: dict[tuple[str, str, str], list[str]] = {}
    for consumer in graph.services:
        for source in consumer.inputs:
            producer, _, output = source.partition("/")
            producers = by_id.values() if producer == "*" else [by_id.get(producer)]
            for p in producers:
                if p is None or p.host == consumer.host:
                    continue
                for out in p.outputs if output == "*" else [output]:
                    if out in p.outputs:
                        found.setdefault((p.id, out, consumer.host), []).append(consumer.id)
    return [
        Crossing(pid, out, by_id[pid].outputs[out], by_id[pid].host, host, tuple(sorted(c)))
        for (pid, out, host), c in sorted(found.items())
    ]


def _resolve_command(command: list[str]) -> list[str]:
    """`stereogrid ...` runs the stereogrid of this environment, whatever PATH says."""
    if command and command[0] == "stereogrid":
        beside = Path(sys.executable).with_name("stereogrid")
        if beside.exists():
            return [str(beside), *command[1:]]
    return list(command)


class _Child:
    def __init__(self, spec: ServiceSpec):
        self.spec = spec
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self.restarts = 0
        self.backoff = 0.0
        self.restart_at: float | None = None


class Supervisor:
    """Runs one host's part of a graph as child processes."""

    def __init__(
        self,
        graph: Graph,
        *,
        host: str = "localhost",
        run_dir: str | Path = "out/run",
        recording_id: str | None = None,
        min_backoff_s: float = 0.5,
        max_backoff_s: float = 10.0,
        stable_s: float = 30.0,
        grace_s: float = 5.0,
    ):
        self.graph = graph
        self.host = host
        self.run_dir = Path(run_dir)
        # one recording for every process of a run: the caller's, else the environment's
        self.recording_id = (
            recording_id
            or os.environ.get(recording.RECORDING_ID_ENV)
            or recording.new_recording_id()
        )
        self.min_backoff_s = min_backoff_s
        self.max_backoff_s = max_backoff_s
        self.stable_s = stable_s
        self.grace_s = grace_s
        self.children = [_Child(s) for s in graph.for_host(host)]
        if not self.children:
            raise GraphError(f"graph {graph.name!r} has no service on host {host!r}")
        self._stopping = False

    def _env(self, spec: ServiceSpec) -> dict[str, str]:
        env = dict(os.environ)
        env[node.ROBOT_ENV] = self.graph.robot
        env[node.NODE_ID_ENV] = spec.id
        env[node.SUPERVISOR_PID_ENV] = str(os.getpid())
        env[recording.RECORDING_ID_ENV] = self.recording_id
        env[node.HOST_ENV] = self.host
        router = self.graph.router_for(self.host)
        if router:
            env[node.CONNECT_ENV] = router
        if self.graph.hosts:
            # clients: a service reaches the others only through its host's router, so nothing
            # bypasses the link (peers would learn each other's addresses and dial them directly)
            env[node.MODE_ENV] = "client"
        if self.graph.zenoh_config:
            env[node.ZENOH_CONFIG_ENV] = self.graph.zenoh_config
        if self.graph.rerun_dir:
            env[recording.RERUN_ENV] = f"file:{Path(self.graph.rerun_dir) / (spec.id + '.rrd')}"
            if self.graph.rerun_period_s:
                env[recording.RERUN_PERIOD_ENV] = repr(self.graph.rerun_period_s)
            if self.graph.rerun_rotate_s:
                env[recording.RERUN_ROTATE_ENV] = repr(self.graph.rerun_rotate_s)
        return env

    def _spawn(self, child: _Child) -> None:
        command = _resolve_command(child.spec.command)
        if child.spec.config:
            config_path = self.run_dir / f"{child.spec.id}.config.json"
            config_path.write_text(json.dumps(child.spec.config, indent=2))
            command += ["--config", str(config_path)]
        if child.spec.simd or self.graph.simd:
            command += ["--simd", child.spec.simd or self.graph.simd]
        log_path = self.run_dir / f"{child.spec.id}.log"
        with open(log_path, "ab") as log_file:
            child.proc = subprocess.Popen(
                command,
                env=self._env(child.spec),
                stdout=log_file,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        child.started_at = time.monotonic()
        child.restart_at = None
        log.info("started %s (pid %d): %s", child.spec.id, child.proc.pid, shlex.join(command))
        self._write_pids()

    def _write_pids(self) -> None:
        pids = {
            c.spec.id: {"pid": c.proc.pid if c.proc else None, "restarts": c.restarts}
            for c in self.children
        }
        tmp = self.run_dir / "pids.json.tmp"
        tmp.write_text(json.dumps(pids))
        tmp.replace(self.run_dir / "pids.json")

    def start(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.graph.rerun_dir:
            Path(self.graph.rerun_dir).mkdir(parents=True, exist_ok=True)
        for child in self.children:
            self._spawn(child)

    def poll(self) -> None:
        now = time.monotonic()
        for child in self.children:
            if child.proc is None or self._stopping:
                continue
            code = child.proc.poll()
            if code is None:
                continue
            if child.restart_at is None:
                ran = now - child.started_at
                child.backoff = (
                    self.min_backoff_s
                    if ran >= self.stable_s or child.backoff == 0
                    else min(child.backoff * 2, self.max_backoff_s)
                )
                child.restart_at = now + child.backoff
                log.warning(
                    "%s exited with %s after %.1f s; restarting in %.1f s",
                    child.spec.id,
                    code,
                    ran,
                    child.backoff,
                )
            elif now >= child.restart_at:
                child.restarts += 1
                self._spawn(child)

    def stop(self) -> dict[str, int | None]:
        """SIGTERM every child, wait for the grace period, then SIGKILL; return the exit codes."""
        self._stopping = True
        for child in self.children:
            if child.proc is not None and child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        codes = {}
        for child in self.children:
            if child.proc is None:
                continue
            try:
                codes[child.spec.id] = child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "%s did not stop within %.1f s; killing it", child.spec.id, self.grace_s
                )
                child.proc.kill()
                codes[child.spec.id] = child.proc.wait()
        return codes
