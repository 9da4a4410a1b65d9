"""The camera service's commands through the one `stereogrid` command."""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereogrid.camera import open_source
from stereogrid.cli.main import main
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.runtime import bus, keys
from stereogrid.v1 import stereo_frame_pb2

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def test_sim_command_writes_a_readable_folder_with_truth_grid(tmp_path, capsys):
    out = tmp_path / "office"
    rrd = tmp_path / "sim.rrd"
    rc = main(
        [
            "sim",
            "office",
            "--out",
            str(out),
            "--seed",
            "2",
            "--frames",
            "2",
            "--width",
            "64",
            "--height",
            "48",
            "--grid-cell",
            "0.25",
            "--rerun",
            f"file:{rrd}",
        ]
    )
    assert rc == 0
    captured = capsys.readouterr()
    assert "rendering sim:office" in captured.err and "2/2" in captured.err  # the progress bar
    result = _last_json(captured.out)
    assert result["frames"] == 2 and result["grid_dims"] == [24, 24, 8]
    assert result["grid_occupied"] > 0 and 0 < result["grid_free"] < 24 * 24 * 8
    src = open_source(f"folder:{out}")
    again = open_source("sim:office", seed=2, frames=2, width=64, height=48)
    assert len(src) == 2 and (src[1].left == again[1].left).all()
    grid = np.load(out / "truth_grid.npz")
    assert (
        grid["occupied"].shape == (24, 24, 8)
        and int(grid["occupied"].sum()) == result["grid_occupied"]
    )
    assert (out / "sim_config.json").exists() and json.loads((out / "sim_config.json").read_text())[
        "sim"
    ]["seed"] == 2
    assert rrd.exists() and rrd.stat().st_size > 0


def test_sim_command_writes_spot_targets_through_the_fisheye_lenses(tmp_path, capsys):
    out = tmp_path / "fish"
    argv = [
        "sim",
        "office_fisheye",
        "--out",
        str(out),
        "--frames",
        "1",
        "--width",
        "96",
        "--height",
        "72",
    ]
    assert main([*argv, "--quiet", "--target-distance", "0.6", "--target-spacings", "17"]) == 0
    truth = json.loads((out / "targets" / "truth.json").read_text())
    src = open_source(f"folder:{out}")
    assert truth["left"]["lens"]["model"] == "equidistant" == src.rig.left_model.model
    assert truth["left"]["lens"]["params"] == list(src.rig.left_model.params)
    assert truth["left"]["distance_m"] == 0.6 and truth["left"]["spacings"] == 17
    img = cv2.imread(str(out / "targets" / "left.png"), cv2.IMREAD_GRAYSCALE)
    u, v = truth["left"]["spot_px"][0]  # the centre spot is dark in the image
    assert img.shape == (72, 96) and img[round(v), round(u)] < 100
    assert _last_json(capsys.readouterr().out)["targets"].endswith("targets")


def test_bench_sim_json_last_line():
    p = subprocess.run(
        [STEREOGRID, "bench", "sim", "--json", "--width", "64", "--height", "48", "--repeat", "1"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    r = _last_json(p.stdout)
    assert (
        r["pair_render_s"] > 0
        and r["office_total_s"] > r["pair_render_s"]
        and r["office_frames"] == 20
    )
    assert r["peer"] == "opencv_sgbm_pair_s" and r["opencv_sgbm_pair_s"] > 0


def test_the_carpet_flags_reach_the_sim():
    from stereogrid.camera.cli import _sim_options
    from stereogrid.camera.worlds import CARPETS
    from stereogrid.cli.main import build_parser
    from stereogrid.runtime.cli_common import CARPETS as FLAG_CHOICES

    assert set(FLAG_CHOICES) == set(CARPETS)

    parser = build_parser()
    args = parser.parse_args(["sim", "office", "--carpet", "textured"])
    assert _sim_options(args)["carpet"] == "textured"
    assert "carpet" not in _sim_options(parser.parse_args(["sim", "office"]))
    assert parser.parse_args(["eval", "sim", "--carpet", "textured"]).carpet == "textured"
    assert parser.parse_args(["eval", "map", "--carpet", "textured"]).carpet == "textured"
    with pytest.raises(SystemExit):
        parser.parse_args(["sim", "office", "--carpet", "shag"])


def test_eval_sim_json_last_line():
    p = subprocess.run(
        [
            STEREOGRID,
            "eval",
            "sim",
            "--json",
            "--seed",
            "1",
            "--frames",
            "2",
            "--width",
            "320",
            "--height",
            "240",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    r = _last_json(p.stdout)
    assert r["frames"] == 2 and r["seed"] == 1
    assert 0 < r["sgbm_median_abs_err_px"] < 1.0
    assert 0.05 < r["textured_fraction"] < 0.9


def test_camera_command_runs_the_node(tmp_path):
    port = bus.free_port()
    proc = subprocess.Popen(
        [
            STEREOGRID,
            "camera",
            "--source",
            "sim:office",
            "--width",
            "32",
            "--loop",
            "--rate",
            "20",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--connect",
            "tcp/127.0.0.1:1",
            "--set",
            "wait_for_subscriber_s=60",
            "--resolved-config",
            str(tmp_path / "camera.json"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "camera.json").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # warm-up, then the node listens
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = bus.Subscriber(
                session,
                keys.topic("robot1", "camera", "frames"),
                stereo_frame_pb2.StereoFrame,
                queue_size=8,
            )
            got = []
            while len(got) < 3 and time.monotonic() < deadline:
                item = sub.get(timeout=0.5)
                if item is not None:
                    got.append(msg_to_stereo_frame(item.message))
            idx = [g["frame_index"] for g in got]
            assert len(idx) == 3 and all((b - a) % 20 == 1 for a, b in itertools.pairwise(idx))
            assert got[0]["left"].shape == (24, 32)
            sub.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0  # a clean stop
        resolved = json.loads((tmp_path / "camera.json").read_text())
        assert resolved["service"]["loop"] is True and resolved["service"]["source"] == "sim:office"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_camera_lockstep_flag_paces_by_this_robots_grid_updates(tmp_path):
    resolved = tmp_path / "camera.json"
    proc = subprocess.run(
        [
            STEREOGRID, "camera", "--source", "sim:office", "--width", "32", "--count", "1",
            "--lockstep", "--robot", "robot7", "--listen", f"tcp/127.0.0.1:{bus.free_port()}",
            "--connect", "tcp/127.0.0.1:1", "--set", "wait_for_subscriber_s=0",
            "--resolved-config", str(resolved),
        ],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    service = json.loads(resolved.read_text())["service"]
    assert service["pace_topic"] == keys.topic("robot7", "grid", "updates")
    assert service["rate_hz"] == 0
