"""`stereogrid bench soak`: its figures from samples, and a short soak of the real deployment."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from stereogrid.cli import soak


def _series(mb: list[float], fds=24, threads=18, step_min=0.5):
    return [soak._Sample(i * step_min, int(m * 2**20), fds, threads) for i, m in enumerate(mb)]


def test_growth_is_measured_from_the_end_of_the_warm_up():
    # 100 MB of start-up (numba, caches) then flat: no growth; then a leak of 10 %
    flat = soak._growth(_series([100, 200, 300, 300, 301, 300]), after=1.0)
    assert flat["rss_mb_at_warm"] == pytest.approx(300)
    assert flat["rss_growth"] == pytest.approx(1 / 300, abs=1e-9)
    leak = soak._growth(_series([300, 300, 310, 320, 330]), after=1.0)
    assert leak["rss_growth"] == pytest.approx(330 / 310 - 1)
    assert soak._growth(_series([300]), after=5.0) == {}


def test_the_report_names_the_worst_process_and_whether_it_kept_up(tmp_path):
    watch = soak._Watch()
    watch.frames_folded = 100
    samples = {
        "base/grid": _series([100, 300, 300, 300]),
        "robot/stereo": _series([100, 300, 330, 360], fds=30),
    }
    samples["robot/stereo"][-1].fds = 40  # a descriptor leak
    rows = [
        {"t_end_min": 1.0, "latency_p50_ms": 100.0, "rss_mb_total": 600.0, "log_mb": 50.0},
        {"t_end_min": 2.0, "latency_p50_ms": 120.0, "rss_mb_total": 660.0, "log_mb": 80.0},
    ]

    class Run:
        link_kind, problems = "loopback", []

    r = soak._report(tmp_path, Run, samples, rows, watch, 0.5, 2.0, 2.0, [])
    assert json.loads((tmp_path / "soak.json").read_text())["rss_growth_worst"] == "robot/stereo"
    assert r["rss_growth_max"] == pytest.approx(360 / 300 - 1)
    assert r["fds_flat"] is False and r["threads_flat"] is True
    assert r["log_mb_per_min"] == pytest.approx(30.0)
    # no camera status was heard: nothing published, 100 folded; nothing dropped: kept up
    assert r["sustained"] is True
    rows[-1]["latency_p50_ms"] = 900.0  # the latency climbs: the rate is not sustained
    r = soak._report(tmp_path, Run, samples, rows, watch, 0.5, 2.0, 2.0, [])
    assert r["sustained"] is False


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="minutes"):
        soak.soak(Path("/nonexistent"), minutes=0, rate_hz=2.0)
    with pytest.raises(ValueError, match="rate"):
        soak.soak(Path("/nonexistent"), minutes=1, rate_hz=0.0)


@pytest.mark.timeout(300)
def test_a_short_soak_of_the_deployment_samples_every_process(tmp_path):
    """Robot and base for 20 s at 2 Hz: ten processes sampled, frames folded, descriptors flat."""
    proc = subprocess.run(
        [str(Path(sys.executable).with_name("stereogrid")), "bench", "soak", "--minutes", "0.34",
         "--rate", "2", "--sample-s", "2", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=280, cwd=Path(__file__).parents[2],
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads((tmp_path / "soak.json").read_text())  # per_process in full
    # camera, calibrate, stereo + grid, localize, planner, navigator, recorder + the two runners
    assert r["processes"] == 10, r["per_process"]
    assert r["published"] > 10 and r["folded"] > 10, r
    assert r["dropped"] == 0 and r["restarts"] == 0, r
    assert r["fds_flat"] and r["threads_flat"], r["per_process"]
    assert r["per_minute"] and all("latency_p50_ms" in row for row in r["per_minute"]), r
    assert 0 < r["latency_p50_ms"] < 5000, r
    assert r["per_minute"][-1]["log_mb"] > 0, r
