"""Ground-truth loaders, the metrics, and the eval/bench commands' last-line JSON."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from stereogrid import simd
from stereogrid.cli.main import main
from stereogrid.stereo import evaluate as E
from stereogrid.stereo.cli import OFFICE_SUPERSAMPLE

MB = E.DATA_ROOT / "middlebury_2001_2003"


def test_data_is_where_the_readme_says():
    assert MB.exists(), f"Middlebury data missing at {MB}"


def test_gt_formats(tmp_path):
    d = np.array([[0.0, 12.5], [3.25, np.inf]], np.float32)
    # pfm, bottom row first, little-endian
    with (tmp_path / "d.pfm").open("wb") as f:
        f.write(b"Pf\n2 2\n-1.0\n")
        f.write(np.flipud(d).astype("<f4").tobytes())
    got = E.load_gt(tmp_path / "d.pfm", "pfm")
    np.testing.assert_array_equal(got[:, 0], [0.0, 3.25])
    assert got[0, 1] == 12.5 and np.isnan(got[1, 1])
    raw = np.array([[0, 256 * 10], [256 * 7 + 128, 1]], np.uint16)
    cv2.imwrite(str(tmp_path / "k.png"), raw)
    k = E.load_gt(tmp_path / "k.png", "kitti")
    assert np.isnan(k[0, 0]) and k[0, 1] == 10 and k[1, 0] == 7.5
    cv2.imwrite(str(tmp_path / "m.png"), np.array([[0, 64]], np.uint8))
    m = E.load_gt(tmp_path / "m.png", "png", 4.0)
    assert np.isnan(m[0, 0]) and m[0, 1] == 16.0
    with pytest.raises(FileNotFoundError):
        E.load_gt(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="format"):
        E.load_gt(tmp_path / "m.png", "tiff")


def test_right_view_truth_forward_warps_and_nearer_wins():
    gt = np.full((1, 10), np.nan, np.float32)
    gt[0, 5] = 2.0  # lands on right x = 3
    gt[0, 7] = 4.0  # also lands on right x = 3, nearer: wins
    gt[0, 9] = 1.0  # right x = 8
    r = E.right_view_truth(gt)
    assert r[0, 3] == 4.0 and r[0, 8] == 1.0
    assert np.isnan(r[0, [0, 1, 2, 4, 5, 6, 7, 9]]).all()


def test_reliability_and_ece():
    w = np.array([0.05, 0.05, 0.95, 0.95, 0.95, 0.95])
    c = np.array([False, False, True, True, True, False])
    rows = E.reliability(w, c)
    assert rows[0]["n"] == 2 and rows[9]["n"] == 4
    assert rows[9]["frac_correct"] == 0.75
    assert E.ece(rows) == pytest.approx((2 * 0.05 + 4 * 0.2) / 6)


def test_common_range_is_sgbm_shaped():
    lo, hi = E.common_range(4.3, 59.9)
    assert lo == 4 and (hi - lo + 1) % 16 == 0 and hi >= 60
    assert E.default_range(np.array([10.0, 20.0, np.nan])) == (9.5, 20.5)


def test_eval_stereo_on_a_given_pair(capsys):
    rc = main(
        [
            "eval",
            "stereo",
            "--json",
            "--left",
            str(MB / "tsukuba" / "im3.png"),
            "--right",
            str(MB / "tsukuba" / "im4.png"),
            "--gt",
            str(MB / "tsukuba" / "disp3.pgm"),
            "--gt-scale",
            "16",
            "--disp-range",
            "0",
            "20",
        ]
    )
    assert rc == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    out = json.loads(last)
    p = out["pairs"]["im3"]
    assert p["disp_range"] == [0, 31]
    assert p["features"] > 600 and p["scheme"] == "half"
    for key in ("top1_bad2", "sgbm_bad2_same_px", "truth_in_hyp", "ece"):
        assert 0.0 <= p[key] <= 1.0
    assert p["top1_bad2"] < 0.1 and p["truth_in_hyp"] > 0.9
    assert len(out["overall"]["reliability"]) == 10
    assert "office" not in out


def test_eval_stereo_human_output_has_the_reliability_table(capsys):
    rc = main(
        [
            "eval",
            "stereo",
            "--left",
            str(MB / "venus" / "im2.png"),
            "--right",
            str(MB / "venus" / "im6.png"),
            "--gt",
            str(MB / "venus" / "disp2.pgm"),
            "--gt-scale",
            "8",
            "--set",
            "correlator.max_hypotheses=2",
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "reliability (im2)" in text and "[0.9, 1.0)" in text
    assert json.loads(text.strip().splitlines()[-1])["pairs"]["im2"]["k"] == 2


def test_bench_stereo_json(capsys):
    rc = main(["bench", "stereo", "--json", "--repeat", "1"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (out["simd"], out["cpu"]) == (simd.path(), simd.cpu())  # the path that ran, where
    m = out["pairs"]["motorcycle"]
    assert m["size"] == [741, 500] and m["k"] == 4
    assert m["our_ms"] > 0 and m["sgbm_3way_ms"] > 0
    assert m["ratio"] == pytest.approx(m["our_ms"] / m["sgbm_3way_ms"])
    assert m["ratio_identity_rectifier"] == pytest.approx(
        m["our_ms_identity_rectifier"] / m["sgbm_3way_ms"]
    )
    assert m["features"] > 2500
    office = out["pairs"]["office"]
    assert office["carpet"] == "weak" and office["supersample"] == OFFICE_SUPERSAMPLE
    assert office["features"] > 2500, office  # the anti-aliased office's pair


def _bench_office(capsys, *args) -> dict:
    assert main(["bench", "stereo", "--json", "--repeat", "1", *args]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])["pairs"]["office"]


def test_bench_stereo_on_the_textured_office_keeps_more_features(capsys):
    """One ray a pixel: the textured carpet gives the office's floor features the selection keeps
    (2,467 on the bench pair against 712)."""
    counts = {}
    for carpet in ("weak", "textured"):
        office = _bench_office(capsys, "--carpet", carpet, "--supersample", "1")
        assert office["carpet"] == carpet and office["supersample"] == 1
        counts[carpet] = office["features"]
    assert counts["textured"] > 2 * counts["weak"], counts


def test_bench_stereo_anti_aliased_office_keeps_more_features(capsys):
    """Rays averaged over each pixel (as a camera integrates) instead of one through its centre:
    the weak carpet's fine texture no longer aliases differently in the two views."""
    point = _bench_office(capsys, "--supersample", "1")["features"]
    area = _bench_office(capsys)["features"]
    assert area > 3 * point, (point, area)


def test_eval_stereo_rejects_an_even_supersample(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "stereo", "--supersample", "2"])
    assert exc.value.code == 2
    assert "odd number of rays" in capsys.readouterr().err
