"""The camera service's commands: `stereogrid sim`, `stereogrid camera`, `bench sim`,
`bench camera`, `eval sim`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _progress(done: int, total: int, label: str = "", width: int = 30) -> None:
    filled = int(width * done / max(total, 1))
    bar = "#" * filled + "-" * (width - filled)
    sys.stderr.write(f"\r{label} [{bar}] {done}/{total}")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _sim_options(args) -> dict:
    opts = {}
    for name in ("width", "height", "frames"):
        v = getattr(args, name, None)
        if v:
            opts[name] = v
    if getattr(args, "vertical_shift", 0.0):
        opts["vertical_shift_px"] = args.vertical_shift
    if getattr(args, "fisheye", ""):
        opts["fisheye"] = args.fisheye
        if args.fisheye_hfov:
            opts["fisheye_hfov_deg"] = args.fisheye_hfov
    if getattr(args, "noise", None) is not None:
        opts["noise_sigma"] = args.noise
    if getattr(args, "supersample", 1) > 1:
        opts["supersample"] = args.supersample
    if getattr(args, "carpet", "weak") != "weak":
        opts["carpet"] = args.carpet
    return opts


# ----------------------------------------------------------------------- stereogrid sim


def _cmd_sim(args: argparse.Namespace) -> int:
    import numpy as np

    from stereogrid.camera import open_source, write_folder
    from stereogrid.runtime.config import write_resolved

    src = open_source(f"sim:{args.scene}", seed=args.seed, **_sim_options(args))
    out = Path(args.out)
    t0 = time.perf_counter()
    write_folder(
        src,
        out,
        progress=None if args.quiet else lambda d, n: _progress(d, n, f"rendering {src.name}"),
    )
    render_s = time.perf_counter() - t0
    result = {
        "scene": args.scene,
        "seed": args.seed,
        "frames": len(src),
        "out": str(out),
        "render_s": render_s,
    }
    if args.grid_cell > 0:
        scene = src.scene
        lo, hi = scene.bounds
        dims = np.ceil((hi - lo) / args.grid_cell).astype(int)
        t1 = time.perf_counter()
        occ, free, vis = scene.ground_truth_grid(lo, args.grid_cell, dims)
        np.savez_compressed(
            out / "truth_grid.npz",
            occupied=occ,
            free=free,
            visible=vis,
            origin=lo,
            cell_size=args.grid_cell,
            dims=dims,
        )
        result.update(
            grid_dims=[int(d) for d in dims],
            grid_occupied=int(occ.sum()),
            grid_occupied_visible=int((occ & vis).sum()),
            grid_free=int(free.sum()),
            grid_unknown=int((~vis).sum()),
            grid_s=time.perf_counter() - t1,
        )
    if args.target_distance > 0:
        result["targets"] = _write_targets(
            src.rig, out / "targets", args.target_distance, args.target_spacings, args.seed
        )
    if args.rerun:
        from stereogrid.camera.node import log_pair, log_truth_grid
        from stereogrid.runtime import recording
        from stereogrid.runtime.cli_common import node_config

        rec = recording.open_recording(
            node_config(argparse.Namespace(**{**_bus_defaults(), "rerun": args.rerun})).rerun
        )
        for pair in src:
            log_pair(rec, src.rig, pair)
        if args.grid_cell > 0:
            log_truth_grid(
                rec, src.scene.cell_centers_of(occ & vis, lo, args.grid_cell), args.grid_cell
            )
        if rec is not None:
            rec.flush()
            rec.disconnect()
    write_resolved({"sim": src.config, "result": result}, out / "sim_config.json")
    print(json.dumps(result, sort_keys=True))
    return 0


def _write_targets(rig, folder: Path, distance: float, spacings: int, seed: int) -> str:
    """flatfish spot targets through the rig's two lenses, with their truth (targets/truth.json)."""
    import cv2

    from stereogrid.camera import render_spot_target_pair

    left = rig.left_model if not rig.rectified else rig.rectified_camera("left")
    right = rig.right_model if not rig.rectified else rig.rectified_camera("right")
    img_l, img_r, tl, tr = render_spot_target_pair(
        left, right, rig.baseline_m, distance, spacings=spacings, seed=seed
    )
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "left.png"), img_l)
    cv2.imwrite(str(folder / "right.png"), img_r)

    def describe(t):
        m = t.camera
        return {
            "lens": {
                "model": m.model,
                "width": m.width,
                "height": m.height,
                "fx": m.fx,
                "fy": m.fy,
                "cx": m.cx,
                "cy": m.cy,
                "params": list(m.params),
                "roll": m.roll,
            },
            "distance_m": t.distance_m,
            "spacing_m": t.spacing_m,
            "diameter_m": t.diameter_m,
            "spacings": t.spacings,
            "aim": list(t.aim),
            "spot_coords": t.spot_coords.tolist(),
            "spot_px": [[None if v != v else float(v) for v in row] for row in t.spot_px],
        }

    (folder / "truth.json").write_text(
        json.dumps({"left": describe(tl), "right": describe(tr), "baseline_m": rig.baseline_m})
    )
    return str(folder)


