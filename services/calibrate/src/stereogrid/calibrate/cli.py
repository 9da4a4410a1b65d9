"""The calibrate service's commands: `stereogrid calibrate {flatfish,target,import,rectify,node}`,
`stereogrid eval calibrate`, `stereogrid bench calibrate`."""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import time
from pathlib import Path


def _read_grey(path: str):
    from stereogrid.calibrate.errors import CalibrationError
    from stereogrid.camera.datasets import read_grey
    from stereogrid.camera.rig import SourceError

    try:
        return read_grey(Path(path))
    except SourceError as exc:
        raise CalibrationError(str(exc)) from None


def _finish(cal, args, extra: dict | None = None) -> int:
    from stereogrid.calibrate.calibration import save
    from stereogrid.runtime.cli_common import print_json

    if args.out:
        save(cal, args.out)
    result = {
        "method": cal.method,
        "calibration_id": cal.rig.calibration_id,
        "rectified_hfov_deg": cal.rig.hfov_deg,
        "baseline_m": cal.rig.baseline_m,
        "out": args.out or "",
        **{k: v for k, v in cal.quality.items()},
        **(extra or {}),
    }
    if args.json:
        print_json(result)
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


def _fail(exc: Exception) -> int:
    print(f"calibrate: {exc}", file=sys.stderr)
    return 2


# ----------------------------------------------------------------------- stereogrid calibrate flatfish


def _cmd_flatfish(args: argparse.Namespace) -> int:
    from stereogrid.calibrate import flatfish, trace
    from stereogrid.calibrate.config import CalibrateConfig
    from stereogrid.calibrate.errors import CalibrationError
    from stereogrid.calibrate.maps import rectification_maps

    try:
        images = [_read_grey(p) for p in args.images]
        aims = args.aim or [[0.0, 0.0]] * len(images)
        if len(aims) != len(images):
            raise CalibrationError(
                f"{len(images)} images need {len(images)} --aim X Y, got {len(aims)}"
            )
        hfov = CalibrateConfig.default_hfov_deg if args.hfov is None else args.hfov
        common = dict(distance_m=args.distance, spacing_m=args.spacing, hfov_deg=hfov)
        if len(images) == 1:
            ff = flatfish.calibrate_camera(images[0], aim=tuple(aims[0]), **common)
            cal = flatfish.camera_calibration(ff, args.rig_id)
            cams = {"left": ff}
        elif len(images) == 2:
            cal, L, R = flatfish.calibrate_rig(
                images[0],
                images[1],
                aim_left=tuple(aims[0]),
                aim_right=tuple(aims[1]),
                rig_id=args.rig_id,
                **common,
            )
            cams = {"left": L, "right": R}
        else:
            raise CalibrationError(
                f"flatfish takes one image per camera (1 or 2), got {len(images)}"
            )
    except CalibrationError as exc:
        return _fail(exc)
    written = []
    if args.trace or args.rerun:
        from stereogrid.runtime import recording

        rec = None
        if args.rerun:
            rec = recording.open_recording(recording.RecordingConfig("file", args.rerun))
        maps = rectification_maps(cal)
        rl, rr = maps.remap(images[0], images[-1])
        for which, ff in cams.items():
            figs = trace.figures(
                ff, images[0 if which == "left" else 1], rl if which == "left" else rr
            )
            if args.trace:
                written += [str(p) for p in trace.write_pngs(figs, args.trace, prefix=f"{which}_")]
            trace.log_rerun(rec, figs, ff, which)
        if rec is not None:
            rec.flush()
            rec.disconnect()
    return _finish(cal, args, {"trace_pngs": len(written)})


# ----------------------------------------------------------------------- standard targets


