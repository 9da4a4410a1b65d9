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
    r = _run(
        "eval",
        "planner",
        "--json",
        "--paths",
        "150",
        "--no-ray-map",
        "--random-plans",
        "1",
        "--sweep-paths",
        "60",
    )
    assert r["paths"] == 150 and r["false_negatives"] == 0
    assert r["false_negatives_all_settings"] == 0 and len(r["sweep"]) == 3
    assert all(v["paths"] == 60 for v in r["sweep"].values())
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


def test_colours_run_green_to_red():
    import numpy as np

    from stereogrid.planner.viz import colours

    c = colours(np.array([0.0, 0.25, 0.5, 0.9, np.nan]), 0.5)
    assert c.dtype == np.uint8 and c.shape == (5, 3)
    assert tuple(c[0][:2]) == (0, 255) and tuple(c[2][:2]) == (255, 0)
    assert np.all(np.diff(c[:3, 0].astype(int)) >= 0) and np.all(np.diff(c[:3, 1].astype(int)) <= 0)
    assert tuple(c[3]) == tuple(c[2]) == tuple(c[4])  # at or over the threshold, and unknown: red
