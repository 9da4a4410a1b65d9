"""`stereogrid calibrate ...` end to end: files in, calibration file and trace PNGs out."""

from __future__ import annotations

import json

import cv2
import numpy as np

from stereogrid.calibrate import calibration
from stereogrid.cli.main import build_parser, main


def test_flatfish_command_writes_calibration_and_trace(tmp_path, pair90, capsys):
    img_l, img_r, tl, tr = pair90
    cv2.imwrite(str(tmp_path / "l.png"), img_l)
    cv2.imwrite(str(tmp_path / "r.png"), img_r)
    out = tmp_path / "rig.yaml"
    rc = main(
        [
            "calibrate",
            "flatfish",
            str(tmp_path / "l.png"),
            str(tmp_path / "r.png"),
            "--distance",
            "2.0",
            "--spacing",
            str(tl.spacing_m),
            "--hfov",
            "90",
            "--aim",
            str(tl.aim[0]),
            str(tl.aim[1]),
            "--aim",
            str(tr.aim[0]),
            str(tr.aim[1]),
            "--out",
            str(out),
            "--trace",
            str(tmp_path / "trace"),
            "--json",
        ]
    )
    assert rc == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["method"] == "flatfish" and abs(result["baseline_m"] - 0.12) < 1e-6
    assert result["left_scatter_rms_px"] < 0.1
    names = sorted(p.name for p in (tmp_path / "trace").glob("*.png"))
    assert (
        len(names) == 10
        and "left_b_spotness_grid.png" in names
        and "right_e_rectified_grid.png" in names
    )
    e = cv2.imread(str(tmp_path / "trace" / "left_e_rectified_grid.png"))
    assert e.shape == (480, 640, 3) and (e[..., 1] > e[..., 0] + 50).any()  # the green ideal grid
    cal = calibration.load(out)
    assert cal.rig.left_model.model == "flatfish"
    # the file rectifies a pair
    rc = main(
        [
            "calibrate",
            "rectify",
            str(out),
            str(tmp_path / "l.png"),
            str(tmp_path / "r.png"),
            "--out",
            str(tmp_path / "rect"),
            "--maps",
        ]
    )
    assert rc == 0
    assert (tmp_path / "rect" / "left_rectified.png").exists() and list(
        (tmp_path / "rect").glob("maps_*.npz")
    )


def test_flatfish_command_reports_errors(tmp_path, capsys):
    blank = np.full((480, 640), 200, np.uint8)
    cv2.imwrite(str(tmp_path / "b.png"), blank)
    cv2.imwrite(str(tmp_path / "s.png"), blank[:, :600])
    rc = main(
        [
            "calibrate",
            "flatfish",
            str(tmp_path / "b.png"),
            str(tmp_path / "s.png"),
            "--distance",
            "2",
            "--spacing",
            "0.1",
            "--aim",
            "0",
            "0",
            "--aim",
            "1",
            "0",
        ]
    )
    assert rc == 2
    assert "image 2 is 600 × 480, image 1 is 640 × 480" in capsys.readouterr().err


def test_import_command(tmp_path, data_dir, capsys):
    d = data_dir / "euroc_v101_static"
    out = tmp_path / "euroc.yaml"
    rc = main(
        [
            "calibrate",
            "import",
            "asl",
            str(d / "cam0_sensor.yaml"),
            str(d / "cam1_sensor.yaml"),
            "--out",
            str(out),
            "--json",
        ]
    )
    assert rc == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["method"] == "asl_radtan_import" and abs(result["baseline_m"] - 0.1101) < 1e-3
    assert calibration.load(out).rig.left_model.model == "radtan"


def test_eval_bench_and_node_commands_are_registered():
    p = build_parser()
    assert p.parse_args(["eval", "calibrate", "--json"]).func.__name__ == "_cmd_eval"
    assert p.parse_args(["bench", "calibrate", "--json"]).func.__name__ == "_cmd_bench"
    assert p.parse_args(["calibrate", "node"]).func.__name__ == "_cmd_node"


def test_flatfish_trace_goes_to_rerun(tmp_path, target90, capsys):
    from stereogrid.runtime import recording

    img, truth = target90
    cv2.imwrite(str(tmp_path / "t.png"), img)
    rrd = tmp_path / "trace.rrd"
    rc = main(
        [
            "calibrate",
            "flatfish",
            str(tmp_path / "t.png"),
            "--distance",
            "2.0",
            "--spacing",
            str(truth.spacing_m),
            "--aim",
            "0.3",
            "-0.2",
            "--rerun",
            str(rrd),
            "--json",
        ]
    )
    assert rc == 0
    capsys.readouterr()
    assert rrd.exists() and rrd.stat().st_size > 10_000
    _, entities = recording.rrd_contents(rrd)
    assert any("calibration/b_spotness_grid" in e for e in entities)
    assert any("scatter_optimum" in e for e in entities)


def test_target_and_other_import_commands(tmp_path, data_dir, capsys):
    cb = data_dir / "chessboard_stereo_opencv" / "images"
    rc = main(
        [
            "calibrate",
            "target",
            "--left",
            str(cb / "left0[1-6].jpg"),
            "--right",
            str(cb / "right0[1-6].jpg"),
            "--out",
            str(tmp_path / "cb.yaml"),
            "--json",
        ]
    )
    assert rc == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["method"] == "opencv_chessboard" and r["pairs"] == 6.0 and r["stereo_rms_px"] < 1.0
    rc = main(
        ["calibrate", "import", "kitti", str(data_dir / "kitti_odom_a" / "calib.txt"), "--json"]
    )
    assert rc == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(r["baseline_m"] - 0.5372) < 1e-3
    rc = main(
        [
            "calibrate",
            "import",
            "ocamcalib",
            str(data_dir / "fisheye_ocamcalib" / "calib_results_fisheye.txt"),
            "--hfov",
            "100",
            "--out",
            str(tmp_path / "oc.yaml"),
            "--json",
        ]
    )
    assert rc == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["kannala_brandt_fit_rms_px"] < 0.2 and abs(r["rectified_hfov_deg"] - 100) < 1e-9
    assert calibration.load(tmp_path / "oc.yaml").rig.left_model.model == "equidistant"
    rc = main(
        [
            "calibrate",
            "target",
            "--left",
            str(tmp_path / "none*.jpg"),
            "--right",
            str(tmp_path / "none*.jpg"),
        ]
    )
    assert rc == 2 and "no images match" in capsys.readouterr().err
