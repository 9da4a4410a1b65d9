"""`stereogrid demo` end to end: separate processes, one rerun recording, MCAP read back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from stereogrid.runtime import recording
from stereogrid.runtime.mcap_log import read_bus_log

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def test_demo_records_the_bus_and_one_rerun_recording(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [STEREOGRID, "demo", "--out", str(out), "--frames", "6"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "byte-identical: True" in result.stdout
    assert "not built yet" in result.stdout  # the demo says what it is
    frames = [m for m in read_bus_log(out / "bus.mcap") if m.key == "sg/@v1/robot1/demo/frames"]
    assert len(frames) == 6
    rrd = out / "demo.rrd"
    assert recording.verify_rrd(rrd).returncode == 0
    ids, paths = recording.rrd_contents(rrd)
    assert len(ids) == 1, f"every process should share one recording id, got {ids}"
    for expected in (
        "/world/rig",
        "/world/rig/left/image",
        "/world/rig/right/image",
        "/stats/demo/round_trip_ms",
        "/stats/recorder/received",
    ):
        assert expected in paths, f"{expected} missing from {sorted(paths)}"
