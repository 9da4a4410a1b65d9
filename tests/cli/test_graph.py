"""Deploy graphs: validation, and `stereogrid run` supervising real processes on a real bus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from stereogrid.runtime import bus, graph, keys
from stereogrid.v1 import status_pb2
from tests.conftest import REPO, wait_until

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def test_the_shipped_local_graph_validates():
    result = subprocess.run(
        [STEREOGRID, "validate", str(REPO / "deploy" / "local.json5")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout
    assert "every input has a producer" in result.stdout


def _shipped_with(tmp_path: Path, edit) -> Path:
    """deploy/local.json5 with edit(services) applied, written beside it in tmp_path."""
    from stereogrid.runtime.config import read_json5

    data = read_json5(REPO / "deploy" / "local.json5")
    edit({s["id"]: s for s in data["services"]})
    path = tmp_path / "graph.json5"
    path.write_text(json.dumps(data))
    return path


def _validate(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([STEREOGRID, "validate", str(path)], capture_output=True, text=True)


def test_validate_refuses_a_misspelt_setting_naming_the_key_and_the_nearest(tmp_path):
    def misspell(services):
        services["camera"]["config"]["rate_hzz"] = services["camera"]["config"].pop("rate_hz")

    result = _validate(_shipped_with(tmp_path, misspell))
    assert result.returncode == 1
    assert "service 'camera': config: unknown setting 'rate_hzz'" in result.stdout
    assert "did you mean 'rate_hz'?" in result.stdout


def test_validate_refuses_a_value_out_of_bounds_or_of_the_wrong_type(tmp_path):
    def bad_values(services):
        services["grid"]["config"]["thresholds"] = {"occupied": 0.2, "free": 0.3}
        services["stereo"]["config"]["queue_size"] = 0
        services["camera"]["config"]["seed"] = "zero"

    result = _validate(_shipped_with(tmp_path, bad_values))
    assert result.returncode == 1
    out = result.stdout
    assert "service 'grid'" in out and "need 0 < free < occupied < 1" in out
    assert "service 'stereo': config: queue_size is 0, out of bounds: it must be >= 1" in out
    assert "service 'camera': config: seed: expected an integer, got 'zero'" in out


def test_validate_refuses_a_command_that_does_not_exist(tmp_path):
    def bad_commands(services):
        services["grid"]["command"] = ["stereogrid", "gird"]
        services["recorder"]["command"] = ["no-such-program-here"]

    result = _validate(_shipped_with(tmp_path, bad_commands))
    assert result.returncode == 1
    assert (
        "service 'grid': command stereogrid gird does not exist (argument command: invalid choice: 'gird'"
        in result.stdout
    )
    assert (
        "service 'recorder': command no-such-program-here: 'no-such-program-here' is not found"
        in result.stdout
    )


def test_every_shipped_graph_resolves_its_services_settings():
    from stereogrid.cli.main import graph_problems

    for path in sorted((REPO / "deploy").glob("*.json5")):
        assert graph_problems(graph.load(path)) == [], path


def test_the_demo_runs_the_graph_file_as_it_is():
    """Every service's settings, resolved from deploy/local.json5 and from what the demo hands the
    supervisor, are equal but for what a demo run sets (the demo's RUN_SETTINGS); and the file's
    are the in-process pipeline's (`stereogrid map`, PipelineConfig)."""
    from stereogrid.camera import open_source
    from stereogrid.cli import demo
    from stereogrid.pipeline import PipelineConfig, bus_run
    from stereogrid.pipeline.grids import parse_grid
    from stereogrid.runtime.config import to_dict

    def resolved(g, skip=demo.RUN_SETTINGS) -> dict:
        out = {}
        for sid, settings in demo.graph_settings(g).items():
            d = to_dict(settings)
            out[sid] = {k: v for k, v in d.items() if k not in skip.get(sid, ())}
        return out

    for path in (demo.GRAPH, demo.FISHEYE_GRAPH):
        shipped = graph.load(REPO / path)
        configs = demo.run_configs(shipped, frames=7, rate_hz=0.0)
        ran = bus_run.local_graph("tcp/127.0.0.1:1", REPO / "out" / "t", configs, base=shipped)
        assert [s.command for s in ran.services] == [s.command for s in shipped.services]
        assert [s.inputs for s in ran.services] == [s.inputs for s in shipped.services]
        assert resolved(ran) == resolved(shipped), path
        run_settings = demo.graph_settings(ran)
        assert (run_settings["camera"].count, run_settings["camera"].rate_hz) == (7, 0.0)
        assert run_settings["recorder"].output == str(REPO / "out" / "t" / "bus.mcap")

    # the file's settings are the pipeline's (the demo's F1 is the in-process map's)
    shipped = graph.load(REPO / demo.GRAPH)
    cfg = PipelineConfig()
    office = open_source("sim:office", seed=0)
    spec = parse_grid(cfg.grid, office, cfg)
    configs = bus_run.node_configs(cfg, spec, office.rig, rate_hz=2.0)
    # what the demo logs to rerun and records as the run's truth (`stereogrid ab` scores it)
    configs["camera"].update(
        truth_grid_cell_m=spec.cell_size, truth_topics=True,
        truth_grid_origin=list(spec.origin), truth_grid_dims=list(spec.dims),
    )  # fmt: skip
    built = bus_run.local_graph("tcp/127.0.0.1:1", REPO / "out" / "local", configs)
    mapping = resolved(built, {"recorder": ("output",)})
    # the planner follows the map; the in-process pipeline has none
    assert set(resolved(shipped)) - set(mapping) == {"planner"}
    assert mapping == {k: v for k, v in resolved(shipped, {"recorder": ("output",)}).items()
                       if k in mapping}  # fmt: skip


def test_the_kitti_graph_runs_eval_heldouts_settings():
    """deploy/kitti.json5's stereo and grid settings are the in-process pipeline's for KITTI
    (`stereogrid eval heldout`: defaults_for, the automatic grid over the sequence's poses), so an
    A/B replay of its log scores the maps that eval heldout makes."""
    from stereogrid.camera import open_source
    from stereogrid.cli import demo
    from stereogrid.pipeline import bus_run
    from stereogrid.pipeline.config import defaults_for
    from stereogrid.pipeline.grids import parse_grid
    from stereogrid.runtime.config import to_dict

    shipped = graph.load(REPO / "deploy" / "kitti.json5")
    source = next(s for s in shipped.services if s.id == "camera").config["source"]
    assert source == "kitti:../shared/data/kitti_odom_a"
    cfg = defaults_for(source)
    kitti = open_source(source)
    spec = parse_grid(cfg.grid, kitti, cfg)
    configs = bus_run.node_configs(cfg, spec, kitti.rig, source=source)
    # the one setting the in-process pipeline has no use for: the node's vertical-alignment
    # correction, off (the file says why)
    configs["stereo"]["stereo"]["alignment"]["tolerance_px"] = 50.0
    built = bus_run.local_graph("tcp/127.0.0.1:1", REPO / "out" / "kitti", configs)
    want = {k: to_dict(v) for k, v in demo.graph_settings(built).items() if k in ("stereo", "grid")}
    have = {
        k: to_dict(v) for k, v in demo.graph_settings(shipped).items() if k in ("stereo", "grid")
    }
    assert have == want


def write_graph(tmp_path: Path, services: list[dict], router: str = "") -> Path:
    path = tmp_path / "graph.json5"
    path.write_text(
        json.dumps(
            {"name": "t", "robot": "robot1", "zenoh": {"router": router}, "services": services}
        )
    )
    return path


def test_validate_finds_missing_producers_and_type_mismatches(tmp_path):
    path = write_graph(
        tmp_path,
        [
            {"id": "camera", "command": "true", "outputs": {"frames": "StereoFrame"}},
            {
                "id": "stereo",
                "command": "true",
                "inputs": {"camera/frames": "StereoEvidence", "calib/current": "StereoCalibration"},
            },
            {"id": "grid", "command": "true", "inputs": {"stereo/evidence": "StereoEvidence"}},
        ],
    )
    problems = graph.validate(graph.load(path))
    assert any(
        "expects stereogrid.v1.StereoEvidence, but camera produces stereogrid.v1.StereoFrame" in p
        for p in problems
    )
    assert any("names service 'calib', which is not in the graph" in p for p in problems)
    assert any("stereo does not produce 'evidence'" in p for p in problems)
    result = subprocess.run([STEREOGRID, "validate", str(path)], capture_output=True, text=True)
    assert result.returncode == 1 and "problem:" in result.stdout


def test_load_rejects_unknown_types_and_bad_ids(tmp_path):
    with pytest.raises(graph.GraphError, match="unknown message type 'Fram'"):
        graph.load(
            write_graph(
                tmp_path, [{"id": "camera", "command": "true", "outputs": {"frames": "Fram"}}]
            )
        )
    with pytest.raises(graph.GraphError, match="snake_case"):
        graph.load(write_graph(tmp_path, [{"id": "Camera", "command": "true"}]))


def test_run_restarts_a_killed_child_and_shuts_down_cleanly(tmp_path):
    port = bus.free_port()
    run_dir = tmp_path / "run"
    path = write_graph(
        tmp_path,
        [
            {
                "id": "rec_a",
                "command": ["stereogrid", "record", str(tmp_path / "a.mcap")],
                "inputs": {"*/*": "*"},
            },
            {
                "id": "rec_b",
                "command": ["stereogrid", "record", str(tmp_path / "b.mcap")],
                "inputs": {"*/*": "*"},
            },
        ],
        router=f"tcp/127.0.0.1:{port}",
    )
    runner = subprocess.Popen(
        [STEREOGRID, "run", str(path), "--run-dir", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    client = bus.open_session(bus.loopback(port, listen=False))
    try:

        def alive():
            return bus.alive_keys(client, keys.liveliness_all("robot1"), timeout=0.3)

        both = {
            keys.liveliness("robot1", "recorder", "rec_a"),
            keys.liveliness("robot1", "recorder", "rec_b"),
        }
        wait_until(lambda: both <= set(alive()), timeout=30)
        pids = json.loads((run_dir / "pids.json").read_text())
        os.kill(pids["rec_a"]["pid"], signal.SIGKILL)

        def restarted():
            return json.loads((run_dir / "pids.json").read_text())["rec_a"]["restarts"] == 1

        wait_until(restarted, timeout=20)
        new_pid = json.loads((run_dir / "pids.json").read_text())["rec_a"]["pid"]
        assert new_pid != pids["rec_a"]["pid"]
        wait_until(lambda: both <= set(alive()), timeout=30)

        # `stereogrid status` lists both with their last NodeStatus.
        status = subprocess.run(
            [STEREOGRID, "status", "--connect", f"tcp/127.0.0.1:{port}", "--robot", "robot1"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert status.returncode == 0, status.stdout + status.stderr
        rows = [line for line in status.stdout.splitlines() if "rec_a" in line or "rec_b" in line]
        assert len(rows) == 2 and all(" running " in row for row in rows), status.stdout
        statuses = bus.fetch_all(
            client, keys.status_all("robot1"), status_pb2.NodeStatus, timeout=1
        )
        # the two services, and the host's own status (its link and its supervisor's restarts)
        assert sorted(s.node_id for _, s in statuses) == ["localhost", "rec_a", "rec_b"]
        host = next(s for _, s in statuses if s.service == "host")
        assert host.metrics["services"] == 2 and host.metrics["link_up"] == 0
    finally:
        runner.send_signal(signal.SIGINT)
        out, err = runner.communicate(timeout=30)
        client.close()
    assert runner.returncode == 0, err
    assert "rec_a exit 0" in out and "rec_b exit 0" in out
    assert "restarting" in err
    for pid in json.loads((run_dir / "pids.json").read_text()).values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid["pid"], 0)
    time.sleep(0.1)


def test_children_of_a_killed_supervisor_stop_cleanly_by_themselves(tmp_path):
    """SIGKILL leaves the supervisor no chance to stop its children: each notices its parent is
    gone (within a status period) and stops as on SIGTERM, so the recorder's MCAP is finished."""
    port = bus.free_port()
    run_dir = tmp_path / "run"
    mcap = tmp_path / "a.mcap"
    path = write_graph(
        tmp_path,
        [{"id": "rec_a", "command": ["stereogrid", "record", str(mcap)], "inputs": {"*/*": "*"}}],
        router=f"tcp/127.0.0.1:{port}",
    )
    runner = subprocess.Popen(
        [STEREOGRID, "run", str(path), "--run-dir", str(run_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    client = bus.open_session(bus.loopback(port, listen=False))
    try:
        rec = keys.liveliness("robot1", "recorder", "rec_a")
        wait_until(
            lambda: rec in bus.alive_keys(client, keys.liveliness_all("robot1"), timeout=0.3),
            timeout=30,
        )
        pid = json.loads((run_dir / "pids.json").read_text())["rec_a"]["pid"]
        runner.kill()
        runner.wait(timeout=10)

        def gone():
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
            # a zombie until init reaps it: gone all the same
            stat = Path(f"/proc/{pid}/stat")
            return stat.exists() and stat.read_text().split(") ")[1].startswith("Z")

        wait_until(gone, timeout=20)
    finally:
        if runner.poll() is None:
            runner.kill()
        client.close()
    assert mcap.read_bytes()[-8:] == b"\x89MCAP0\r\n", "the recorder did not finish its file"
