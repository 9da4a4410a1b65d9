"""Crashes and a base that goes away, on a robot and a base that are each a real `stereogrid run`
(issue 26, item 6): real processes, real zenoh, nothing mocked.

1. Every service of the evidence chain is killed with SIGKILL in turn while the camera runs; each
   host's supervisor restarts it; the run completes, the restarted grid takes up its checkpoint
   without counting a pair twice (its map equals a never-killed grid's on the robot), the
   restarted stereo node takes the camera's latched calibration and makes evidence again.
2. The base's runner is killed for a while: the robot's services go on untouched, its host (and
   `stereogrid status`) reports the link down; the base comes back, its grid restores its
   checkpoint and takes what the stereo node sensed meanwhile from the stereo backlog.

What a restarted sim camera does: CameraNode keeps no state across processes, so it starts its
source again at frame `start` (0) and sends the same frames with the same stamps
(SimSource: start_ns + i * frame_period_ns) and poses, as a looped camera does. The grids take
them as new sensings of the same places (they cannot tell a replay from a loop; the looped-camera
bench relies on folding them), so a camera killed after k frames makes the run k pairs longer;
"complete" here is: every one of the FRAMES frames of the camera's last run reaches both grids,
less what the stereo node's own restart loses (frames published while it was down: camera
frames have no backlog), and the killed grid ends with exactly the never-killed one's sensings.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

from stereogrid.cli.demo import _grid_from_snapshot
from stereogrid.runtime import bus, keys
from stereogrid.v1 import grid_pb2
from tests.conftest import wait_until
from tests.deploy.hosts import STEREOGRID, Host, alive, client, local_services, status, write

ROBOT, REF = "robot1", "refbot"


def _graph(tmp_path, ports: dict[str, int], frames: int) -> Path:
    svc = local_services()
    camera, stereo, grid = svc["camera"], svc["stereo"], svc["grid"]
    # the office sweep is 20 poses; past them the camera goes round again (new stamps)
    # at 320 x 240 (a quarter of local.json5's pixels: the two cores hold five services)
    camera["config"].update(
        source=f"sim:office?frames={frames}", count=frames, rate_hz=2.0, width=320, height=240
    )
    camera["host"] = stereo["host"] = "robot"
    grid["host"] = "base"
    grid["config"]["model"]["focal_px"] = 160.0 / math.tan(math.radians(30.0))  # 60 deg
    grid["config"].update(
        checkpoint_path=str(tmp_path / "base_grid.sggrid"),
        checkpoint_period_s=1.0,
        snapshot_period_s=0.5,
    )
    # the same grid on the robot, on the stereo node's side of the link, never killed: the
    # reference (no checkpoint)
    reference = {
        **grid,
        "id": "grid_ref",
        "host": "robot",
        "command": ["stereogrid", "grid", "--robot", REF],
        "config": {
            **{k: v for k, v in grid["config"].items() if not k.startswith("checkpoint")},
            "evidence_topic": keys.topic(ROBOT, "stereo", "evidence"),
        },
    }
    graph = {
        "name": f"faults{os.getpid()}",
        "robot": ROBOT,
        "hosts": {
            "robot": {"router": f"tcp/127.0.0.1:{ports['robot']}", "connect": "base"},
            "base": {
                "router": f"tcp/127.0.0.1:{ports['base']}",
                "listen": f"tcp/127.0.0.1:{ports['link']}",
            },
        },
        "link": {"lease_ms": 2000, "retry_init_ms": 250, "retry_max_ms": 1000},
        "services": [camera, stereo, reference, grid],
    }
    return write(tmp_path / "graph.json5", graph)


class Folds:
    """A grid's GridUpdates as they come: (arrival, frame index, sensings)."""

    def __init__(self, session, robot: str):
        self.items: list[tuple[float, int, int]] = []
        self._lock = threading.Lock()
        self._sub = bus.Subscriber(
            session, keys.topic(robot, "grid", "updates"), grid_pb2.GridUpdate,
            callback=self._on, queue_size=256,
        )  # fmt: skip

    def _on(self, item) -> None:
        m = item.message
        with self._lock:
            self.items.append((time.monotonic(), m.frame_index, m.sensings))

    def passes(self) -> list[list[tuple[float, int, int]]]:
        """The updates split into the camera's runs (a frame index below the one before begins
        a new run)."""
        with self._lock:
            items = list(self.items)
        runs: list[list[tuple[float, int, int]]] = []
        for it in items:
            if not runs or it[1] < runs[-1][-1][1]:
                runs.append([])
            runs[-1].append(it)
        return runs

    def close(self) -> None:
        self._sub.close()


