"""`stereogrid eval floor --json` end to end on a small cut of the floor: the long route's first
poses in coarse cells, and one seed of the two robots (coarse cells, small images, 1 m steps)."""

from __future__ import annotations

import json

import pytest

from stereogrid.cli.main import main


def test_eval_floor_small(capsys):
    code = main(
        ["eval", "floor", "--json", "--cell", "0.1", "--frames", "8", "--width", "128",
         "--seeds", "1", "--f1-seeds", "1", "--merge-width", "160", "--robot-step", "1.0",
         "--merge-cell", "0.08", "--f1-tiles", "4"]
    )  # fmt: skip
    assert code == 0
    out, err = capsys.readouterr()
    result = json.loads(out.strip().splitlines()[-1])
    assert "pairs" in err  # progress goes to stderr
    single = result["single"]
    assert single["pairs"] == 8 and single["cell_m"] == 0.1
    # the sparse grid holds a sliver of the 50 x 30 x 3 m box
    assert 0 < result["map_rss_mb"] < single["map_dense_mb"] / 2
    assert 0 < single["f1_tiles_scored"] <= 4
    assert 0.2 < result["f1"] <= 1.0
    run = result["runs"][0]
    assert result["seeds"] == 1 and run["pairs"][0] > 20 and run["pairs"][1] > 20
    # the merge lands near the truth even at 8 cm cells from 160 px images
    assert run["translation_error_m"] < 0.5 and run["rotation_error_deg"] < 2.0
    assert result["merge_success"] == float(run["success"])
    assert result["merge_residual_cells"] == pytest.approx(run["translation_error_cells"])
    # both robots' evidence beats either one's over what both saw
    assert result["merged_f1"] > result["best_single_f1"] > 0.2


def test_eval_floor_refuses_a_bad_value(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "floor", "--merge-cell", "-1"])
    assert exc.value.code == 2
    assert "--merge-cell: -1 is out of range" in capsys.readouterr().err