def _bus_defaults() -> dict:
    return {
        "zenoh": None,
        "mode": None,
        "listen": None,
        "connect": None,
        "multicast": False,
        "robot": None,
        "resolved_config": None,
    }


# ----------------------------------------------------------------------- stereogrid camera


def camera_settings(args: argparse.Namespace, config=None):
    """The camera node's settings: the defaults, then config (a file or a table), then the
    command line (its flags, then --set)."""
    from stereogrid.camera.config import CameraConfig
    from stereogrid.runtime import keys
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.runtime.config import resolve

    overrides = list(args.set)
    for name, value in (
        ("source", args.source),
        ("seed", args.seed),
        ("rate_hz", args.rate),
        ("count", args.count),
        ("start", args.start),
        ("width", args.width),
    ):
        if value is not None:
            overrides.insert(0, f"{name}={json.dumps(value)}")
    if args.loop:
        overrides.insert(0, "loop=true")
    if args.hold:
        overrides.insert(0, "exit_at_end=false")
    if args.lockstep:
        # each frame once this robot's grid has folded in the one before (as fast as it maps)
        robot = node_config(args).robot
        overrides.insert(0, f"pace_topic={json.dumps(keys.topic(robot, 'grid', 'updates'))}")
        if args.rate is None:
            overrides.insert(0, "rate_hz=0")
    return resolve(CameraConfig(), config, overrides)


def _cmd_camera(args: argparse.Namespace) -> int:
    from stereogrid.camera.node import CameraNode
    from stereogrid.runtime.cli_common import node_config

    return CameraNode(node_config(args), camera_settings(args, args.config)).run()


# ----------------------------------------------------------------------- bench / eval


def _cmd_bench(args: argparse.Namespace) -> int:
    from stereogrid.camera import SimSource
    from stereogrid.camera.evaluate import sgbm_disparity
    from stereogrid.runtime.cli_common import print_json

    # compile (or load cached) kernels on a tiny render first
    SimSource(scene="office", width=32, height=24, frames=1)[0]
    src = SimSource(scene="office", seed=args.seed, width=args.width, height=args.height)
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        pair = src.render_pair(0)
        times.append(time.perf_counter() - t)
    pair_s = min(times)
    t = time.perf_counter()
    sgbm_disparity(pair.left, pair.right)
    sgbm_s = time.perf_counter() - t
    t = time.perf_counter()
    office = SimSource(scene="office", seed=args.seed, width=args.width, height=args.height)
    n_frames = sum(1 for _ in office)
    total_s = time.perf_counter() - t
    result = {
        "pair_render_s": pair_s,
        "office_total_s": total_s,
        "office_frames": n_frames,
        "width": args.width,
        "height": args.height,
        "peer": "opencv_sgbm_pair_s",
        "opencv_sgbm_pair_s": sgbm_s,
        "render_over_sgbm": pair_s / sgbm_s if sgbm_s > 0 else None,
        "pair_render_budget_s": 0.5,
        "office_total_budget_s": 15.0,
    }
    if args.grid:
        lo = office.scene.bounds[0]
        t = time.perf_counter()
        office.scene.ground_truth_grid(lo, 6.0 / 256, (256, 256, 64))
        result["truth_grid_256x256x64_s"] = time.perf_counter() - t
    if not args.json:
        for k, v in result.items():
            print(f"{k:28} {v}")
    print_json(result)
    return 0


