"""`stereogrid ab` with a localize swap on a recorded office run (3 frames, the camera's truth
poses on camera/truth_pose): stereo, grid and localize run as processes per variant, localize
against the grid's live snapshots, ours against small_gicp; the rest of the graph the same in
both. Checks that every pair was localized in lock-step, that the pose errors against the
recorded truth are in the report (per frame, p50 / max, beside the odometry's), that both
variants mapped the same grid (the grid at the odometry), that the determinism check compares
the poses, and that a log without truth poses is refused. (The second run of variant a is
skipped to keep the test short; test_ab.py runs it.)"""

from __future__ import annotations

import json

import pytest

from stereogrid.pipeline import ab
from stereogrid.pipeline.ab import parse_swaps
from stereogrid.pipeline.ab.replay import FrameRecord, VariantRun
from stereogrid.pipeline.ab.report import determinism
from stereogrid.runtime.mcap_log import BusLogWriter, read_bus_log
from stereogrid.runtime.recording import rrd_contents, verify_rrd
from tests.ab.conftest import run_ab

FRAMES = 3


@pytest.fixture(scope="module")
def localize_run(tmp_path_factory, office_log):
    tmp = tmp_path_factory.mktemp("ab_localize")
    log = office_log
    out = tmp / "report"
    stdout = run_ab(log, out, ["localize=ours", "localize=gicp"], "--no-determinism", timeout=300)
    return log, out, stdout


def test_every_pair_is_localized_in_lock_step(localize_run):
    _, out, _ = localize_run
    figures = json.loads((out / "report.json").read_text())
    assert figures["stages"] == ["stereo", "grid", "localize"]
    assert figures["grid_poses"] == "odometry"
    for label, v in figures["variants"].items():
        assert v["lockstep"]["ok"] and v["lockstep"]["dropped"] == 0, (label, v["lockstep"])
        assert v["messages"]["poses"] == FRAMES
        loc = v["services"]["localize"]
        assert loc["processed"] == FRAMES and loc["rejected"] == 0, loc
        lat = v["latency_ms"]["localize"]
        assert lat["n"] == FRAMES and 0 < lat["p50"] <= lat["p99"]
    assert figures["variants"]["a"]["impls"]["localize"] == "ours"
    assert figures["variants"]["b"]["services"]["localize"]["command"].startswith(
        "stereogrid localize-gicp"
    )


def test_pose_errors_against_the_recorded_truth(localize_run):
    _, out, stdout = localize_run
    figures = json.loads((out / "report.json").read_text())
    for label, v in figures["variants"].items():
        pe = v["pose_error"]
        assert pe["truth"] == "camera/truth_pose" and pe["scored"] == FRAMES, (label, pe)
        per = [f["pose_t_cm"] for f in v["per_frame"]]
        assert all(x is not None and x >= 0 for x in per)
        assert pe["t_cm_max"] == pytest.approx(max(per)) and pe["t_cm_p50"] <= pe["t_cm_max"]
        # a registration in the office: within a few cells of the truth (a unit or frame
        # mistake would put it metres off), and not the odometry copied through
        assert pe["t_cm_max"] < 50 and pe["rot_deg_max"] < 10, pe
        assert any(abs(r["t_cm"] - r["odometry_t_cm"]) > 0.01 for r in pe["per_frame"])
        # the sim's placement error: the odometry is off the truth, by at most 1 cm
        assert 0 < pe["odometry_t_cm_max"] <= 1.0 + 1e-6
    a, b = figures["variants"]["a"], figures["variants"]["b"]
    # the grid at the odometry, fed the same evidence: one map for both variants
    assert a["f1"] == pytest.approx(b["f1"]) and 0.2 < a["f1"] <= 1
    d = figures["diff"]["b"]
    assert d["occupied_in_a_free_in_b"] == 0 == d["free_in_a_occupied_in_b"]
    md = (out / "report.md").read_text()
    assert "## Pose error against the recorded truth" in md
    assert "| a | stereo=ours, grid=ours, localize=ours | 3 of 3 |" in md
    assert "quality_pose_error.png" in figures["files"]
    assert figures["determinism"] is None and figures["deterministic"] is False
    rrd = out / "ab.rrd"
    assert verify_rrd(rrd).returncode == 0
    _, paths = rrd_contents(rrd)
    for label in ("a", "b"):
        assert f"/{label}/world/localize/path" in paths and f"/{label}/stats/pose_error_cm" in paths
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["variants"]["b"]["pose_t_cm_max"] == pytest.approx(b["pose_error"]["t_cm_max"])


def test_the_determinism_check_compares_the_poses():
    [va, _] = parse_swaps(["localize=ours", "localize=gicp"])

    def run(digest: str) -> VariantRun:
        r = VariantRun(va, ("stereo", "grid", "localize"), "x", snapshot_digest="s")
        r.frames = [FrameRecord(0, 1, 0.0, 0.1, 0.2, 2, "e0", "u0", pose_s=0.3, pose_digest="p0"),
                    FrameRecord(1, 2, 0.4, 0.5, 0.6, 2, "e1", "u1", pose_s=0.7,
                                pose_digest=digest)]  # fmt: skip
        return r

    assert determinism(run("p1"), run("p1"))["deterministic"] is True
    det = determinism(run("p1"), run("p1x"))
    assert det["deterministic"] is False and det["mismatch"] == "frame 1: the PoseEstimate differs"


def test_a_log_without_truth_poses_is_refused(localize_run, tmp_path):
    log, _, _ = localize_run
    run = ab.read_run(log)
    assert len(run.truth_poses) == FRAMES
    stripped = tmp_path / "no_truth.mcap"
    with BusLogWriter(stripped) as w:
        for m in read_bus_log(log):
            if not m.key.endswith("camera/truth_pose"):
                w.write(m.key, m.schema, m.payload, m.log_time_ns, m.publish_time_ns)
    with pytest.raises(ab.ABError, match="no camera/truth_pose"):
        ab.run(stripped, ["localize=ours", "localize=gicp"], out=tmp_path / "r", progress=False)