def _snapshot(session, robot: str):
    key = keys.procedure(robot, "grid", "snapshot")
    msg = bus.call(session, key, grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot, timeout=10)
    return _grid_from_snapshot(msg)


def _brief(s) -> str:
    if s is None:
        return "no status"
    m = {k: round(v, 1) for k, v in s.metrics.items() if k in ("sensings", "frames_published")}
    return (
        f"received {s.received} processed {s.processed} dropped {s.dropped} rejected "
        f"{s.rejected} {m} {s.last_error[:200]!r}"
    )


def _agree(a, b) -> float:
    return float((a.classify(0.51, 0.3) == b.classify(0.51, 0.3)).mean())


def _kill(host: Host, service: str, session, robot: str = ROBOT) -> tuple[float, float]:
    """SIGKILL a service's process; wait for its supervisor to start it again and for the new
    process's status. Returns (kill time, seconds until the new process reported)."""
    before = host.supervised()[service]
    os.kill(before["pid"], signal.SIGKILL)
    t_kill = time.monotonic()
    wait_until(
        lambda: (
            (now := host.supervised().get(service, {})).get("restarts") == before["restarts"] + 1
            and now["pid"] != before["pid"]
        ),
        timeout=15,
        interval=0.05,
    )
    assert not alive(before["pid"]), f"{service}'s old process still runs"
    # the old process's latched status went with it: a status that says it ran for less time
    # than since the kill is the new one's
    wait_until(
        lambda: (
            (s := status(session, robot, service)) is not None
            and s.uptime_s < time.monotonic() - t_kill
        ),
        timeout=45,
        interval=0.1,
    )
    return t_kill, time.monotonic() - t_kill


FRAMES = 30  # the camera's run, at 2 Hz


def _stopped_cleanly(*hosts: Host) -> None:
    for h in hosts:
        codes = h.exit_codes()
        assert h.proc.returncode == 0 and codes and set(codes.values()) == {"0"}, (
            f"{h.name}: runner exit {h.proc.returncode}, services {codes}\n{h.logs()}"
        )