def bench_video(folder: Path, kitti: str, frames: int, fourcc: str) -> str:
    """A 640 × 480 side-by-side video (1280 × 480 frames) of a KITTI sequence's first frames,
    resized, with its rig.yaml: the spec that reads it."""
    import yaml

    from stereogrid.camera import open_source
    from stereogrid.camera.capture import resized_pair, resized_rig, write_video
    from stereogrid.camera.datasets import rig_to_dict

    src = open_source(kitti)
    n = len(src) if not frames else min(frames, len(src))
    suffix = ".avi" if fourcc == "MJPG" else ".mkv"
    video = write_video(folder / f"sbs{suffix}", (resized_pair(src[i], 640, 480) for i in range(n)),
                        fps=10.0, fourcc=fourcc)[0]  # fmt: skip
    rig = resized_rig(src.rig, 640, 480)
    (folder / "rig.yaml").write_text(yaml.safe_dump(rig_to_dict(rig), sort_keys=False))
    return f"video:{video}?calib={folder / 'rig.yaml'}"


def _cmd_bench_camera(args: argparse.Namespace) -> int:
    import tempfile

    from stereogrid.camera import SourceError, open_source
    from stereogrid.runtime.cli_common import print_json

    if args.repeat < 1:
        print(f"bench camera: --repeat {args.repeat} must be at least 1", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="sg_bench_camera_") as tmp:
        try:
            spec = args.source or bench_video(Path(tmp), args.kitti, args.frames, args.fourcc)
            runs = []
            for _ in range(args.repeat):
                src = open_source(spec)
                if not getattr(src, "stream", False):
                    raise SourceError(
                        f"{spec}: bench camera reads a stream (video:FILE?calib=..., "
                        "v4l2:/dev/videoN?calib=...)"
                    )
                t = time.perf_counter()
                n = sum(1 for _ in src)
                runs.append((time.perf_counter() - t, n, src))
                src.close()
        except SourceError as exc:
            print(f"bench camera: {exc}", file=sys.stderr)
            return 2
    wall, n, src = min(runs, key=lambda r: r[0] / max(r[1], 1))
    result = {
        "source": spec if args.source else f"KITTI ({args.kitti}) as a {args.fourcc} video",
        "layout": src.layout,
        "width": src.rig.width,
        "height": src.rig.height,
        "file_fps": src.fps,
        "pairs": n,
        "read_s": wall,
        "pairs_per_s": n / wall if wall > 0 else None,
        "repeats": args.repeat,
        **{k: v for k, v in src.stats.as_dict().items() if k != "pairs"},
    }
    if not args.json:
        for k, v in result.items():
            print(f"{k:28} {v}")
    print_json(result)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from stereogrid.camera import SimSource
    from stereogrid.camera.evaluate import evaluate_sgbm
    from stereogrid.runtime.cli_common import print_json

    src = SimSource(
        scene=args.scene,
        seed=args.seed,
        width=args.width,
        height=args.height,
        supersample=args.supersample,
        carpet=args.carpet,
    )
    frames = range(len(src)) if not args.frames else range(min(args.frames, len(src)))
    result = evaluate_sgbm(src, frames)
    result.update(
        scene=args.scene,
        seed=args.seed,
        width=args.width,
        height=args.height,
        supersample=args.supersample,
        carpet=args.carpet,
    )
    if not args.json:
        for k, v in result.items():
            print(f"{k:28} {v}")
    print_json(result)
    return 0


# ----------------------------------------------------------------------- registration


