"""`stereogrid ab` on a recorded office run (3 frames, the camera's truth on its keys): stereo ours
against SGBM, each variant's services as processes under its own robot name, the frames replayed
in lock-step. Checks that no input was dropped, the report's files (JSON, markdown, PNG plots,
the grid diff, one rerun recording with /a and /b), the determinism check (the first variant run
twice gives identical outputs) and that the check can fail; bad swaps are refused with a sentence."""

from __future__ import annotations

import json
import subprocess

import cv2
import pytest

from stereogrid.pipeline.ab import parse_swaps
from stereogrid.pipeline.ab.log import ABError
from stereogrid.pipeline.ab.replay import FrameRecord, VariantRun
from stereogrid.pipeline.ab.report import determinism
from stereogrid.runtime.recording import rrd_contents, verify_rrd
from tests.ab.conftest import STEREOGRID, run_ab

FRAMES = 3


@pytest.fixture(scope="module")
def ab_run(tmp_path_factory, office_log):
    tmp = tmp_path_factory.mktemp("ab")
    log = office_log
    out = tmp / "report"
    stdout = run_ab(log, out, ["stereo=ours", "stereo=sgbm"], timeout=400)
    return log, out, stdout


def test_every_frame_is_delivered_in_lock_step(ab_run):
    _, out, _ = ab_run
    figures = json.loads((out / "report.json").read_text())
    assert figures["frames"] == FRAMES and figures["stages"] == ["stereo", "grid"]
    for label, v in figures["variants"].items():
        ls = v["lockstep"]
        assert ls == {"frames": FRAMES, "delivered": FRAMES, "dropped": 0, "rejected": 0,
                      "ok": True}, (label, ls)  # fmt: skip
        assert v["services"]["stereo"]["received"] == FRAMES
        assert v["services"]["stereo"]["processed"] == FRAMES
        assert v["messages"]["inputs_put"] == FRAMES and v["messages"]["grid_updates"] == FRAMES
        assert v["messages"]["evidence_parts"] >= FRAMES
        assert [f["index"] for f in v["per_frame"]] == list(range(FRAMES))
        for stage in ("stereo", "grid", "total"):
            lat = v["latency_ms"][stage]
            assert lat["n"] == FRAMES and 0 < lat["p50"] <= lat["p99"]
        assert v["cpu_s"]["stereo"] > 0 and v["cpu_s"]["grid"] > 0
        assert all(code == 0 for code in (s["exit_code"] for s in v["services"].values()))
    # each variant ran under its own robot name
    assert figures["variants"]["a"]["robot"] != figures["variants"]["b"]["robot"]
    assert figures["variants"]["b"]["services"]["stereo"]["command"].startswith(
        "stereogrid stereo-sgbm"
    )


def test_quality_against_the_recorded_truth_and_the_grid_diff(ab_run):
    _, out, stdout = ab_run
    figures = json.loads((out / "report.json").read_text())
    a, b = figures["variants"]["a"], figures["variants"]["b"]
    for v in (a, b):
        assert 0.2 < v["f1"] <= 1.0 and 0.9 < v["free_acc"] <= 1.0
        f1s = [f["f1"] for f in v["per_frame"]]
        assert f1s[-1] == v["f1"] and all(0 < x <= 1 for x in f1s)
    # eval map's ordering on the office: ours above SGBM
    assert a["f1"] > b["f1"]
    d = figures["diff"]["b"]
    assert (
        d["against"] == "a"
        and d["occupied_in_a_free_in_b"] > 0
        and d["free_in_a_occupied_in_b"] > 0
    )
    # the JSON line comes last and carries what a script needs
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["deterministic"] is True
    assert last["variants"]["a"]["f1"] == pytest.approx(a["f1"])
    assert last["variants"]["b"]["f1"] == pytest.approx(b["f1"])


def test_the_route_is_planned_again_on_each_final_map_and_checked_against_the_truth(ab_run):
    _, out, stdout = ab_run
    figures = json.loads((out / "report.json").read_text())
    last = json.loads(stdout.strip().splitlines()[-1])
    for label, v in figures["variants"].items():
        pl = v["plan"]
        assert pl["legs"] == FRAMES - 1 and pl["found"] == FRAMES - 1, pl  # a straight row
        assert pl["length_m"] >= pl["driven_m"] - 0.05 > 0.5
        assert pl["meeting_obstacles"] == 0 and 0 < pl["clearance_m"] <= 0.5
        assert last["variants"][label]["plan_length_m"] == pl["length_m"]
    assert "## The route planned again on each final map" in (out / "report.md").read_text()


def test_the_reports_files(ab_run):
    _, out, _ = ab_run
    figures = json.loads((out / "report.json").read_text())
    md = (out / "report.md").read_text()
    assert "| a | stereo=ours, grid=ours |" in md and "| b | stereo=sgbm, grid=ours |" in md
    assert "identical outputs" in md and "Where the maps disagree" in md
    pngs = [f for f in figures["files"] if f.endswith(".png")]
    assert {"latency_stereo.png", "latency_grid.png", "latency_total.png", "quality_f1.png",
            "diff_a_b.png"} <= set(pngs)  # fmt: skip
    for name in pngs:
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 100 and img.std() > 5, name
    rrd = out / "ab.rrd"
    assert verify_rrd(rrd).returncode == 0
    _, paths = rrd_contents(rrd)
    for label in ("a", "b"):
        assert f"/{label}/world/grid/occupied" in paths
        assert f"/{label}/stats/latency_ms/total" in paths


def test_the_same_variant_twice_gives_identical_outputs(ab_run):
    _, out, _ = ab_run
    det = json.loads((out / "report.json").read_text())["determinism"]
    assert det["deterministic"] is True and det["mismatch"] is None
    assert det["frames_compared"] == FRAMES and det["robots"] == ["ab_a", "ab_a_again"]


def test_the_determinism_check_finds_a_difference():
    [va, _] = parse_swaps(["stereo=ours", "stereo=sgbm"])

    def run(digest: str) -> VariantRun:
        r = VariantRun(va, ("stereo", "grid"), "x", snapshot_digest="s")
        r.frames = [FrameRecord(0, 1, 0.0, 0.1, 0.2, 2, "e0", "u0"),
                    FrameRecord(1, 2, 0.3, 0.4, 0.5, 2, digest, "u1")]  # fmt: skip
        return r

    assert determinism(run("e1"), run("e1"))["deterministic"] is True
    det = determinism(run("e1"), run("e1x"))
    assert det["deterministic"] is False and det["mismatch"].startswith("frame 1: the evidence")


def test_bad_swaps_are_refused_with_a_sentence(ab_run):
    log, _, _ = ab_run
    with pytest.raises(ABError, match=r"'psmnet' is unknown \(known: ours, sgbm\)"):
        parse_swaps(["stereo=ours", "stereo=psmnet"])
    with pytest.raises(ABError, match="at least two"):
        parse_swaps(["stereo=sgbm"])
    with pytest.raises(ABError, match="swaps stereo, grid or localize"):
        parse_swaps(["planner=ours", "stereo=sgbm"])
    result = subprocess.run([STEREOGRID, "ab", str(log), "--swap", "grid=voxblox", "--swap",
                             "grid=ours"], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert "known: ours, octomap" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run([STEREOGRID, "ab", str(log.with_name("none.mcap")), "--swap",
                             "grid=octomap", "--swap", "grid=ours"],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2 and "does not exist" in result.stderr
