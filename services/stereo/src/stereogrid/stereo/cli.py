"""stereogrid commands of the stereo service: `stereo` (the node), `eval stereo`, `bench stereo`."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import add_carpet_arg, add_json_arg, add_node_args, whole

    p = commands.add_parser("stereo", help="run the stereo node: frames + calibration -> evidence")
    add_node_args(p)
    p.add_argument("--camera", help="service publishing frames and calibration (camera_service)")
    p.set_defaults(func=_cmd_node, settings=node_settings)

    p = commands.add_parser(
        "stereo-sgbm", help="the stereo contract with OpenCV SGBM: frames + calibration -> evidence"
    )
    add_node_args(p)
    p.add_argument("--camera", help="service publishing frames and calibration (camera_service)")
    p.set_defaults(func=_cmd_sgbm_node, settings=sgbm_node_settings)

    p = evals.add_parser(
        "stereo", help="features, bad-2 against SGBM, truth among hypotheses, weight calibration"
    )
    add_json_arg(p)
    p.add_argument("--left", help="left image of a pair to evaluate (instead of the built-in set)")
    p.add_argument("--right", help="right image")
    p.add_argument("--gt", help="left-view ground-truth disparity")
    p.add_argument("--gt-format", choices=["png", "pfm", "kitti"], default="png")
    p.add_argument("--gt-scale", type=float, default=1.0, help="png: disparity = value / scale")
    p.add_argument("--disp-range", type=float, nargs=2, metavar=("MIN", "MAX"))
    p.add_argument("--no-office", action="store_true", help="skip the synthetic office")
    p.add_argument("--office-pairs", type=whole(1), default=20, help="office pairs to evaluate")
    add_carpet_arg(p)
    _add_supersample_arg(p)
    p.add_argument("--config", metavar="FILE", help="stereo config (json5) over the defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default="", help="write the resolved config and results here")
    p.set_defaults(func=_cmd_eval)

    p = bench.add_parser("stereo", help="our stage against OpenCV StereoSGBM (3-way, 2 threads)")
    add_json_arg(p)
    p.add_argument("--repeat", type=whole(1), default=15, help="timed runs per pair (median)")
    add_carpet_arg(p)
    _add_supersample_arg(p)
    p.add_argument("--config", metavar="FILE")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(func=_cmd_bench)


# The office eval's rendering: 5 x 5 rays a pixel, averaged, as a camera's pixel integrates the
# light over its area. One ray through each pixel centre aliases the carpet's and the cabinets'
# fine texture differently in the two views, and both matchers then fail on it (stereo README,
# "The office's rendering").
OFFICE_SUPERSAMPLE = 5


def _odd_rays(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1 or k % 2 == 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not an odd number of rays >= 1")
    return k


def _add_supersample_arg(p) -> None:
    p.add_argument(
        "--supersample",
        type=_odd_rays,
        default=OFFICE_SUPERSAMPLE,
        help=f"the sim office's rays per pixel, k x k (odd k; default {OFFICE_SUPERSAMPLE}; "
        "1: one ray through each pixel centre)",
    )


def _stereo_config(args):
    from stereogrid.runtime.config import resolve
    from stereogrid.stereo.config import StereoConfig

    return resolve(StereoConfig(), args.config, args.set)


# ---------------------------------------------------------------- the node


def node_settings(args: argparse.Namespace, config=None):
    """The stereo node's settings: the defaults, then config (a file or a table), then --set
    and --camera."""
    from stereogrid.runtime.config import resolve
    from stereogrid.stereo.config import StereoNodeConfig

    overrides = list(args.set)
    if args.camera is not None:
        overrides.append(f"camera_service={json.dumps(args.camera)}")
    return resolve(StereoNodeConfig(), config, overrides)


def _cmd_node(args: argparse.Namespace) -> int:
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.stereo.node import StereoNode

    return StereoNode(node_config(args), node_settings(args, args.config)).run()


def sgbm_node_settings(args: argparse.Namespace, config=None):
    """The SGBM stereo node's settings (the stereo node's, plus `sgbm`)."""
    from stereogrid.runtime.config import resolve
    from stereogrid.stereo.sgbm_node import SgbmNodeConfig

    overrides = list(args.set)
    if args.camera is not None:
        overrides.append(f"camera_service={json.dumps(args.camera)}")
    return resolve(SgbmNodeConfig(), config, overrides)


def _cmd_sgbm_node(args: argparse.Namespace) -> int:
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.stereo.sgbm_node import SgbmStereoNode

    return SgbmStereoNode(node_config(args), sgbm_node_settings(args, args.config)).run()


# ---------------------------------------------------------------- eval


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4f}"
    return str(v)


def _goals(f: dict, scale_features: bool = True) -> dict:
    feats = f["features_640x480_equiv"] if scale_features else f["features"]
    return {
        "features_ge_2500": bool(feats >= 2500),
        "top1_le_sgbm": bool(f["top1_bad2"] <= f["sgbm_bad2_same_px"]),
        "truth_in_hyp_ge_097": bool(f["truth_in_hyp"] >= 0.97),
        "ece_le_005": bool(f["ece"] <= 0.05),
    }


def _print_table(rows: list[dict], title: str, quiet: bool) -> None:
    if quiet:
        return
    print(f"  reliability ({title}): weight bin, hypotheses, mean weight, fraction within 1 px")
    for r in rows:
        print(
            f"    [{r['lo']:.1f}, {r['hi']:.1f})  n={r['n']:6d}  p={_fmt(r['mean_p']):>7}  "
            f"correct={_fmt(r['frac_correct']):>7}"
        )


def _cmd_eval(args: argparse.Namespace) -> int:
    from stereogrid.runtime.cli_common import print_json
    from stereogrid.runtime.config import to_dict, write_resolved
    from stereogrid.stereo import evaluate as E
    from stereogrid.stereo import warm_up

    cfg = _stereo_config(args)
    quiet = args.json
    if (args.left or args.right or args.gt) and not (args.left and args.right and args.gt):
        raise SystemExit("eval stereo: --left, --right and --gt go together: give all three")
    for given in (args.left, args.right, args.gt):
        if given and not Path(given).is_file():
            raise SystemExit(f"eval stereo: {given} does not exist; check the path")
    warm_up()  # our_ms per pair then times the work, not loading the compiled kernels
    pairs = []
    if args.left:
        gt = E.load_gt(args.gt, args.gt_format, args.gt_scale)
        pairs.append(
            E.Pair(Path(args.left).stem, E.read_image(args.left), E.read_image(args.right), gt)
        )
    else:
        pairs += E.middlebury_pairs()
        pairs.append(E.motorcycle_pair())
    d_range = tuple(args.disp_range) if args.disp_range else None
    out: dict = {"pairs": {}, "config": to_dict(cfg), "sgbm": to_dict(E.SgbmParams())}
    scored = []
    for pair in pairs:
        f, s, rows = E.evaluate_pair(pair, cfg, d_range)
        f["goals"] = _goals(f)
        out["pairs"][pair.name] = f
        scored.append(s)
        if not quiet:
            print(
                f"{pair.name:11s} {f['size'][0]}x{f['size'][1]} range {f['disp_range']} "
                f"scheme {f['scheme']}: features {f['features']} "
                f"({f['features_per_mp']:.0f}/MP, {f['features_640x480_equiv']:.0f} per 640x480) "
                f"top1_bad2 {f['top1_bad2']:.4f} sgbm_bad2_same_px {f['sgbm_bad2_same_px']:.4f} "
                f"truth_in_hyp {f['truth_in_hyp']:.4f} ece {f['ece']:.4f}"
            )
            _print_table(rows, pair.name, quiet)
    overall, rows = E.metrics(scored)
    total = sum(out["pairs"][p.name]["features"] for p in pairs)
    mp = sum(p.left.size for p in pairs) / 1e6
    overall.update(
        {
            "features": total,
            "features_per_mp": total / mp,
            "features_640x480_equiv": total / mp * 0.3072,
            "reliability": rows,
        }
    )
    overall["goals"] = _goals(overall)
    out["overall"] = overall
    if not quiet:
        print(
            f"overall: features {total} ({overall['features_640x480_equiv']:.0f} per 640x480) "
            f"top1_bad2 {overall['top1_bad2']:.4f} sgbm_bad2_same_px "
            f"{overall['sgbm_bad2_same_px']:.4f} truth_in_hyp {overall['truth_in_hyp']:.4f} "
            f"ece {overall['ece']:.4f}"
        )
        _print_table(rows, "overall", quiet)
    if not args.no_office and not args.left:
        out["office"] = _office_eval(cfg, args.office_pairs, quiet, args.carpet, args.supersample)
    if args.out:
        write_resolved(cfg, Path(args.out) / "stereo_config.json")
        (Path(args.out) / "eval_stereo.json").write_text(json.dumps(out, indent=2, default=float))
    print_json(out)
    return 0


def _office_source(carpet: str = "weak", supersample: int = OFFICE_SUPERSAMPLE):
    """The synthetic office from stereogrid.camera, or (None, reason)."""
    try:
        from stereogrid.camera import open_source
    except ImportError as exc:
        return None, f"stereogrid.camera is not available ({exc})"
    try:
        return open_source("sim:office", seed=0, carpet=carpet, supersample=supersample), ""
    except Exception as exc:  # any failure to open the sim: the office is then skipped, with why
        return None, f"sim:office did not open: {type(exc).__name__}: {exc}"


def _office_pairs(source, count: int):
    pairs = []
    it = iter(source)
    for _ in range(count):
        try:
            pairs.append(next(it))
        except StopIteration:
            break
    return pairs


def _office_eval(
    cfg, count: int, quiet: bool, carpet: str = "weak", supersample: int = OFFICE_SUPERSAMPLE
) -> dict:
    from stereogrid.stereo import evaluate as E

    source, why = _office_source(carpet, supersample)
    if source is None:
        if not quiet:
            print(f"office: skipped: {why}")
        return {"available": False, "reason": why}
    geom = source.rig
    frames = _office_pairs(source, count)
    scored, per = [], []
    floor = {"adjusted": 0, "ssd": 0}
    for fr in frames:
        pair = E.Pair(f"office_{len(per)}", fr.left, fr.right, np.asarray(fr.gt.disparity_left))
        f, s, _ = E.evaluate_pair(pair, cfg)
        per.append(f)
        scored.append(s)
    overall, rows = E.metrics(scored)
    overall["features"] = int(np.mean([f["features"] for f in per])) if per else 0
    overall["features_640x480_equiv"] = (
        float(np.mean([f["features_640x480_equiv"] for f in per])) if per else 0.0
    )
    overall["pairs"] = len(per)
    overall["carpet"] = carpet
    overall["supersample"] = supersample
    overall["goals"] = _goals(overall)
    overall["reliability"] = rows
    floor = office_floor_cells(cfg, geom, frames)
    overall["floor_cells"] = floor
    overall["floor_order_kept"] = bool(floor["adjusted"] > floor["ssd"])
    if not quiet:
        print(
            f"office ({len(per)} pairs, {carpet} carpet, {supersample} x {supersample} rays a "
            f"pixel): features {overall['features']} top1_bad2 "
            f"{overall['top1_bad2']:.4f} sgbm_bad2_same_px {overall['sgbm_bad2_same_px']:.4f} "
            f"truth_in_hyp {overall['truth_in_hyp']:.4f} ece {overall['ece']:.4f}"
        )
        _print_table(rows, "office", quiet)
        print(
            f"office floor cells with evidence (2.34 cm, {len(frames)} pairs): means-adjusted "
            f"{floor['adjusted']} (weight >= 0.5: {floor['adjusted_w05']}, correct hypotheses "
            f"{floor['adjusted_correct']}), plain SSD {floor['ssd']} (weight >= 0.5: "
            f"{floor['ssd_w05']}, correct {floor['ssd_correct']}); the report: ~11,000 against "
            "~4,000 positive floor cells over 20 pairs"
        )
    return {"available": True, **overall}


def office_floor_cells(cfg, geom, frames, cell_m: float = 0.0234) -> dict:
    """The report's sanity count without a grid: distinct floor-plane cells (|z| <= one cell,
    2.34 cm) that receive hypothesis endpoints, with the means-adjusted and the plain SSD measure,
    over the same pairs, features and search (the rig geometry and depth range). "adjusted" and
    "ssd" count cells hit by any hypothesis; the "_w05" variants count cells whose summed weight
    reaches 0.5; "_correct" the hypotheses on the floor within 1 px of the true disparity."""
    import dataclasses

    from stereogrid.stereo.correlate import match_pair
    from stereogrid.stereo.rectify import rectify_pair
    from stereogrid.stereo.triangulate import triangulate

    out = {}
    for measure in ("adjusted", "ssd"):
        c = dataclasses.replace(
            cfg, correlator=dataclasses.replace(cfg.correlator, measure=measure)
        )
        cells: dict[tuple[int, int], float] = {}
        correct = 0
        for fr in frames:
            left, right = rectify_pair(fr.left, fr.right)
            ev = triangulate(match_pair(left, right, geom, c), geom, fr.T_world_rig)
            on_floor = np.abs(ev.endpoints[:, 2]) <= cell_m
            ij = np.floor(ev.endpoints[on_floor, :2] / cell_m).astype(np.int64)
            for key, w in zip(map(tuple, ij), ev.weight[on_floor], strict=True):
                cells[key] = cells.get(key, 0.0) + float(w)
            gt = np.asarray(fr.gt.disparity_left)
            u = np.clip(np.round(ev.feature_px[on_floor, 0]).astype(np.int64), 0, gt.shape[1] - 1)
            v = np.clip(np.round(ev.feature_px[on_floor, 1]).astype(np.int64), 0, gt.shape[0] - 1)
            with np.errstate(invalid="ignore"):
                correct += int((np.abs(ev.disparity[on_floor] - gt[v, u]) <= 1.0).sum())
        out[measure] = len(cells)
        out[f"{measure}_w05"] = int(sum(1 for w in cells.values() if w >= 0.5))
        out[f"{measure}_correct"] = correct
    return out


# ---------------------------------------------------------------- bench


def bench_pair(name, left, right, gt, geom, cfg, repeat: int) -> dict:
    """our_ms (rectify through full lookup tables + interest + correlate + triangulate, one
    thread) against SGBM 3-way on two threads, same pair, same disparity search."""
    import dataclasses

    import cv2

    from stereogrid.geometry import StereoRig
    from stereogrid.stereo import evaluate as E
    from stereogrid.stereo.correlate import match_pair
    from stereogrid.stereo.rectify import Rectifier
    from stereogrid.stereo.triangulate import triangulate

    rng = E.common_range(*E.default_range(gt))
    c = dataclasses.replace(cfg, disparity_range=[float(rng[0]), float(rng[1])])
    H, W = left.shape[:2]
    if geom is None:  # disparity-only data: a nominal geometry for the triangulation step
        geom = StereoRig(W, H, 1000.0, 1000.0, W / 2, H / 2, 0.1, T_rig_left=np.eye(4))
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    identity_maps = ((xs, ys), (xs.copy(), ys.copy()))
    rectifier = Rectifier(identity_maps, (W, H))
    # what the node runs for a rectified rig (Rectifier.from_rig gives the identity: no remap)
    rectified_rig = Rectifier.identity()
    holder = {}

    def ours(rect=rectifier):
        a, b = rect.rectify(left, right)
        r = match_pair(a, b, geom, c, check_images=False)  # as the node: the rectifier's pair
        holder["result"] = r
        holder["ev"] = triangulate(r, geom)

    def peer():
        E.sgbm(left, right, rng)

    threads = cv2.getNumThreads()
    # interleaved, so that a change of machine load between the two does not bias the ratio
    ours_t, peer_t, ident_t = [], [], []
    try:
        for i in range(repeat + 1):
            cv2.setNumThreads(1)
            t0 = time.perf_counter()
            ours()
            t1 = time.perf_counter()
            cv2.setNumThreads(2)
            peer()
            t2 = time.perf_counter()
            cv2.setNumThreads(1)
            ours(rectified_rig)
            t3 = time.perf_counter()
            if i:  # the first round warms caches
                ours_t.append((t1 - t0) * 1e3)
                peer_t.append((t2 - t1) * 1e3)
                ident_t.append((t3 - t2) * 1e3)
    finally:
        cv2.setNumThreads(threads)
    our_ms, sgbm_ms = float(np.median(ours_t)), float(np.median(peer_t))
    ident_ms = float(np.median(ident_t))
    r = holder["result"]
    return {
        "size": [W, H],
        "disp_range": list(rng),
        "our_ms": our_ms,
        "sgbm_3way_ms": sgbm_ms,
        "ratio": our_ms / sgbm_ms,
        # the same without the remap, as the node runs a rectified rig (identity rectifier)
        "our_ms_identity_rectifier": ident_ms,
        "ratio_identity_rectifier": ident_ms / sgbm_ms,
        "features": r.n_matched,
        "interest_features": r.n_features,
        "hypotheses": len(holder["ev"]),
        "k": c.correlator.max_hypotheses,
    }


def _cmd_bench(args: argparse.Namespace) -> int:
    from stereogrid.geometry import StereoRig
    from stereogrid.runtime.cli_common import print_json
    from stereogrid.stereo import evaluate as E

    cfg = _stereo_config(args)
    out = {"pairs": {}}  # `stereogrid bench` adds which kernels ran ("simd") and the CPU ("cpu")
    moto = E.motorcycle_pair()
    geom = StereoRig(741, 500, 994.978, 994.978, 311.193, 254.877, 0.193001, T_rig_left=np.eye(4))
    out["pairs"]["motorcycle"] = bench_pair(
        "motorcycle", moto.left, moto.right, moto.gt, geom, cfg, args.repeat
    )
    source, why = _office_source(args.carpet, args.supersample)
    if source is not None:
        fr = _office_pairs(source, 1)[0]
        out["pairs"]["office"] = bench_pair(
            "office",
            np.asarray(fr.left),
            np.asarray(fr.right),
            np.asarray(fr.gt.disparity_left, dtype=np.float32),
            source.rig,
            cfg,
            args.repeat,
        )
        out["pairs"]["office"]["carpet"] = args.carpet
        out["pairs"]["office"]["supersample"] = args.supersample
    else:
        out["office"] = {"available": False, "reason": why}
    for name, r in out["pairs"].items():
        if not args.json:
            print(
                f"{name}: our_ms {r['our_ms']:.2f} sgbm_3way_ms {r['sgbm_3way_ms']:.2f} "
                f"ratio {r['ratio']:.3f} (identity rectifier: our_ms "
                f"{r['our_ms_identity_rectifier']:.2f}, ratio {r['ratio_identity_rectifier']:.3f}) "
                f"features {r['features']} k {r['k']}"
            )
    ratios = [r["ratio"] for r in out["pairs"].values()]
    out["ratio_max"] = max(ratios)
    out["goal_ratio_le_0_5"] = bool(
        all(r["ratio"] <= 0.5 and r["features"] >= 2500 for r in out["pairs"].values())
    )
    print_json(out)
    return 0