def register(commands, bench, evals) -> None:
    from stereogrid.camera.sim import SCENES
    from stereogrid.runtime.cli_common import (
        add_carpet_arg,
        add_json_arg,
        add_node_args,
        seed,
        whole,
    )

    p = commands.add_parser(
        "sim", help="render a synthetic scene with exact ground truth to a folder"
    )
    p.add_argument("scene", nargs="?", default="office", choices=SCENES)
    p.add_argument("--out", default="out/sim", help="output folder (the folder:PATH format)")
    p.add_argument("--seed", type=seed, default=0, help="textures, placement errors, noise")
    p.add_argument("--width", type=int, default=0)
    p.add_argument("--height", type=int, default=0)
    p.add_argument(
        "--frames", type=whole(0), default=0, help="number of poses (0: all of the scene's)"
    )
    p.add_argument(
        "--vertical-shift", type=float, default=0.0, help="right image this many rows lower"
    )
    p.add_argument("--fisheye", choices=["", "equidistant", "polynomial"], default="")
    p.add_argument("--fisheye-hfov", type=float, default=0.0)
    p.add_argument("--noise", type=float, default=None, help="grey-level noise sigma")
    p.add_argument("--supersample", type=int, default=1, help="k × k rays per pixel (odd k)")
    add_carpet_arg(p)
    p.add_argument(
        "--grid-cell",
        type=float,
        default=0.0,
        help="also write truth_grid.npz at this cell size (m)",
    )
    p.add_argument(
        "--target-distance",
        type=float,
        default=0.0,
        help="also write flatfish spot targets through both lenses at this distance (m) to targets/",
    )
    p.add_argument(
        "--target-spacings", type=int, default=25, help="spot pattern width in spacings (15..35)"
    )
    p.add_argument("--rerun", metavar="SINK", help="off, file:PATH.rrd or grpc:URL")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sim)

    p = commands.add_parser(
        "camera", help="run the camera node: StereoFrames and a latched calibration"
    )
    p.add_argument(
        "--source",
        default=None,
        help="e.g. sim:office, kitti:PATH, folder:PATH, video:FILE?calib=rig.yaml, "
        "v4l2:/dev/video0?calib=rig.yaml (data:NAME = shared data)",
    )
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        help="frames per second (0: as fast as subscribers keep up)",
    )
    p.add_argument("--count", type=whole(0), default=None, help="frames to publish (0: all)")
    p.add_argument("--start", type=whole(0), default=None)
    p.add_argument("--width", type=int, default=None, help="sim image width")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument(
        "--hold", action="store_true", help="keep serving the calibration after the last frame"
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="send each frame once the grid has folded in the one before (pace_topic)",
    )
    add_node_args(p)
    p.set_defaults(func=_cmd_camera, settings=camera_settings)

    p = bench.add_parser("sim", help="render speed: one 640×480 pair and the 20-pair office")
    add_json_arg(p)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--repeat", type=whole(1), default=3)
    p.add_argument("--grid", action="store_true", help="also time the 256×256×64 ground-truth grid")
    p.set_defaults(func=_cmd_bench)

    p = bench.add_parser(
        "camera",
        help="a stream source's pairs per second and drops (default: a 640×480 side-by-side "
        "MJPG video of KITTI frames)",
    )  # fmt: skip
    add_json_arg(p)
    p.add_argument("--source", default=None,
                   help="a stream: video:FILE?calib=rig.yaml or v4l2:/dev/videoN?calib=...&frames=N "
                   "(default: the KITTI video, written to a temporary folder)")  # fmt: skip
    p.add_argument("--kitti", default="kitti:data:kitti_odom_a", help="frames of the default video")
    p.add_argument("--frames", type=int, default=0, help="KITTI frames in the video (0: all)")
    p.add_argument("--fourcc", choices=["MJPG", "FFV1"], default="MJPG",
                   help="the default video's codec (MJPG: what UVC cameras send)")  # fmt: skip
    p.add_argument("--repeat", type=int, default=3, help="reads of the stream; the best counts")
    p.set_defaults(func=_cmd_bench_camera)

    p = evals.add_parser("sim", help="OpenCV SGBM against the office's exact disparity")
    add_json_arg(p)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument(
        "--scene", default="office", choices=[s for s in SCENES if s != "office_fisheye"]
    )
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--frames", type=whole(0), default=0, help="frames to score (0: all)")
    p.add_argument("--supersample", type=int, default=1, help="k × k rays per pixel (odd k)")
    add_carpet_arg(p)
    p.set_defaults(func=_cmd_eval)
