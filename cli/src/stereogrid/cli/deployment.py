"""The robot + base deployment run on one machine: `stereogrid demo` and `stereogrid bench deploy`.

deploy/robot_base.json5 is run as it is deployed: two `stereogrid run` supervisors, `--host robot`
and `--host base`, each with its own zenoh router, the robot's router dialling the base's over
mutual TLS with access control (certificates made here by `security.init_certs`). Where root and
`ip` are available the two hosts live in network namespaces joined by a veth pair (the robot
10.77.0.2, the base 10.77.0.1), so the link is a real interface that can be cut and whose bytes are
counted; otherwise both are on loopback and the robot dials the base through a LinkRelay, which
counts and cuts the same way. What a run changes over the graph file is written to a small graph
beside its outputs (`base:` the shipped file): the frames and their rate, the drift injected into
the simulator's odometry, the output paths, and in namespaces the base's address.

The run is scored afterwards from what the base recorded (MCAP: evidence, poses, plans, grid
updates, statuses of both hosts), the grid's final checkpoint and the simulator's exact truth.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SHIPPED = Path("deploy/robot_base.json5")
DRIFT = {"odometry_drift_fraction": 0.02, "odometry_drift_deg_per_m": 0.5}
ROBOT_IP, BASE_IP = "10.77.0.2", "10.77.0.1"
LINK_PORT = 7448


# ---------------------------------------------------------------- the link


class Namespaces:
    """Two network namespaces joined by a veth pair (root and `ip` needed)."""

    def __init__(self, tag: str):
        self.robot, self.base = f"sg_robot_{tag}", f"sg_base_{tag}"
        self.dev_robot, self.dev_base = f"sgr{tag}"[:15], f"sgb{tag}"[:15]

    @staticmethod
    def available() -> bool:
        return os.geteuid() == 0 and shutil.which("ip") is not None

    def _ip(self, *args: str, ns: str | None = None) -> None:
        cmd = ["ip", *(["netns", "exec", ns, "ip"] if ns else []), *args]
        subprocess.run(cmd, check=True, capture_output=True, text=True)

    def up(self) -> None:
        self.down()
        for ns in (self.robot, self.base):
            self._ip("netns", "add", ns)
        self._ip("link", "add", self.dev_robot, "type", "veth", "peer", "name", self.dev_base)
        self._ip("link", "set", self.dev_robot, "netns", self.robot)
        self._ip("link", "set", self.dev_base, "netns", self.base)
        for ns, dev, ip in (
            (self.robot, self.dev_robot, ROBOT_IP),
            (self.base, self.dev_base, BASE_IP),
        ):
            self._ip("link", "set", "lo", "up", ns=ns)
            self._ip("addr", "add", f"{ip}/24", "dev", dev, ns=ns)
            self._ip("link", "set", dev, "up", ns=ns)

    def down(self) -> None:
        for ns in (self.robot, self.base):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.robot if host == "robot" else self.base]

    def cut(self) -> None:
        self._ip("link", "set", self.dev_robot, "down", ns=self.robot)

    def restore(self) -> None:
        self._ip("link", "set", self.dev_robot, "up", ns=self.robot)

    def bytes(self) -> tuple[int, int]:
        """(robot -> base, base -> robot) bytes on the wire so far."""
        out = []
        for name in ("tx_bytes", "rx_bytes"):
            path = f"/sys/class/net/{self.dev_robot}/statistics/{name}"
            r = subprocess.run([*self.prefix("robot"), "cat", path], capture_output=True, text=True)
            out.append(int(r.stdout.strip() or 0))
        return out[0], out[1]

    @property
    def describe(self) -> str:
        return (
            f"network namespaces {self.robot} ({ROBOT_IP}) and {self.base} ({BASE_IP}) joined by "
            f"a veth pair"
        )


class LoopbackLink:
    """Both hosts on loopback; the robot dials the base through a relay that counts and cuts."""

    def __init__(self, base_port: int):
        from stereogrid.runtime.relay import LinkRelay

        self.relay = LinkRelay(("127.0.0.1", base_port))

    def up(self) -> None:
        pass

    def down(self) -> None:
        self.relay.close()

    def prefix(self, host: str) -> list[str]:
        return []

    def cut(self) -> None:
        self.relay.cut()

    def restore(self) -> None:
        self.relay.restore()

    def bytes(self) -> tuple[int, int]:
        return self.relay.bytes_up, self.relay.bytes_down

    describe = "loopback (no root or no `ip` here: no network namespaces), through a relay"


# ---------------------------------------------------------------- the run


@dataclass
class Run:
    out: Path
    frames: int
    rate_hz: float
    link_kind: str
    started: float = field(default_factory=time.monotonic)
    startup_s: float = 0.0
    mapped_s: float = 0.0
    bytes_up: int = 0
    bytes_down: int = 0
    exit_codes: dict[str, dict[str, int | None]] = field(default_factory=dict)
    cut: dict = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    recording_id: str = ""
    during: object = None


def _write_graph(
    out: Path,
    *,
    frames: int,
    rate_hz: float,
    netns: bool,
    ports: dict,
    loop: bool = False,
    checkpoint_period_s: float = 1.0,
    rerun: bool = True,
    rerun_period_s: float | None = None,
) -> Path:
    """The shipped graph with this run's changes (a `base:` patch beside the outputs); `loop`: the
    camera's route again and again (frames 0: the whole route) until the run is stopped."""
    shipped = SHIPPED.resolve()
    base_ip = BASE_IP if netns else "127.0.0.1"
    source = "sim:office_moving?" + "&".join(f"{k}={v}" for k, v in DRIFT.items())
    patch = {
        "base": str(shipped),
        "hosts": {
            "robot": {"router": f"tcp/127.0.0.1:{ports['robot']}"},
            "base": {
                "router": f"tcp/127.0.0.1:{ports['base']}",
                "listen": f"tls/{base_ip}:{ports['link']}",
            },
        },
        "link": {"certs": str(out / "certs")},
        "rerun": {
            "dir": str(out / "rerun") if rerun else "",
            # None: the shipped graph's period
            **({} if rerun_period_s is None else {"period_s": rerun_period_s}),
        },
        "services": [
            {
                "id": "camera",
                "config": {"source": source, "count": frames, "rate_hz": rate_hz, "loop": loop},
            },
            {
                "id": "grid",
                "config": {
                    "checkpoint_path": str(out / "grid.sggrid"),
                    "checkpoint_period_s": checkpoint_period_s,
                },
            },
            {"id": "recorder", "config": {"output": str(out / "bus.mcap")}},
        ],
    }
    path = out / "graph.json5"
    path.write_text(json.dumps(patch, indent=1))
    return path