def _cmd_target(args: argparse.Namespace) -> int:
    from stereogrid.calibrate import standard
    from stereogrid.calibrate.config import CalibrateConfig
    from stereogrid.calibrate.errors import CalibrationError

    try:
        lefts = sorted(glob.glob(args.left))
        rights = sorted(glob.glob(args.right))
        if not lefts:
            raise CalibrationError(f"no images match {args.left}")
        d = CalibrateConfig
        target = standard.Target(
            args.kind,
            d.target_cols if args.cols is None else args.cols,
            d.target_rows if args.rows is None else args.rows,
            d.target_spacing if args.spacing is None else args.spacing,
        )
        cal = standard.calibrate_stereo_views(
            [_read_grey(p) for p in lefts],
            [_read_grey(p) for p in rights],
            target,
            d.camera_model if args.model is None else args.model,
            hfov_deg=args.hfov,
            rig_id=args.rig_id,
        )
    except CalibrationError as exc:
        return _fail(exc)
    return _finish(cal, args)


def _cmd_import(args: argparse.Namespace) -> int:
    from stereogrid.calibrate import imports
    from stereogrid.calibrate.errors import CalibrationError

    try:
        if args.format == "kitti":
            w, h = args.size
            cal = imports.import_kitti(args.files[0], w, h, args.rig_id)
        elif args.format == "asl":
            if len(args.files) != 2:
                raise CalibrationError("asl import takes two sensor yamls (left, right)")
            cal = imports.import_asl(
                args.files[0], args.files[1], hfov_deg=args.hfov, rig_id=args.rig_id
            )
        else:
            import numpy as np

            from stereogrid.calibrate.calibration import Calibration
            from stereogrid.calibrate.flatfish import rectified_pinhole
            from stereogrid.geometry import rig_from_rectification

            model, rms, _ = imports.import_ocamcalib(args.files[0])
            rect = rectified_pinhole(model.width, model.height, args.hfov or 100.0)
            rig = rig_from_rectification(
                model,
                model,
                np.eye(3),
                np.eye(3),
                rect,
                0.0,
                rig_id=args.rig_id,
                method="ocamcalib_import",
            )
            cal = Calibration(
                rig,
                "ocamcalib_import",
                {"kannala_brandt_fit_rms_px": rms},
                {"single_camera": True, "source": args.files[0]},
            )
    except CalibrationError as exc:
        return _fail(exc)
    return _finish(cal, args)


def _cmd_rectify(args: argparse.Namespace) -> int:
    import cv2

    from stereogrid.calibrate.calibration import load
    from stereogrid.calibrate.errors import CalibrationError
    from stereogrid.calibrate.maps import rectification_maps, rectify

    try:
        cal = load(args.calibration)
        left, right = _read_grey(args.left), _read_grey(args.right or args.left)
        a, b = rectify(cal, left, right)
    except CalibrationError as exc:
        return _fail(exc)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "left_rectified.png"), a)
    cv2.imwrite(str(out / "right_rectified.png"), b)
    if args.maps:
        rectification_maps(cal, cache_dir=out)
    print(f"rectified pair written to {out}")
    return 0


def node_settings(args: argparse.Namespace, config=None):
    """The calibrate node's settings: the defaults, then config (a file or a table), then --set."""
    from stereogrid.calibrate.config import CalibrateConfig
    from stereogrid.runtime.config import resolve

    return resolve(CalibrateConfig(), config, args.set)


def _cmd_node(args: argparse.Namespace) -> int:
    from stereogrid.calibrate.node import CalibrateNode
    from stereogrid.runtime.cli_common import node_config

    return CalibrateNode(node_config(args), node_settings(args, args.config)).run()


# ----------------------------------------------------------------------- eval / bench