def test_each_service_killed_in_turn_is_restarted_and_the_map_loses_nothing(tmp_path):
    ports = {name: bus.free_port() for name in ("robot", "base", "link")}
    graph = _graph(tmp_path, ports, FRAMES)
    t0 = time.monotonic()
    base = Host(graph, "base", tmp_path / "base")
    robot = at_robot = at_base = ref_folds = None
    try:
        at_base = client(f"tcp/127.0.0.1:{ports['base']}")
        wait_until(lambda: status(at_base, ROBOT, "grid"), timeout=90, interval=0.2)
        robot = Host(graph, "robot", tmp_path / "robot")
        at_robot = client(f"tcp/127.0.0.1:{ports['robot']}")
        ref_folds = Folds(at_robot, REF)

        def pass_indices(n: int) -> list[int]:
            runs = ref_folds.passes()
            return [i for _, i, _ in runs[n]] if len(runs) > n else []

        def published() -> int:  # by the camera's current process
            s = status(at_robot, ROBOT, "camera")
            return s.processed if s is not None else 0

        # 1. the camera, after a few frames: it starts them again from frame 0
        wait_until(lambda: published() >= 3, timeout=90, interval=0.1)
        t_camera, camera_back_s = _kill(robot, "camera", at_robot)
        # 2. the stereo node, once the camera's second run is past the first one's frames
        wait_until(lambda: len(pass_indices(0)) >= 3, timeout=30, interval=0.1)
        wait_until(
            lambda: published() >= len(pass_indices(0)) + 3 and len(pass_indices(1)) >= 1,
            timeout=30,
            interval=0.1,
        )
        t_stereo, _ = _kill(robot, "stereo", at_robot)
        wait_until(
            lambda: (s := status(at_robot, ROBOT, "stereo")) and s.processed >= 1,
            timeout=30,
            interval=0.1,
        )
        stereo_back_s = time.monotonic() - t_stereo  # till its first evidence
        stereo = status(at_robot, ROBOT, "stereo")
        assert stereo.rejected == 0, f"the restarted stereo node rejected frames: {stereo}"
        # 3. the grid on the base, with a checkpoint behind it that holds the restarted stereo
        # node's evidence, and evidence coming in
        folded_at_stereo_back = int(status(at_robot, REF, "grid").metrics["sensings"])
        wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid"))
                and s.metrics.get("checkpoint_sensings", 0) >= folded_at_stereo_back + 1
            ),
            timeout=30,
            interval=0.1,
        )
        before = status(at_base, ROBOT, "grid")
        t_grid, grid_back_s = _kill(base, "grid", at_base)
        grid = wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid")) and "restored_sensings" in s.metrics and s
            ),
            timeout=10,
            interval=0.1,
        )
        # the camera's second run ends: its last frame in the reference grid, then in the base's
        wait_until(lambda: FRAMES - 1 in pass_indices(1), timeout=60, interval=0.2)
        ref = wait_until(lambda: status(at_robot, REF, "grid"), timeout=5)
        ref_sensings = int(ref.metrics["sensings"])
        wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid"))
                and s.metrics.get("sensings", 0) >= ref_sensings
            ),
            timeout=30,
            interval=0.2,
        )
        t_done = time.monotonic()
        time.sleep(1.0)  # nothing more may come: a pair folded twice would show now
        grid = status(at_base, ROBOT, "grid")
        ref = status(at_robot, REF, "grid")
        a, b = _snapshot(at_base, ROBOT), _snapshot(at_robot, REF)
        agree = _agree(a, b)
        runs = ref_folds.passes()
        robot_pids, base_pids = robot.supervised(), base.supervised()
    finally:
        if ref_folds is not None:
            ref_folds.close()
        for s in (at_robot, at_base):
            if s is not None:
                s.close()
        if robot is not None:
            robot.stop()
        base.stop()

    # pairs lost: frames of the camera's second run that no grid saw, each put on the last kill
    # before the first later frame came in
    second = runs[1]
    seen = {i for _, i, _ in second}
    kills = [("camera", t_camera), ("stereo", t_stereo), ("grid", t_grid)]
    lost = {name: 0 for name, _ in kills}
    for m in sorted(set(range(FRAMES)) - seen):
        came = min(t for t, i, _ in second if i > m)
        lost[max((k for k in kills if k[1] < came), key=lambda k: k[1])[0]] += 1
    print(
        f"\nkilled camera after {len(runs[0])} pairs (back in {camera_back_s:.1f} s), stereo "
        f"(first evidence {stereo_back_s:.1f} s after), grid (status {grid_back_s:.1f} s after, "
        f"restored {grid.metrics['restored_sensings']:.0f} sensings of {before.metrics['sensings']:.0f}"
        f", {grid.metrics.get('evidence_already_in_checkpoint', 0):.0f} evidence messages already "
        f"in it); pairs lost per kill {lost}; sensings base {a.updates} reference {b.updates} "
        f"({len(runs)} camera runs: {[len(r) for r in runs]}); cells agree {agree:.5f}; "
        f"incomplete pairs base {grid.metrics.get('pairs_incomplete', 0):.0f} reference "
        f"{ref.metrics.get('pairs_incomplete', 0):.0f}; done {t_done - t0:.1f} s"
    )
    assert len(runs) == 2, f"the camera ran {len(runs)} times: {[len(r) for r in runs]}"
    assert {k: v["restarts"] for k, v in robot_pids.items()} == {
        "camera": 1, "stereo": 1, "grid_ref": 0
    }  # fmt: skip
    assert {k: v["restarts"] for k, v in base_pids.items()} == {"grid": 1}
    assert lost["camera"] == 0 and lost["grid"] == 0, lost
    assert lost["stereo"] <= 12, f"the stereo node's restart lost {lost['stereo']} pairs"
    assert len(runs[0]) + FRAMES - lost["stereo"] == b.updates, "the reference missed pairs"
    assert grid.metrics["restored_sensings"] >= 1
    assert grid.metrics.get("evidence_already_in_checkpoint", 0) >= 1
    # every pair once: the killed grid holds the never-killed one's sensings, no more
    assert a.updates == b.updates, f"base {a.updates} sensings, reference {b.updates}"
    assert int(grid.metrics["sensings"]) == a.updates
    assert (b.classify(0.51, 0.3) == 1).sum() > 1000
    assert agree >= 0.99, f"killed and never-killed maps agree on {agree:.5f} of the cells"
    _stopped_cleanly(robot, base)