def _robot_view(graph: Path, relay_endpoint: str) -> Path:
    """The graph as the robot sees it through a relay: the base's link address is the relay's."""
    patch = json.loads(graph.read_text())
    patch["hosts"]["base"]["listen"] = relay_endpoint
    path = graph.with_name("graph.robot.json5")
    path.write_text(json.dumps(patch, indent=1))
    return path


def _checkpoint_updates(path: Path) -> int:
    """Sensings in the grid's latest checkpoint (0 while there is none)."""
    from stereogrid.grid.persist import CheckpointError, read_grid

    try:
        header, _, _ = read_grid(path)
    except (CheckpointError, OSError):
        return 0
    return int(header.get("updates", 0))


def _die_with_parent() -> None:
    """In a host's runner, before it starts: SIGTERM it when the demo dies (even by SIGKILL), so
    no deployment outlives its demo (its services then stop with it, as with any supervisor)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _wait_ready(run_dir: Path, ids: list[str], proc: subprocess.Popen, timeout_s: float) -> None:
    """Until every service in run_dir has logged that it runs (each node logs "... running on")."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        logs = [run_dir / f"{i}.log" for i in ids]
        if all(p.exists() and " running on " in p.read_text(errors="replace") for p in logs):
            return
        time.sleep(0.5)


