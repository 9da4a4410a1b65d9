"""`stereogrid eval planner` and `stereogrid bench planner` end to end (small runs), each printing
one JSON object as its last line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _run(*args, timeout=240):
    out = subprocess.run(
        [sys.executable, "-m", "stereogrid.cli.main", *args],
        capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(300)
def test_eval_planner_json():
    r = _run("eval", "planner", "--json", "--paths", "150", "--no-ray-map", "--random-plans", "1")
    assert r["paths"] == 150 and r["false_negatives"] == 0
    assert r["paths_above_threshold"] > 0 and r["false_positives"] >= 0
    assert r["under_table_ok"] is True
    assert r["tall_robot_ok"] is True
    assert r["footprint_2d_wrong"] is True
    assert r["plan_ms_median"] > 0 and r["plans_timed"] >= 2
    assert r["table_plans"]["tall_2d_scan_0p3m"]["collides_in_3d"] is True


@pytest.mark.timeout(300)
def test_bench_planner_json():
    r = _run("bench", "planner", "--json", "--paths", "12", "--repeats", "1")
    assert r["poses_per_path"] == pytest.approx(121.0)
    assert r["our_ms_per_path"] > 0 and r["fcl_ms_per_path"] > 0
    assert r["speedup"] == pytest.approx(r["fcl_ms_per_path"] / r["our_ms_per_path"], rel=1e-6)
    assert r["path_agreement"] >= 0.9
