"""A recorded sim run for the A/B tests: the camera node (truth on its keys) and the recorder on a
real loopback bus, the office's first frames, written to MCAP; with stereo=True the stereo node
too (deploy/local.json5's settings), so the log holds each pair's evidence for a grid-only
replay."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from stereogrid.camera.config import CameraConfig
from stereogrid.camera.node import CameraNode
from stereogrid.recorder import RecorderNode
from stereogrid.recorder.config import RecorderConfig
from stereogrid.runtime import bus
from stereogrid.runtime import graph as graph_mod
from stereogrid.runtime.config import validated
from stereogrid.runtime.node import NodeConfig
from stereogrid.stereo.config import StereoNodeConfig
from stereogrid.stereo.node import StereoNode

REPO = Path(__file__).resolve().parents[2]

# the grid of deploy/local.json5 (the truth is made for it)
OFFICE_GRID = {"origin": (0.0, 0.0, 0.0), "cell": 0.046875, "dims": (128, 128, 43)}


def _thread(node) -> threading.Thread:
    t = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    t.start()
    return t


def _local_stereo_config() -> StereoNodeConfig:
    g = graph_mod.load(REPO / "deploy" / "local.json5")
    [stereo] = [s for s in g.services if s.id == "stereo"]
    return validated(StereoNodeConfig, dict(stereo.config), "deploy/local.json5 stereo")


def record_office(path: Path, frames: int, robot: str = "robot1", stereo: bool = False) -> Path:
    """frames office pairs (640 x 480) with their truth (and, with stereo, their evidence),
    recorded to path."""
    port = bus.free_port()
    router = bus.open_session(bus.loopback(port, listen=True))
    try:
        rec = RecorderNode(NodeConfig(robot=robot, bus=bus.loopback(port, listen=False)),
                           RecorderConfig(output=str(path), flush_period_s=0.2))  # fmt: skip
        rec_t = _thread(rec)
        node = None
        if stereo:
            node = StereoNode(NodeConfig(robot=robot, bus=bus.loopback(port, listen=False)),
                              _local_stereo_config())  # fmt: skip
            stereo_t = _thread(node)
            deadline = time.monotonic() + 120
            while node._frames is None and time.monotonic() < deadline:  # subscribed (warm)
                time.sleep(0.05)
        time.sleep(1.0)
        camera = CameraNode(
            NodeConfig(robot=robot, bus=bus.loopback(port, listen=False)),
            CameraConfig(source="sim:office", rate_hz=0, count=frames, wait_for_subscriber_s=10,
                         settle_s=0.5, truth_topics=True, truth_grid_cell_m=OFFICE_GRID["cell"],
                         truth_grid_origin=OFFICE_GRID["origin"],
                         truth_grid_dims=OFFICE_GRID["dims"]),
        )  # fmt: skip
        cam_t = _thread(camera)
        cam_t.join(180)
        if cam_t.is_alive():
            raise RuntimeError("the camera did not finish its frames")
        if node is not None:  # every pair's evidence out before the recorder stops
            deadline = time.monotonic() + 120
            while node.counters.processed < frames and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            node.request_stop()
            stereo_t.join(20)
        time.sleep(1.0)
        rec.request_stop()
        rec_t.join(20)
    finally:
        router.close()
    return path


@pytest.fixture(scope="session")
def office_log(tmp_path_factory) -> Path:
    """The office's first three pairs with their truth and evidence, recorded once for every A/B
    test (a stereo swap replays the frames, a grid swap the evidence)."""
    return record_office(tmp_path_factory.mktemp("office_log") / "office.mcap", 3, stereo=True)


STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def run_ab(log: Path, out: Path, swaps: list[str], *extra: str, timeout: float = 400) -> str:
    """`stereogrid ab LOG --swap ... --json --quiet` over deploy/local.json5 into out; its stdout
    (the command must succeed)."""
    args = [a for swap in swaps for a in ("--swap", swap)]
    result = subprocess.run(
        [STEREOGRID, "ab", str(log), *args, "--graph", str(REPO / "deploy" / "local.json5"),
         "--out", str(out), "--json", "--quiet", *extra],
        capture_output=True, text=True, timeout=timeout, cwd=REPO,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result.stdout