def _cmd_eval(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from stereogrid.calibrate import evaluate, imports, maps, standard
    from stereogrid.camera.sources import shared_data_dir
    from stereogrid.runtime.cli_common import print_json

    out: dict = {}
    sims = []
    for lens, rect in evaluate.SIM_LENSES:
        r, *_ = evaluate.sim_camera(lens, rect)
        sims.append(r)
        if not args.json:
            print(f"sim {lens:.0f}° → {rect:.0f}°: {r}")
    out["sim"] = {f"{r.lens_hfov_deg:.0f}": r.__dict__ for r in sims}
    out["sim_oa_err_px_max"] = max(r.oa_err_px for r in sims)
    out["sim_radial_rms_px_max"] = max(r.radial_rms_px for r in sims)
    out["sim_model_rms_px_max"] = max(r.model_rms_px for r in sims)
    out["sim_rect_rms_px_max"] = max(r.rect_rms_px for r in sims)
    out["sim_fov_err_deg_max"] = max(r.fov_err_deg for r in sims)
    out["sim_random_centre_rms_px"] = {
        f"{r.lens_hfov_deg:.0f}": r.random_centre_rms_px for r in sims
    }
    noise = {}
    for sigma in args.noise:
        r, *_ = evaluate.sim_camera(90.0, 90.0, noise_sigma=sigma, seed=7)
        noise[f"{sigma:g}"] = {
            "oa_err_px": r.oa_err_px,
            "radial_rms_px": r.radial_rms_px,
            "rect_rms_px": r.rect_rms_px,
        }
    out["sim_noise_sensitivity_90deg"] = noise
    # a harder set-up: non-square pixels, an off-centre axis, more roll, vignetting (not gated)
    import dataclasses

    from stereogrid.camera.targets import render_spot_target as _render
    from stereogrid.geometry import fisheye as _fisheye

    cam = _fisheye(640, 480, 90.0)
    cam = dataclasses.replace(cam, fy=cam.fx * 1.03, cx=cam.cx + 7.3, cy=cam.cy - 4.1)
    img, truth = _render(cam, 2.0, roll_rad=0.08, aim=(0.1, 0.4), vignetting=0.3, seed=2)
    from stereogrid.calibrate import flatfish as _ff

    t0 = time.perf_counter()
    ff = _ff.calibrate_camera(
        img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=90.0, aim=(0.1, 0.4)
    )
    hard = evaluate.score_camera(ff, img, truth, 90.0, 90.0, time.perf_counter() - t0)
    out["sim_hard_90deg"] = {
        **hard.__dict__,
        "aspect_err": abs(ff.fit.aspect - 1.03),
        "roll_err_rad": abs(ff.fit.roll_rad - 0.08),
    }
    # a pattern 1.5° off perpendicular in both axes (not gated): the polish fits the tilt
    img, truth = evaluate.render_tilted_spot_target(
        _fisheye(640, 480, 90.0), 2.0, tilt_deg=(1.5, -1.5), roll_rad=0.02, aim=(0.3, -0.2), seed=6
    )
    ff = _ff.calibrate_camera(
        img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=90.0, aim=(0.3, -0.2)
    )
    tilted = evaluate.score_camera(ff, img, truth, 90.0, 90.0, 0.0, truth_grid=True)
    out["sim_tilted_90deg"] = {
        **tilted.__dict__,
        "tilt_deg": [math.degrees(t) for t in ff.fit.tilt],
    }
    dy, db, _ = evaluate.sim_stereo()
    out["sim_stereo_dy_rms_px"] = dy
    out["sim_stereo_baseline_err_m"] = db

    data = shared_data_dir()
    # chessboard_stereo_opencv: our stereo calibration, rectified, matched corner rows
    cb = data / "chessboard_stereo_opencv" / "images"
    L = [cv2.imread(str(p), 0) for p in sorted(cb.glob("left*.jpg"))]
    R = [cv2.imread(str(p), 0) for p in sorted(cb.glob("right*.jpg"))]
    target = standard.Target("chessboard", 9, 6, 1.0)
    cal = standard.calibrate_stereo_views(L, R, target)
    m = maps.rectification_maps(cal)
    dys, found = [], 0
    for a, b in zip(L, R, strict=True):
        ra, rb = m.remap(a, b)
        qa, qb = standard.detect(ra, target), standard.detect(rb, target)
        if qa is not None and qb is not None:
            dys.append(qa[:, 1] - qb[:, 1])
            found += 1
    dy = np.concatenate(dys)
    out["chessboard_dy_rms_px"] = float(np.sqrt(np.mean(dy**2)))
    out["chessboard_pairs_rectified_found"] = found
    out["chessboard_stereo_rms_px"] = cal.quality["stereo_rms_px"]
    # euroc: rectified from its yaml
    eu = data / "euroc_v101_static"
    cal = imports.import_asl(eu / "cam0_sensor.yaml", eu / "cam1_sensor.yaml")
    m = maps.rectification_maps(cal)
    raw, rect = [], []
    for p in sorted((eu / "cam0").glob("*.png")):
        a, b = cv2.imread(str(p), 0), cv2.imread(str(eu / "cam1" / p.name), 0)
        raw.append(evaluate.matched_dy(a, b))
        ra, rb = m.remap(a, b)
        rect.append(evaluate.matched_dy(ra, rb, valid=(m.valid("left"), m.valid("right"))))
    out["euroc_dy_median_px"] = float(np.median(np.concatenate(rect)))
    out["euroc_raw_dy_median_px"] = float(np.median(np.concatenate(raw)))
    out["euroc_matches"] = int(sum(len(r) for r in rect))
    # mynteye: Kannala-Brandt, rectified keeping a wide view
    my = data / "fisheye_stereo_mynteye"
    cal = imports.import_asl(
        my / "left_sensor_fisheye.yaml",
        my / "right_sensor_fisheye.yaml",
        hfov_deg=args.mynteye_hfov,
    )
    m = maps.rectification_maps(cal)
    a, b = (
        cv2.imread(str(my / "left_fisheye_img_0.png"), 0),
        cv2.imread(str(my / "right_fisheye_img_0.png"), 0),
    )
    ra, rb = m.remap(a, b)
    d = evaluate.matched_dy(ra, rb, valid=(m.valid("left"), m.valid("right")))
    out["mynteye_hfov_deg"] = maps.kept_hfov_deg(cal, m)
    out["mynteye_dy_median_px"] = float(np.median(d))
    out["mynteye_raw_dy_median_px"] = float(np.median(evaluate.matched_dy(a, b)))
    out["mynteye_matches"] = len(d)
    # ocamcalib: the Kannala-Brandt fit of the polynomial model
    _, rms, _ = imports.import_ocamcalib(data / "fisheye_ocamcalib" / "calib_results_fisheye.txt")
    out["ocamcalib_kb_fit_rms_px"] = rms
    gates = {
        "sim_oa_err_px_max": out["sim_oa_err_px_max"] <= 0.05,
        "sim_radial_rms_px_max": out["sim_radial_rms_px_max"] <= 0.1,
        "sim_rect_rms_px_max": out["sim_rect_rms_px_max"] <= 0.2,
        "sim_fov_err_deg_max": out["sim_fov_err_deg_max"] <= 0.2,
        "chessboard_dy_rms_px": out["chessboard_dy_rms_px"] <= 0.3,
        "euroc_dy_median_px": out["euroc_dy_median_px"] <= 0.5,
        "mynteye_hfov_deg": out["mynteye_hfov_deg"] >= 90,
        "mynteye_dy_median_px": out["mynteye_dy_median_px"] <= 0.5,
    }
    out["pass"] = all(gates.values())
    out["failed"] = [k for k, v in gates.items() if not v]
    print_json(out)
    return 0 if out["pass"] else 1


def _cmd_bench(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from stereogrid.calibrate import flatfish, maps
    from stereogrid.camera.targets import render_spot_target
    from stereogrid.geometry import fisheye
    from stereogrid.runtime.cli_common import print_json

    cam = fisheye(640, 480, 90.0)
    img, truth = render_spot_target(cam, 2.0, roll_rad=0.02)
    flatfish.calibrate_camera(
        img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=90.0
    )  # compile
    times, cpu = [], []
    for _ in range(args.repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        flatfish.calibrate_camera(img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=90.0)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    from stereogrid.calibrate import spots

    t0 = time.perf_counter()
    spots.spotness(img)
    op_s = time.perf_counter() - t0
    # remap of a 640×480 pair with the flatfish calibration's maps: fixed-point against float
    ff = flatfish.calibrate_camera(img, distance_m=2.0, spacing_m=truth.spacing_m, hfov_deg=90.0)
    cal = flatfish.camera_calibration(ff)
    a = b = img
    t0 = time.perf_counter()
    maps._CACHE.clear()
    m = maps.rectification_maps(cal)
    build_ms = (time.perf_counter() - t0) * 1e3
    fixed = [m.left_fixed, m.right_fixed]
    flt = [(m.left_x, m.left_y), (m.right_x, m.right_y)]

    def per_pair(mm, n=300):
        """Wall ms of each of n single remaps of the pair: on a shared machine the low
        percentiles are the runs that had a core to themselves."""
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            cv2.remap(a, mm[0][0], mm[0][1], cv2.INTER_LINEAR)
            cv2.remap(b, mm[1][0], mm[1][1], cv2.INTER_LINEAR)
            out.append((time.perf_counter() - t0) * 1e3)
        return np.array(out)

    fixed_t = per_pair(fixed)
    float_t = per_pair(flt)
    fixed_ms, float_ms = float(np.percentile(fixed_t, 10)), float(np.percentile(float_t, 10))
    t0 = time.perf_counter()
    maps.rectification_maps(cal)
    cached_ms = (time.perf_counter() - t0) * 1e3
    # peers measured in the same run: OpenCV's blob detector on the same target (finds blobs only,
    # no grid, no sub-pixel centres), and OpenCV's map building for the EuRoC radtan rig
    det = cv2.SimpleBlobDetector_create()
    t0 = time.perf_counter()
    blobs = det.detect(img)
    blob_s = time.perf_counter() - t0
    from stereogrid.calibrate import imports
    from stereogrid.camera.sources import shared_data_dir

    eu = shared_data_dir() / "euroc_v101_static"
    ecal = imports.import_asl(eu / "cam0_sensor.yaml", eu / "cam1_sensor.yaml")
    maps._CACHE.clear()
    t0 = time.perf_counter()
    maps.rectification_maps(ecal)
    ours_build_ms = (time.perf_counter() - t0) * 1e3
    L, R = ecal.rig.left_model, ecal.rig.right_model
    K1 = np.array([[L.fx, 0, L.cx], [0, L.fy, L.cy], [0, 0, 1.0]])
    K2 = np.array([[R.fx, 0, R.cx], [0, R.fy, R.cy], [0, 0, 1.0]])
    T_rl = np.linalg.inv(ecal.rig.T_left_right)
    d1 = np.array(L.params, dtype=np.float64).reshape(1, -1)
    d2 = np.array(R.params, dtype=np.float64).reshape(1, -1)
    t0 = time.perf_counter()
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        K1, d1, K2, d2, (L.width, L.height), T_rl[:3, :3], T_rl[:3, 3].reshape(3, 1)
    )
    cv2.initUndistortRectifyMap(K1, d1, R1, P1, (L.width, L.height), cv2.CV_32FC1)
    cv2.initUndistortRectifyMap(K2, d2, R2, P2, (L.width, L.height), cv2.CV_32FC1)
    cv_build_ms = (time.perf_counter() - t0) * 1e3
    result = {
        "flatfish_s": float(np.median(times)),
        "flatfish_s_min": float(np.min(times)),
        # CPU seconds of this process (all its threads): what a target costs on a shared machine
        "flatfish_cpu_s": float(np.median(cpu)),
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
        "spot_operator_s": op_s,
        # remap_ms: the default path (float maps); p10 of single-pair timings, medians beside
        "remap_ms": float_ms,
        "remap_ms_median": float(np.median(float_t)),
        "remap_fixed_point_ms": fixed_ms,
        "remap_fixed_point_ms_median": float(np.median(fixed_t)),
        "remap_fixed_point_speedup": float_ms / fixed_ms if fixed_ms > 0 else math.nan,
        "maps_build_ms": build_ms,
        "maps_cached_ms": cached_ms,
        "peer_blob_detector_s": blob_s,
        "peer_blob_detector_blobs": len(blobs),
        "spot_operator_vs_blob_detector": op_s / blob_s if blob_s > 0 else math.nan,
        "euroc_maps_build_ms": ours_build_ms,
        "peer_opencv_maps_build_ms": cv_build_ms,
        "maps_build_vs_opencv": ours_build_ms / cv_build_ms if cv_build_ms > 0 else math.nan,
        "cv2_threads": cv2.getNumThreads(),
    }
    if not args.json:
        print(json.dumps(result, indent=2))
    print_json(result)
    return 0


# ----------------------------------------------------------------------- registration


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import add_json_arg, add_node_args, number, whole

    cal = commands.add_parser(
        "calibrate", help="calibrate cameras: flatfish spot patterns, targets, imports"
    )
    sub = cal.add_subparsers(dest="calibrate_command", required=True, metavar="WHAT")

    p = sub.add_parser("flatfish", help="flatfish: one spot-pattern image per camera (1 or 2)")
    p.add_argument("images", nargs="+", help="spot image(s): left first for a stereo rig")
    p.add_argument("--distance", type=float, required=True, help="lens centre to pattern, metres")
    p.add_argument(
        "--spacing", type=float, required=True, help="the pattern's spot spacing, metres"
    )
    p.add_argument(
        "--hfov",
        type=float,
        help="rectified horizontal field of view, degrees (default: default_hfov_deg)",
    )
    p.add_argument(
        "--aim",
        type=float,
        nargs=2,
        action="append",
        metavar=("X", "Y"),
        help="aim point per image, spot spacings from the centre spot (one baseline apart)",
    )
    p.add_argument("--rig-id", default="rig")
    p.add_argument("--out", default="", help="write the calibration file here")
    p.add_argument(
        "--trace", default="", metavar="DIR", help="write the trace PNGs (figures A-E) here"
    )
    p.add_argument("--rerun", default="", metavar="FILE.rrd", help="log the trace to a rerun file")
    add_json_arg(p)
    p.set_defaults(func=_cmd_flatfish)

    p = sub.add_parser("target", help="chessboard or circle grid views of a stereo rig (OpenCV)")
    p.add_argument("--left", required=True, help="glob of left images")
    p.add_argument("--right", required=True, help="glob of right images (same order)")
    p.add_argument(
        "--kind",
        default="chessboard",
        choices=["chessboard", "circle_grid", "asymmetric_circle_grid"],
    )
    # unset: the calibrate node's defaults (stereogrid.calibrate.config.CalibrateConfig)
    p.add_argument("--cols", type=int)
    p.add_argument("--rows", type=int)
    p.add_argument("--spacing", type=float, help="square or circle spacing (baseline unit)")
    p.add_argument("--model", help="radtan or equidistant (fisheye)")
    p.add_argument(
        "--hfov", type=float, default=None, help="rectified field of view (default: automatic)"
    )
    p.add_argument("--rig-id", default="rig")
    p.add_argument("--out", default="")
    add_json_arg(p)
    p.set_defaults(func=_cmd_target)

    p = sub.add_parser(
        "import", help="a calibration made elsewhere: kitti, asl (EuRoC/Kimera yaml), ocamcalib"
    )
    p.add_argument("format", choices=["kitti", "asl", "ocamcalib"])
    p.add_argument("files", nargs="+")
    p.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(1226, 370),
        metavar=("W", "H"),
        help="kitti image size",
    )
    p.add_argument("--hfov", type=float, default=None)
    p.add_argument("--rig-id", default="rig")
    p.add_argument("--out", default="")
    add_json_arg(p)
    p.set_defaults(func=_cmd_import)

    p = sub.add_parser("rectify", help="rectify a raw pair with a calibration file")
    p.add_argument("calibration")
    p.add_argument("left")
    p.add_argument("right", nargs="?")
    p.add_argument("--out", default="out/rectified")
    p.add_argument("--maps", action="store_true", help="also write the lookup tables (.npz)")
    p.set_defaults(func=_cmd_rectify)

    p = sub.add_parser("node", help="run the calibrate node (procedure + latched calibration)")
    add_node_args(p)
    p.set_defaults(func=_cmd_node, settings=node_settings)

    p = evals.add_parser("calibrate", help="flatfish on synthetic lenses; rectified real pairs")
    p.add_argument(
        "--noise",
        type=number(0),
        nargs="*",
        default=[0.0, 2.0, 4.0, 8.0],
        help="noise sigmas (grey levels)",
    )
    p.add_argument("--mynteye-hfov", type=float, default=100.0)
    add_json_arg(p)
    p.set_defaults(func=_cmd_eval)

    p = bench.add_parser("calibrate", help="flatfish per 640×480 target; remap per 640×480 pair")
    p.add_argument("--repeat", type=whole(1), default=3)
    add_json_arg(p)
    p.set_defaults(func=_cmd_bench)
