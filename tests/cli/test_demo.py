"""`stereogrid demo` end to end. The deployment: robot and base as two supervisors with their own
routers over mutual TLS, the loop closed, scored against the truth, one recording of both hosts.
The single-host graph (`--graph deploy/local.json5`): camera, stereo, grid and recorder as separate
processes on a real bus, the map scored against ground truth, the bus in MCAP, every stage in one
rerun recording."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from stereogrid.cli.demo import EXPECTED_PATHS
from stereogrid.grid import EvidenceGrid
from stereogrid.runtime import recording
from stereogrid.runtime.mcap_log import read_bus_log
from stereogrid.stereo.config import StereoNodeConfig

PARTS = StereoNodeConfig().evidence_parts  # evidence messages per pair

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def test_the_deployment_demo_runs_robot_and_base_over_tls_and_scores_the_loop(tmp_path):
    out = tmp_path / "demo"
    frames = 6
    result = subprocess.run(
        [STEREOGRID, "demo", "--out", str(out), "--frames", str(frames)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    text = result.stdout
    assert re.search(r"link\s+(network namespaces|loopback)", text), text
    f1 = float(re.search(r"F1 ([0-9.]+) in the loop", text).group(1))
    assert f1 > 0.2, text
    assert f"{frames} pairs" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sensings"] == frames
    # Six pairs drift the odometry only about a cell (20 drift it 8), as much as a registration's
    # own error: the loop must hold within 1.6 cells (a wrong registration is 3 or more).
    assert summary["localized_frames"] == frames
    assert summary["localize_max_err_cells"] <= 1.6, summary["localize_err_cells_per_frame"]
    assert summary["plans_meeting_obstacles"] == 0
    assert sorted(summary["hosts_seen_at_base"]) == ["base", "robot"]
    assert 0 < summary["link_bytes_per_pair"] < 2e6 and summary["link_bytes_per_pair_down"] > 0
    for host in ("robot", "base"):
        line = next(x for x in text.splitlines() if x.startswith(f"exit codes {host}"))
        codes = dict(re.findall(r"(\w+) (-?\d+)", line.split(None, 3)[3]))
        assert codes and all(v == "0" for v in codes.values()), line
    ids, paths = recording.rrd_contents(out / "demo.rrd")
    assert len(ids) == 1, f"both hosts' processes share one recording id, got {ids}"
    assert "/world/grid/occupied" in paths and "/world/rig/left/image" in paths


def test_demo_maps_the_office_over_the_bus_into_one_recording(tmp_path):
    out = tmp_path / "demo"
    frames = 3
    result = subprocess.run(
        [
            STEREOGRID,
            "demo",
            "--graph",
            "deploy/local.json5",
            "--out",
            str(out),
            "--frames",
            str(frames),
        ],
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    text = result.stdout
    assert f"{frames} published, {frames} folded into the grid" in text
    assert f"rerun {out / 'demo.rrd'}" in text  # it says how to open the recording
    f1 = float(re.search(r"map vs ground truth\s+F1 ([0-9.]+)", text).group(1))
    assert f1 > 0.2, text
    # the bus, recorded: every frame, every pair's evidence, the grid's snapshots
    keys = [m.key for m in read_bus_log(out / "bus.mcap")]
    assert keys.count("sg/@v1/robot1/camera/frames") == frames
    assert keys.count("sg/@v1/robot1/stereo/evidence") == frames * PARTS
    assert keys.count("sg/@v1/robot1/grid/snapshot") >= 1
    assert "sg/@v1/robot1/camera/calibration" in keys
    # the map the services built, saved and matching the printed counts
    grid = EvidenceGrid.load(out / "map.sggrid")
    counts = grid.counts(0.51, 0.3)
    assert f"occupied {counts['occupied']:,}," in text
    assert counts["occupied"] > 100
    # one recording, every stage of every service under the documented paths
    rrd = out / "demo.rrd"
    assert recording.verify_rrd(rrd).returncode == 0
    ids, paths = recording.rrd_contents(rrd)
    assert len(ids) == 1, f"every process should share one recording id, got {ids}"
    for expected in EXPECTED_PATHS:
        assert expected in paths, f"{expected} missing from {sorted(paths)}"
    for service in ("camera", "stereo", "grid", "recorder"):
        assert (out / "rerun" / f"{service}.rrd").exists(), service
    blueprints = subprocess.run(
        [recording.rerun_cli(), "rrd", "print", str(rrd)],
        capture_output=True,
        text=True,
    )
    assert "Blueprint" in blueprints.stdout, "the default blueprint travels with the recording"


def test_fisheye_demo_calibrates_on_the_bus_first(tmp_path):
    """The fisheye variant: the calibrate service calibrates the raw fisheye rig from the flatfish
    target first; stereo rectifies with that calibration and the frames are taken under it."""
    out = tmp_path / "fisheye"
    frames = 2
    result = subprocess.run(
        [STEREOGRID, "demo", "--fisheye", "--out", str(out), "--frames", str(frames)],
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert result.returncode == 0, result.stdout + result.stderr[-4000:]
    text = result.stdout
    m = re.search(
        r"calibration\s+flatfish .*rectified fx ([0-9.]+) px .*?\(truth ([0-9.]+)\)", text
    )
    assert m, text
    assert abs(float(m.group(1)) - float(m.group(2))) < 0.02 * float(m.group(2))
    assert f"{frames} published, {frames} folded into the grid" in text
    assert "calibrate 0" in text  # the calibrate service ran, and exited cleanly
    messages = list(read_bus_log(out / "bus.mcap"))
    keys = [msg.key for msg in messages]
    assert "sg/@v1/robot1/calibrate/calibration" in keys
    assert "sg/@v1/robot1/camera/calibration" not in keys  # the camera runs under calibrate's
    assert keys.count("sg/@v1/robot1/stereo/evidence") == frames * PARTS
    f1 = float(re.search(r"map vs ground truth\s+F1 ([0-9.]+)", text).group(1))
    assert f1 > 0.15, text


def test_a_short_demo_says_which_service_lost_the_pairs():
    from stereogrid.cli.demo import _losses
    from stereogrid.v1 import status_pb2

    statuses = {
        "camera": status_pb2.NodeStatus(service="camera"),
        "stereo": status_pb2.NodeStatus(service="stereo", dropped=1, last_error=""),
        "grid": status_pb2.NodeStatus(service="grid", rejected=2, last_error="bad part 5 of 4"),
    }
    told = _losses(statuses)
    assert "stereo dropped 1, rejected 0" in told
    assert "grid dropped 0, rejected 2; last error: bad part 5 of 4" in told
    assert "camera" not in told
    assert "no service counted" in _losses({"camera": statuses["camera"]})