def _stop(proc: subprocess.Popen, timeout: float = 40.0) -> dict[str, int | None]:
    """SIGINT a host's runner; its children's exit codes from its last line."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    codes: dict[str, int | None] = {"runner": proc.returncode}
    for line in (out or "").splitlines():
        if line.startswith("stopped: "):
            for part in line.removeprefix("stopped: ").split(", "):
                name, _, code = part.partition(" exit ")
                codes[name] = int(code) if code.lstrip("-").isdigit() else None
    return codes


@dataclass
class Deployment:
    """Both hosts of a running deployment (deployed())."""

    run: Run
    graph: Path
    ports: dict
    link: object
    procs: dict[str, subprocess.Popen]


@contextlib.contextmanager
def deployed(
    out: Path,
    *,
    frames: int,
    rate_hz: float,
    use_netns: bool | None = None,
    loop: bool = False,
    checkpoint_period_s: float = 1.0,
    rerun: bool = True,
    rerun_period_s: float | None = None,
):
    """Start the base, wait until its services run, start the robot; stop both on exit (the robot
    first, so the base records its last statuses; the base then checkpoints)."""
    from stereogrid.runtime import graph as g
    from stereogrid.runtime import recording, security
    from stereogrid.runtime.bus import free_port

    out.mkdir(parents=True, exist_ok=True)
    for stale in ("bus.mcap", "grid.sggrid", "rerun", "robot", "base"):
        p = out / stale
        shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    netns = Namespaces.available() if use_netns is None else use_netns
    ports = {"robot": 7447, "base": 7457, "link": LINK_PORT} if netns else {
        name: free_port() for name in ("robot", "base", "link")
    }  # fmt: skip
    security.init_certs(
        out / "certs", ["robot", "base"], ip_addresses=("127.0.0.1", BASE_IP, ROBOT_IP), force=True
    )
    graph = _write_graph(out, frames=frames, rate_hz=rate_hz, netns=netns, ports=ports, loop=loop,
                         checkpoint_period_s=checkpoint_period_s, rerun=rerun,
                         rerun_period_s=rerun_period_s)  # fmt: skip
    if netns:
        link = Namespaces(str(os.getpid() % 100000))
        robot_graph = graph
    else:
        link = LoopbackLink(ports["link"])
        robot_graph = _robot_view(graph, link.relay.endpoint("tls"))
    run = Run(out, frames, rate_hz, link.describe, recording_id=recording.new_recording_id())
    env = {**os.environ, recording.RECORDING_ID_ENV: run.recording_id}  # one recording, both hosts
    stereogrid = str(Path(sys.executable).with_name("stereogrid"))
    procs: dict[str, subprocess.Popen] = {}
    try:
        link.up()
        for host, path in (("base", graph), ("robot", robot_graph)):
            (out / host).mkdir(parents=True, exist_ok=True)
            procs[host] = subprocess.Popen(
                [*link.prefix(host), stereogrid, "run", str(path), "--host", host,
                 "--run-dir", str(out / host)],
                stdout=subprocess.PIPE, stderr=open(out / f"{host}.log", "w"),  # noqa: SIM115
                text=True, env=env, preexec_fn=_die_with_parent,
            )  # fmt: skip
            if host == "base":
                # the base is up before the robot comes online: its grid, localize and planner
                # take the robot's first pairs as they come, not from the backlog afterwards
                _wait_ready(out / "base", [s.id for s in g.load(graph).for_host("base")],
                            procs["base"], timeout_s=240)  # fmt: skip
        yield Deployment(run, graph, ports, link, procs)
    finally:
        for host in ("robot", "base"):
            if host in procs:
                run.exit_codes[host] = _stop(procs[host])
        link.down()


def run_deployment(
    out: Path,
    *,
    frames: int,
    rate_hz: float,
    cut_s: float = 0.0,
    cut_after: int = 0,
    timeout_s: float = 600.0,
    progress=None,
    use_netns: bool | None = None,
    during=None,
    rerun_period_s: float | None = None,
) -> Run:
    """Run robot and base until the base's grid has folded every frame; cut the link for cut_s
    seconds once cut_after frames are in (0 = no cut)."""
    with deployed(out, frames=frames, rate_hz=rate_hz, use_netns=use_netns,
                  rerun_period_s=rerun_period_s) as d:  # fmt: skip
        run, link, procs = d.run, d.link, d.procs
        checkpoint = out / "grid.sggrid"
        deadline = time.monotonic() + timeout_s
        done = 0
        first = None
        cut_at = None
        while done < frames:
            if time.monotonic() > deadline:
                run.problems.append(
                    f"the base's grid folded {done} of {frames} pairs in {timeout_s:.0f} s"
                )
                break
            for host, p in procs.items():
                if p.poll() is not None:
                    run.problems.append(f"the {host} runner exited with {p.returncode}")
            if run.problems:
                break
            time.sleep(0.25)
            done = _checkpoint_updates(checkpoint)
            if done and first is None:
                first = time.monotonic()
                run.startup_s = first - run.started
                if during is not None:  # e.g. the intruders, while the deployment runs
                    run.during = during(out, d.ports, link)
            if progress is not None:
                progress(done)
            if cut_s > 0 and cut_at is None and done >= cut_after:
                before = link.bytes()
                link.cut()
                cut_at = time.monotonic()
                time.sleep(cut_s)
                link.restore()
                run.cut = {"at_pairs": done, "seconds": cut_s, "restored": time.monotonic(),
                           "bytes_before": before}  # fmt: skip
            elif run.cut and "resume_s" not in run.cut and done > run.cut["at_pairs"]:
                # the base folds again (seen through its checkpoints, written every second)
                run.cut["resume_s"] = time.monotonic() - run.cut["restored"]
        run.mapped_s = time.monotonic() - (first or run.started)
        run.bytes_up, run.bytes_down = link.bytes()
    return run


# ---------------------------------------------------------------- scoring


def score(run: Run) -> dict:
    """The run's figures from what the base recorded, its final map and the simulator's truth."""
    from stereogrid.camera import open_source
    from stereogrid.geometry import invert
    from stereogrid.grid import EvidenceGrid, Forgetting
    from stereogrid.localize.poses import errors
    from stereogrid.messages import codec
    from stereogrid.messages.codec import MessageError
    from stereogrid.messages.evidence import msg_to_evidence
    from stereogrid.pipeline.evaluate import score_map
    from stereogrid.planner.check import check_against_truth
    from stereogrid.planner.robot import RobotShape
    from stereogrid.runtime import graph as g
    from stereogrid.runtime.mcap_log import read_bus_log
    from stereogrid.v1 import evidence_pb2, grid_pb2, planner_pb2, pose_pb2, status_pb2

    shipped = g.load(run.out / "graph.json5")
    from stereogrid.cli.main import service_settings

    settings = {s.id: service_settings(s) for s in shipped.services}
    grid_cfg, camera = settings["grid"], settings["camera"]
    src = open_source(camera.source, seed=camera.seed)
    spec = grid_cfg.spec()
    cell = spec.cell_size
    th = grid_cfg.thresholds

    poses: dict[int, pose_pb2.PoseEstimate] = {}
    plans: list[planner_pb2.Plan] = []
    updates: list[tuple[int, int]] = []
    evidence: dict[int, list] = {}
    statuses: dict[tuple[str, str], status_pb2.NodeStatus] = {}
    by_type = {
        "stereogrid.v1.PoseEstimate": pose_pb2.PoseEstimate,
        "stereogrid.v1.Plan": planner_pb2.Plan,
        "stereogrid.v1.GridUpdate": grid_pb2.GridUpdate,
        "stereogrid.v1.StereoEvidence": evidence_pb2.StereoEvidence,
        "stereogrid.v1.NodeStatus": status_pb2.NodeStatus,
    }
    mcap = run.out / "bus.mcap"
    messages = 0
    for m in read_bus_log(mcap) if mcap.exists() else []:
        messages += 1
        cls = by_type.get(m.schema)
        if cls is None:
            continue
        try:
            msg = codec.decode(cls, m.payload, m.schema)
        except MessageError:  # a bad record is counted as missing, not fatal
            continue
        if cls is pose_pb2.PoseEstimate:
            poses[msg.frame_index] = msg
        elif cls is planner_pb2.Plan and m.key.endswith("/navigator/plan"):
            plans.append(msg)
        elif cls is grid_pb2.GridUpdate:
            # the header carries the capture stamp; the put's zenoh timestamp is when the base's
            # grid had the pair in (wall clock, as the camera's publication time)
            updates.append((m.publish_time_ns, msg.frame_published_ns))
        elif cls is evidence_pb2.StereoEvidence:
            evidence.setdefault(msg.frame_index, []).append(msg)
        elif cls is status_pb2.NodeStatus:
            statuses[(msg.service, msg.node_id)] = msg

    result: dict = {"messages_recorded": messages}
    occ, free, vis = src.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
    checkpoint = run.out / "grid.sggrid"
    if checkpoint.exists():
        live = EvidenceGrid.load(checkpoint)
        c = live.classify(th.occupied, th.free)
        q = score_map(c == 1, c == -1, occ, free, vis)
        result.update(map_f1=q["f1"], free_acc=q["free_acc"], sensings=live.updates)
        # the same recorded evidence thrown at the true poses and at the odometry
        model, fg = grid_cfg.model.build(), Forgetting(**vars(grid_cfg.forgetting))
        for name, truth_poses in (("truth", src.poses_truth), ("odometry", src.poses_odometry)):
            grid = EvidenceGrid(spec, forgetting=fg)
            for i in sorted(evidence):
                if i >= len(truth_poses):
                    continue
                grid.begin_sensing()
                for msg in sorted(evidence[i], key=lambda e: e.part):
                    ev = msg_to_evidence(msg)
                    ev = ev.moved(truth_poses[i] @ invert(ev.T_world_rig))
                    grid.insert_stereo(ev.left_origin, ev.right_origin, ev.endpoints, ev.weights,
                                       ev.disparities, model, rays=grid_cfg.rays)  # fmt: skip
                grid.end_sensing()
            cc = grid.classify(th.occupied, th.free)
            result[f"map_f1_{name}_poses"] = score_map(cc == 1, cc == -1, occ, free, vis)["f1"]
    loc = {
        i: errors(codec.transform_to_matrix(p.estimate), src.poses_truth[i])[0] / cell
        for i, p in poses.items()
        if i < len(src.poses_truth)
    }
    odo = {i: errors(src.poses_odometry[i], src.poses_truth[i])[0] / cell for i in loc}
    result.update(
        localized_frames=len(loc),
        localize_max_err_cells=max(loc.values()) if loc else float("nan"),
        localize_mean_err_cells=float(np.mean(list(loc.values()))) if loc else float("nan"),
        odometry_max_err_cells=max(odo.values()) if odo else float("nan"),
        localize_err_cells_per_frame={int(i): round(v, 3) for i, v in sorted(loc.items())},
    )
    nav = settings.get("navigator")
    planner = settings.get("planner")
    shape = (
        RobotShape.box(*planner.robot_box, clearance=planner.robot_clearance) if planner else None
    )
    plan_rows = []
    for p in plans:
        row = {"found": bool(p.found), "length_m": float(p.length_m) if p.found else 0.0}
        if p.found and shape is not None and len(p.poses):
            pts = np.array([[q.x, q.y, q.yaw] for q in p.poses])
            row["meets_obstacle"] = bool(
                check_against_truth(pts, shape, occ, spec, ground_z=planner.ground_z).meets_obstacle
            )
        plan_rows.append(row)
    result.update(
        plans=plan_rows,
        plans_found=sum(r["found"] for r in plan_rows),
        plans_meeting_obstacles=sum(r.get("meets_obstacle", False) for r in plan_rows),
        navigator_goals=len(nav.goals) if nav else 0,
    )
    lat = sorted((done - sent) * 1e-6 for done, sent in updates if sent and done > sent)
    if lat:
        result.update(
            latency_p50_ms=float(np.percentile(lat, 50)),
            latency_p99_ms=float(np.percentile(lat, 99)),
        )
    pairs = max(1, result.get("sensings", run.frames))
    result.update(
        link_bytes_per_pair=run.bytes_up / pairs,
        link_bytes_per_pair_down=run.bytes_down / pairs,
        link_bytes_up=run.bytes_up,
        link_bytes_down=run.bytes_down,
    )
    host = {k[1]: s for k, s in statuses.items() if k[0] == "host"}
    result["hosts_seen_at_base"] = sorted(host)
    result["restarts"] = {h: s.metrics.get("restarts", 0.0) for h, s in host.items()}
    return result


# ---------------------------------------------------------------- the commands


def _log_link_figures(rec, run: Run, figures: dict) -> None:
    """The link's figures and the plans into the demo's part of the recording."""
    if rec is None:
        return
    import rerun as rr

    text = "\n".join(
        f"- {k}: {v:.4g}" if isinstance(v, float) else f"- {k}: {v}"
        for k, v in figures.items()
        if not isinstance(v, (dict, list))
    )
    rec.log("deployment/summary", rr.TextDocument(f"link: {run.link_kind}\n\n{text}",
                                                   media_type="text/markdown"), static=True)  # fmt: skip
    for i, err in figures.get("localize_err_cells_per_frame", {}).items():
        rec.set_time("frame", sequence=int(i))
        rec.log("stats/deployment/localize_err_cells", rr.Scalars(float(err)))


def demo_main(args) -> int:
    """`stereogrid demo`: the deployment on this machine, scored, with one rerun recording."""
    from tqdm import tqdm

    from stereogrid.pipeline import bus_run, record
    from stereogrid.runtime import recording
    from stereogrid.runtime.recording import RecordingConfig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)  # an unwritable folder is said before anything starts
    frames = max(1, min(int(args.frames), 20))
    rate = float(getattr(args, "rate", 0.0) or 2.0)
    print("stereogrid demo: a robot and a base station on this machine, as deployed")
    print(f"(graph {SHIPPED}): the robot runs camera, calibrate and stereo; the base runs grid,")
    print("localize, planner, navigator and the recorder; each host its own zenoh router, linked")
    print("over mutual TLS with access control. The scene: the office with a moving chair, the")
    print("odometry drifting 2 % of distance and 0.5 deg per metre.\n")
    bar = tqdm(total=frames, desc="pairs in the base's grid", unit="pair")
    # every one of the demo's few frames in its recording (the shipped graph logs one a second)
    run = run_deployment(out, frames=frames, rate_hz=rate, rerun_period_s=0.0,
                         progress=lambda n: bar.update(max(0, min(n, frames) - bar.n)))  # fmt: skip
    bar.close()
    print(f"link                  {run.link_kind}")
    figures = score(run)
    rec = recording.open_recording(
        RecordingConfig(sink="file", path=str(out / "rerun" / "demo.rrd"),
                        recording_id=run.recording_id)
    )  # fmt: skip
    record.send_blueprint(rec)
    _log_link_figures(rec, run, figures)
    if rec is not None:
        rec.flush()
        rec.disconnect()
    merged = bus_run.merge_recordings(out, "demo.rrd")
    ids, paths = recording.rrd_contents(merged)
    problems = list(run.problems)
    f = figures
    print(
        f"services up           first pair in the base's grid {run.startup_s:.0f} s after the start"
    )
    if "map_f1" in f:
        print(
            f"map vs ground truth   F1 {f['map_f1']:.3f} in the loop (true poses "
            f"{f['map_f1_truth_poses']:.3f}, odometry alone {f['map_f1_odometry_poses']:.3f}); "
            f"free-space accuracy {f['free_acc']:.3f}; {f['sensings']} pairs"
        )
    else:
        problems.append("the base's grid left no checkpoint")
    print(
        f"localization          {f['localized_frames']} frames: max error "
        f"{f['localize_max_err_cells']:.2f} cells (mean {f['localize_mean_err_cells']:.2f}); "
        f"the drifting odometry's max {f['odometry_max_err_cells']:.2f} cells"
    )
    print("  per frame (cells)   " + " ".join(
        f"{v:.2f}" for v in f["localize_err_cells_per_frame"].values()))  # fmt: skip
    for n, p in enumerate(f["plans"]):
        verdict = "meets an obstacle" if p.get("meets_obstacle") else "clear of every obstacle"
        print(f"  plan {n}              " + (f"{p['length_m']:.2f} m, {verdict} (truth)" if p["found"]
                                         else "none found"))  # fmt: skip
    print(
        f"plans                 {len(f['plans'])} asked by the navigator, {f['plans_found']} found, "
        f"{f['plans_meeting_obstacles']} meeting a ground-truth obstacle"
    )
    print(
        f"link bytes per pair   robot -> base {f['link_bytes_per_pair'] / 1e3:.1f} kB, base -> robot "
        f"{f['link_bytes_per_pair_down'] / 1e3:.1f} kB (a 640x480 pair is 614 kB)"
    )
    if "latency_p50_ms" in f:
        print(
            f"latency               frame captured -> base grid updated p50 "
            f"{f['latency_p50_ms']:.0f} ms, p99 {f['latency_p99_ms']:.0f} ms at {rate:g} Hz"
        )
    for host, codes in run.exit_codes.items():
        print(f"exit codes {host:6}     " + ", ".join(f"{k} {v}" for k, v in codes.items()))
        bad = {k: v for k, v in codes.items() if v not in (0, None)}
        if bad:
            problems.append(f"{host}: {bad} (logs in {out / host})")
            for service in bad:
                log_path = out / host / f"{service}.log"
                if log_path.exists():  # what it last did says why it would not stop
                    tail = log_path.read_text(errors="replace").splitlines()[-3:]
                    problems.append(f"{service}'s last log lines: " + " | ".join(tail))
    print(f"rerun recording       {merged}: {len(paths)} entity paths, {len(ids)} recording id(s)")
    print(f"recorded at the base  {out / 'bus.mcap'} ({f['messages_recorded']} messages)")
    if f["plans_meeting_obstacles"]:
        problems.append(f"{f['plans_meeting_obstacles']} plans meet a ground-truth obstacle")
    (out / "summary.json").write_text(json.dumps({**f, "link": run.link_kind}, indent=1))
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    return 1 if problems else 0


def intruders(out: Path, ports: dict, link) -> dict:
    """Four intruders at the base's link endpoint, each trying to publish evidence the base's
    services take and to read the robot's camera frames: no certificate, a certificate of another
    CA, one of ours whose name no rule lists, and (where a password is configured, which the shipped
    graph does not) a wrong password. Loopback deployments only (the endpoint must be reachable)."""
    from stereogrid.runtime import keys, security
    from stereogrid.runtime.bus import BusConfig, open_session
    from stereogrid.runtime.intrusion import intruder_config, probe_intruder

    endpoint = link.relay.endpoint("tls")
    ours = security.load_certs(out / "certs", "base")
    other = security.init_certs(out / "other_ca", ["robot"], force=True)["robot"]
    named = security.issue_host_cert(out / "certs", "intruder", days=30,
                                     dns_names=("localhost",), ip_addresses=("127.0.0.1",))  # fmt: skip
    cases = {
        "no_certificate": intruder_config(endpoint, ca=ours.ca),
        "other_ca": intruder_config(endpoint, ca=ours.ca, cert=other),
        "name_not_in_rules": intruder_config(endpoint, ca=ours.ca, cert=named),
    }

    def local(port: int):
        return open_session(BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], listen=[],
                                      multicast_scouting=False))  # fmt: skip

    base, robot = local(ports["base"]), local(ports["robot"])
    reports = {}
    try:
        for name, config in cases.items():
            r = probe_intruder(
                name, config,
                write_key=keys.topic("robot1", "stereo", "evidence"), write_observer=base,
                read_key=keys.topic("robot1", "camera", "frames"), read_source=robot,
            )  # fmt: skip
            reports[name] = r.as_dict()
    finally:
        base.close()
        robot.close()
    return reports


def bench_main(args) -> int:
    """`stereogrid bench deploy`: the link's bytes and latency at the camera's rate over TLS, a
    cut, and the intruders."""
    from stereogrid.runtime import cli_common

    out = Path(args.out)
    args.frames = max(1, min(int(args.frames), 20))  # the office route has 20 pairs
    # loopback, so that the intruders reach the link endpoint; the same run without a cut first
    uncut = run_deployment(out / "uncut", frames=args.frames, rate_hz=args.rate, use_netns=False,
                           during=intruders)  # fmt: skip
    f_uncut = score(uncut)
    run = run_deployment(out / "cut", frames=args.frames, rate_hz=args.rate, cut_s=args.cut_s,
                         cut_after=max(1, args.frames // 4), use_netns=False)  # fmt: skip
    f = score(run)
    agree = float("nan")
    from stereogrid.grid import EvidenceGrid

    a, b = out / "uncut" / "grid.sggrid", out / "cut" / "grid.sggrid"
    if a.exists() and b.exists():
        ga, gb = EvidenceGrid.load(a), EvidenceGrid.load(b)
        agree = float((ga.classify(0.51, 0.3) == gb.classify(0.51, 0.3)).mean())
    reports = uncut.during or {}
    result = {
        "link": run.link_kind,
        "rate_hz": args.rate,
        "frames": args.frames,
        "link_bytes_per_pair": f_uncut["link_bytes_per_pair"],
        "link_bytes_per_pair_down": f_uncut["link_bytes_per_pair_down"],
        "frame_bytes": 640 * 480 * 2,
        "latency_p50_ms": f_uncut.get("latency_p50_ms"),
        "latency_p99_ms": f_uncut.get("latency_p99_ms"),
        "map_f1": f_uncut.get("map_f1"),
        "localize_max_err_cells": f_uncut["localize_max_err_cells"],
        "plans_meeting_obstacles": f_uncut["plans_meeting_obstacles"],
        "cut_s": args.cut_s,
        "cut_resume_s": run.cut.get("resume_s"),
        "cut_cells_agree": agree,
        "restarts_during_cut": sum(f["restarts"].values()),
        "intruders": sorted(reports),
        "unauthorised_reads": sum(r["unauthorised_reads"] for r in reports.values()),
        "unauthorised_writes_accepted": sum(
            r["unauthorised_writes_accepted"] for r in reports.values()
        ),
        "problems": uncut.problems + run.problems,
    }
    cli_common.print_json(result) if getattr(args, "json", False) else print(result)
    return 1 if result["problems"] else 0
