"""`stereogrid ab` with a grid-only swap on a recorded office run whose log holds each pair's
stereo evidence (camera and stereo nodes recorded on a real loopback bus, 3 frames): only the
grid runs, ours against OctoMap, fed the recorded evidence parts in lock-step. Checks that every
part reached the grid and each pair gave one update, that the maps are scored against the
recorded truth with eval map's ordering (ours above OctoMap), that the grid diff counts the
cells where they disagree, and that our grid is deterministic on the same evidence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stereogrid.pipeline import ab
from tests.ab.conftest import run_ab

FRAMES = 3


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory, office_log):
    tmp = tmp_path_factory.mktemp("ab_grid")
    log = office_log
    out = tmp / "report"
    stdout = run_ab(log, out, ["grid=ours", "grid=octomap"], "--no-rerun", timeout=300)
    return log, out, stdout


def test_the_recorded_evidence_is_replayed_into_the_grid_alone(grid_run):
    log, out, _ = grid_run
    run = ab.read_run(log)
    assert len(run.evidence) == FRAMES and len(run.frames) == FRAMES
    parts = sum(len(p) for p in run.evidence.values())
    assert parts >= FRAMES
    figures = json.loads((out / "report.json").read_text())
    assert figures["stages"] == ["grid"] and figures["replayed_from_log"] == "stereo evidence"
    for label, v in figures["variants"].items():
        assert v["lockstep"] == {"frames": FRAMES, "delivered": FRAMES, "dropped": 0,
                                 "rejected": 0, "ok": True}, (label, v["lockstep"])  # fmt: skip
        assert v["messages"]["inputs_put"] == parts  # every recorded part, once
        assert v["messages"]["evidence_parts"] == parts and v["messages"]["grid_updates"] == FRAMES
        assert v["services"]["grid"]["processed"] >= FRAMES
        assert list(v["services"]) == ["grid"]  # no stereo ran
        assert v["latency_ms"]["grid"]["n"] == FRAMES
    assert figures["variants"]["b"]["services"]["grid"]["command"].startswith(
        "stereogrid grid-octomap"
    )
    assert figures["variants"]["b"]["classified_by"].startswith("the grid's own rule")


def test_ours_maps_the_same_evidence_better_than_octomap(grid_run):
    _, out, stdout = grid_run
    figures = json.loads((out / "report.json").read_text())
    a, b = figures["variants"]["a"], figures["variants"]["b"]
    for v in (a, b):
        assert 0.2 < v["f1"] <= 1 and 0.9 < v["free_acc"] <= 1
    assert a["f1"] > b["f1"], (a["f1"], b["f1"])  # eval map's ordering
    d = figures["diff"]["b"]
    assert d["occupied_in_a_free_in_b"] + d["free_in_a_occupied_in_b"] > 0
    assert d["occupied_in_both"] > 0
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["stages"] == ["grid"] and last["variants"]["b"]["f1"] == pytest.approx(b["f1"])


def test_our_grid_is_deterministic_on_the_same_evidence(grid_run):
    _, out, _ = grid_run
    det = json.loads((out / "report.json").read_text())["determinism"]
    assert det["deterministic"] is True and det["frames_compared"] == FRAMES, det


def test_the_heldout_scoring_of_a_log_against_a_map(grid_run):
    """ab --heldout's parts on the recorded office log: every 2nd frame held out, their SGBM
    points (eval heldout's functions) scored against the recorded truth grid as a map, and
    against the same map moved 4 cells (19 cm) along x, which they must agree with less."""
    from stereogrid.pipeline.ab import heldout

    log, _, _ = grid_run
    run = ab.read_run(log)
    kept, held = heldout.split(run, 0, 2)
    assert [s for s, _ in held] == [run.frames[0][0], run.frames[2][0]]
    assert [s for s, _ in kept] == [run.frames[1][0]]
    pts, info = heldout.points(run, held, {"stereo": {}, "grid": {"model": {"max_range_m": 8}}})
    assert info["frames"] == [0, 2] and len(pts) > 10_000
    truth = run.truth
    evidence = np.zeros(truth.occupied.shape, np.int16)
    evidence[truth.free & truth.visible] = -1000
    evidence[truth.occupied] = 1000
    good = heldout.score(pts, evidence, (10.0, -10.0), truth.spec)
    moved = heldout.score(pts, np.roll(evidence, 4, axis=0), (10.0, -10.0), truth.spec)
    assert good["points"] == moved["points"] > 10_000
    # measured: hit 0.72 / contradict 0.48 (SGBM on the weak carpet) against 0.52 / 0.65
    assert good["hit"] > moved["hit"] + 0.1 and good["contradict"] < moved["contradict"] - 0.1, (
        good, moved)  # fmt: skip
    with pytest.raises(ab.ABError, match="needs stereo in the replay"):
        ab.run(log, ["grid=ours", "grid=octomap"], out=log.parent / "h", heldout=5,
               progress=False)  # fmt: skip