DOWN_FRAMES = 50  # the camera's run (25 s) while the base goes away and comes back
DOWN_S = 20.0  # the base's runner is dead this long (the bench takes the full 30 s)


def test_the_base_down_the_robot_goes_on_and_the_base_catches_up(tmp_path):
    ports = {name: bus.free_port() for name in ("robot", "base", "link")}
    graph = _graph(tmp_path, ports, DOWN_FRAMES)
    # a registry of routers of this test's own, for `stereogrid status` to find them through
    env = {"XDG_RUNTIME_DIR": str(tmp_path / "xdg")}
    (tmp_path / "xdg").mkdir()
    t0 = time.monotonic()
    base = Host(graph, "base", tmp_path / "base", env)
    robot = base2 = at_robot = at_base = None
    try:
        at_base = client(f"tcp/127.0.0.1:{ports['base']}")
        wait_until(lambda: status(at_base, ROBOT, "grid"), timeout=90, interval=0.2)
        robot = Host(graph, "robot", tmp_path / "robot", env)
        at_robot = client(f"tcp/127.0.0.1:{ports['robot']}")

        def robot_host():
            return status(at_robot, ROBOT, "host")

        wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid"))
                and s.processed >= 3
                and s.metrics.get("checkpoints_written", 0) >= 1
            ),
            timeout=90,
            interval=0.1,
        )
        robot_pids = robot.supervised()
        orphans = base.pids()
        at_base.close()
        at_base = None
        base.proc.kill()  # the base's runner, SIGKILL: its router goes at once
        base.proc.wait()
        t_down = time.monotonic()
        # its services see their supervisor gone and stop by themselves (the grid checkpoints)
        wait_until(lambda: not any(alive(p) for p in orphans.values()), timeout=10, interval=0.1)
        orphans_gone_s = time.monotonic() - t_down
        wait_until(lambda: (h := robot_host()) and h.metrics["link_up"] == 0, timeout=10)
        down_first = robot_host().metrics["link_down_s"]
        cli = subprocess.run(
            [STEREOGRID, "status"], env={**os.environ, **env}, capture_output=True, text=True,
            timeout=30,
        )  # fmt: skip
        host_lines = [ln for ln in cli.stdout.splitlines() if ln.startswith("host ")]
        time.sleep(max(0.0, DOWN_S - (time.monotonic() - t_down)))
        down_later = robot_host().metrics["link_down_s"]
        ref_at_restart = int(status(at_robot, REF, "grid").metrics["sensings"])
        assert robot.supervised() == robot_pids, "a robot service was restarted"
        base2 = Host(graph, "base", tmp_path / "base", env, tag="2")  # the same run dir
        t_back = time.monotonic()
        wait_until(lambda: (h := robot_host()) and h.metrics["link_up"] == 1, timeout=30)
        link_back_s = time.monotonic() - t_back
        at_base = client(f"tcp/127.0.0.1:{ports['base']}")
        grid = wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid")) and "restored_sensings" in s.metrics and s
            ),
            timeout=30,
            interval=0.1,
        )
        grid_back_s = time.monotonic() - t_back
        try:
            wait_until(
                lambda: (
                    (s := status(at_robot, REF, "grid"))
                    and s.metrics.get("sensings", 0) >= DOWN_FRAMES
                ),
                timeout=60,
                interval=0.2,
            )
        except TimeoutError:
            raise AssertionError(
                "the reference grid did not fold every frame: "
                + "; ".join(
                    f"{svc}: {_brief(status(at_robot, robot_name, svc))}"
                    for robot_name, svc in ((ROBOT, "camera"), (ROBOT, "stereo"), (REF, "grid"))
                )
            ) from None
        wait_until(
            lambda: (
                (s := status(at_base, ROBOT, "grid"))
                and s.metrics.get("sensings", 0) >= DOWN_FRAMES
            ),
            timeout=30,
            interval=0.1,
        )
        caught_up_s = time.monotonic() - t_back
        time.sleep(1.0)  # a pair folded twice would show now
        grid = status(at_base, ROBOT, "grid")
        host = robot_host()
        a, b = _snapshot(at_base, ROBOT), _snapshot(at_robot, REF)
        agree = _agree(a, b)
        robot_after = robot.supervised()
    finally:
        for s in (at_robot, at_base):
            if s is not None:
                s.close()
        if robot is not None:
            robot.stop()
        if base2 is not None:
            base2.stop()
        base.stop()

    restored = int(grid.metrics["restored_sensings"])
    print(
        f"\nbase down {DOWN_S:.0f} s (its services gone {orphans_gone_s:.1f} s after its runner); "
        f"robot link down {down_first:.1f} s then {down_later:.1f} s, "
        f"{host.metrics['link_down_s']:.1f} s in all; `stereogrid status`: {host_lines}; "
        f"{ref_at_restart - restored} pairs sensed while the base was away beyond its checkpoint "
        f"({restored} sensings); link back {link_back_s:.1f} s after the base's restart, its grid "
        f"{grid_back_s:.1f} s, caught up {caught_up_s:.1f} s; "
        f"{grid.metrics.get('evidence_already_in_checkpoint', 0):.0f} evidence messages already in "
        f"the checkpoint; sensings base {a.updates} reference {b.updates}; cells agree {agree:.5f}; "
        f"done {time.monotonic() - t0:.1f} s"
    )
    assert robot_after == robot_pids, "a robot service was restarted"
    assert host.metrics["restarts"] == 0
    assert orphans_gone_s < 5.0
    assert down_later > down_first and down_later >= DOWN_S - 3.0
    assert host.metrics["link_changes"] >= 3 and host.metrics["link_up"] == 1
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert any(ln.split()[1:3] == ["robot", "link"] and "DOWN" in ln for ln in host_lines), (
        cli.stdout
    )
    assert ref_at_restart - restored >= 2 * (DOWN_S - 4.0), "little was sensed while it was away"
    assert link_back_s < 10.0 and caught_up_s < 30.0
    assert a.updates == b.updates == DOWN_FRAMES
    assert grid.metrics.get("pairs_incomplete", 0) == 0 and grid.dropped == 0
    assert agree >= 0.99, f"the maps agree on {agree:.5f} of the cells"
    _stopped_cleanly(robot, base2)
