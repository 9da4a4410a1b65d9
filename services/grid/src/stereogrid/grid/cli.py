"""The grid service's stereogrid commands.

stereogrid grid [--config FILE] [--set key=value] ...   run the grid node
stereogrid grid-octomap [--config FILE] [--set key=value] ...   the grid contract on OctoMap
stereogrid grid-export CHECKPOINT --out DIR [--slices] [--ply] [--bt] [--ot]
                       [--pgm --z-band ZMIN,ZMAX] [--spotlights FILE]
stereogrid grid-model --out model.png                    the sensor-model picture (figure 10)
stereogrid bench rays [--json]                           our rays against OctoMap's
stereogrid bench sparse [--json]                         the sparse grid against dense and OctoMap
stereogrid bench window [--json]                         the robot's rolling window on a 200 m route
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def grid_settings(args: argparse.Namespace, config=None):
    """The grid node's settings: the defaults, then config (a file or a table), then --set."""
    from stereogrid.grid.config import GridNodeConfig
    from stereogrid.runtime.config import resolve

    return resolve(GridNodeConfig(), config, args.set)


def _cmd_grid(args: argparse.Namespace) -> int:
    from stereogrid.grid.node import GridNode
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.runtime.config import ConfigError

    try:
        cfg = grid_settings(args, args.config)
        node = GridNode(node_config(args), cfg)
    except (ConfigError, ValueError) as exc:
        print(f"grid: {exc}", file=sys.stderr)
        return 2
    return node.run()


def octomap_settings(args: argparse.Namespace, config=None):
    """The OctoMap grid node's settings (the grid node's, plus `octomap`)."""
    from stereogrid.grid.octomap_node import OctomapNodeConfig
    from stereogrid.runtime.config import resolve

    return resolve(OctomapNodeConfig(), config, args.set)


def _cmd_octomap(args: argparse.Namespace) -> int:
    from stereogrid.grid.octomap_node import OctomapGridNode
    from stereogrid.runtime.cli_common import node_config
    from stereogrid.runtime.config import ConfigError

    try:
        node = OctomapGridNode(node_config(args), octomap_settings(args, args.config))
    except (ConfigError, ValueError, RuntimeError) as exc:
        print(f"grid-octomap: {exc}", file=sys.stderr)
        return 2
    return node.run()


def _cmd_export(args: argparse.Namespace) -> int:
    from stereogrid.grid import export
    from stereogrid.grid.grid import EvidenceGrid, Thresholds
    from stereogrid.grid.persist import CheckpointError

    try:
        thresholds = Thresholds(
            Thresholds.occupied if args.occ is None else args.occ,
            Thresholds.free if args.free is None else args.free,
        )
    except ValueError as exc:
        print(f"grid-export: {exc}", file=sys.stderr)
        return 2
    occ, free = thresholds.occupied, thresholds.free
    z_band = None
    if args.pgm or args.z_band is not None:
        if args.z_band is None:
            print("grid-export: --pgm needs the height band, --z-band ZMIN,ZMAX", file=sys.stderr)
            return 2
        try:
            z_band = export.parse_z_band(args.z_band)
        except ValueError as exc:
            print(f"grid-export: {exc}", file=sys.stderr)
            return 2

    try:
        grid = EvidenceGrid.load(args.checkpoint)
    except CheckpointError as exc:
        print(f"grid-export: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # no format named: the slices, the PLY and the .bt (and the 2D map when a band is given)
    everything = not (args.slices or args.ply or args.bt or args.ot or args.pgm)
    spotlights = export.load_spotlights(args.spotlights) if args.spotlights else None
    report: dict[str, object] = {"grid": grid.spec.describe(), "sensings": grid.updates}
    report.update(grid.counts(occ, free))
    if args.slices or everything:
        report["slices"] = [str(p) for p in export.export_slices(grid, out, scale=args.scale)]
    if args.ply or everything:
        n = export.export_ply(grid, out / "occupied.ply", occ, spotlights)
        report["ply"] = str(out / "occupied.ply")
        report["ply_points"] = n
    if args.bt or everything:
        report["octomap"] = str(out / "grid.bt")
        report["octomap_cells"] = export.export_octomap(grid, out / "grid.bt", occ, free)
    if args.ot:
        report["octomap_color"] = str(out / "grid.ot")
        report["octomap_color_cells"] = export.export_octomap_color(
            grid, out / "grid.ot", occ, free, spotlights
        )
    if z_band is not None:
        try:
            report["map2d"] = export.export_occupancy_map(grid, out / "map.yaml", z_band, occ, free)
        except ValueError as exc:
            print(f"grid-export: {exc}", file=sys.stderr)
            return 2
    print(json.dumps(report, sort_keys=True))
    return 0


def _cmd_model(args: argparse.Namespace) -> int:
    import dataclasses

    from stereogrid.grid import export
    from stereogrid.grid.config import GridModelConfig, GridNodeConfig

    given = {"focal_px": args.focal, "baseline_m": args.baseline, "window_px": args.window,
             "beam_px": args.beam, "max_range_m": args.max_range}  # fmt: skip
    try:
        config = dataclasses.replace(
            GridModelConfig(), **{k: v for k, v in given.items() if v is not None}
        )
    except ValueError as exc:
        print(f"grid-model: {exc}", file=sys.stderr)
        return 2
    model = config.build()
    img = model.picture(GridNodeConfig.cell_size if args.cell is None else args.cell)
    export.write_png(args.out, img)
    print(f"wrote {args.out}: {img.shape[1]} x {img.shape[0]}, {model.max_disparity} disparities")
    return 0


def _cmd_bench_rays(args: argparse.Namespace) -> int:
    from stereogrid.grid import bench
    from stereogrid.runtime.cli_common import print_json

    try:
        result = bench.run(args.rays, args.rays_large, reps=args.reps or bench.REPS)
    except ValueError as exc:
        print(f"stereogrid bench rays: {exc}", file=sys.stderr)
        return 2
    if not args.json:
        for key in sorted(result):
            print(f"{key:32} {result[key]}")
    print_json(result)
    return 0


def _report(stage: str, run, width: int, as_json: bool) -> int:
    """`stereogrid bench STAGE`: run() a dict of figures; a ValueError is one line and exit 2."""
    from stereogrid.runtime.cli_common import print_json

    try:
        result = run()
    except ValueError as exc:
        print(f"stereogrid bench {stage}: {exc}", file=sys.stderr)
        return 2
    if not as_json:
        for key in sorted(result):
            print(f"{key:{width}} {result[key]}")
    print_json(result)
    return 0


def _cmd_bench_sparse(args: argparse.Namespace) -> int:
    from stereogrid.grid import bench_sparse

    return _report("sparse", lambda: bench_sparse.run(args.rays, reps=args.reps, views=args.views),
                   40, args.json)  # fmt: skip


def _cmd_bench_window(args: argparse.Namespace) -> int:
    from stereogrid.grid import bench_window

    return _report("window", lambda: bench_window.run(
        args.route, step_m=args.step, rays=args.rays, cell_size=args.cell,
        size_m=(args.size, args.size, args.height), margin_m=args.margin,
    ), 32, args.json)  # fmt: skip


def register(commands, bench, evals) -> None:
    from stereogrid.runtime.cli_common import add_json_arg, add_node_args, number, whole

    p = commands.add_parser("grid", help="run the grid node: StereoEvidence in, GridSnapshot out")
    add_node_args(p)
    p.set_defaults(func=_cmd_grid, settings=grid_settings)

    p = commands.add_parser(
        "grid-octomap",
        help="the grid contract with OctoMap (pyoctomap): evidence in, snapshots out",
    )
    add_node_args(p)
    p.set_defaults(func=_cmd_octomap, settings=octomap_settings)

    p = commands.add_parser(
        "grid-export",
        help="slices (PNG), occupied cells (PLY), OctoMap .bt / .ot, a ROS 2D map (PGM + YAML)",
    )
    p.add_argument("checkpoint", help="a grid checkpoint (.sggrid) written by the node or save()")
    p.add_argument("--out", default="out/grid_export")
    p.add_argument("--slices", action="store_true", help="X, Y and Z slice montages")
    p.add_argument("--ply", action="store_true", help="occupied cells as coloured points")
    p.add_argument("--bt", action="store_true", help="OctoMap binary tree (grid.bt)")
    p.add_argument(
        "--ot", action="store_true",
        help="OctoMap full tree with colours (grid.ot, a ColorOcTree: log-odds and PLY colours)",
    )  # fmt: skip
    p.add_argument(
        "--pgm", action="store_true",
        help="a ROS 2D map of a height band (map.pgm + map.yaml, as map_server loads); "
        "needs --z-band",
    )  # fmt: skip
    p.add_argument(
        "--z-band", metavar="ZMIN,ZMAX",
        help="the heights (m, world z) the 2D map projects: a column is occupied if any cell "
        "centre in the band is",
    )  # fmt: skip
    p.add_argument("--spotlights", help="json5 list of {name, min, max, color} boxes for the PLY")
    p.add_argument(
        "--occ", type=float, help="occupied threshold (probability; default: Thresholds.occupied)"
    )
    p.add_argument(
        "--free", type=float, help="free threshold (probability; default: Thresholds.free)"
    )
    p.add_argument("--scale", type=whole(1), default=2, help="pixels per cell in the slices")
    p.set_defaults(func=_cmd_export)

    p = commands.add_parser("grid-model", help="the stereo sensor model as a picture (PNG)")
    p.add_argument("--out", default="out/sensor_model.png")
    # unset: the grid node's defaults (stereogrid.grid.config)
    p.add_argument("--focal", type=float, help="focal length, pixels")
    p.add_argument("--baseline", type=float, help="baseline, metres")
    p.add_argument("--window", type=int, help="correlation window, pixels")
    p.add_argument("--beam", type=float, help="beam width in pixels (default: the window)")
    p.add_argument("--cell", type=float, help="cell size, metres")
    p.add_argument("--max-range", type=float, help="metres")
    p.set_defaults(func=_cmd_model)

    p = bench.add_parser("rays", help="thin and fat evidence rays against OctoMap insertPointCloud")
    add_json_arg(p)
    p.add_argument("--rays", type=int, default=50_000)
    p.add_argument("--rays-large", type=int, default=200_000)
    p.add_argument(
        "--reps", type=int, default=0,
        help="interleaved repetitions of every contender, each figure its best (0: the default, 7)",
    )  # fmt: skip
    p.set_defaults(func=_cmd_bench_rays)

    p = bench.add_parser("sparse", help="the sparse grid's rays against the dense grid and OctoMap")
    add_json_arg(p)
    p.add_argument("--rays", type=int, default=50_000)
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions, best of each")
    p.add_argument("--views", type=int, default=8, help="clouds of the look round (memory)")
    p.set_defaults(func=_cmd_bench_sparse)

    p = bench.add_parser(
        "window", help="the robot's rolling window against a plain sparse grid on a long route"
    )
    add_json_arg(p)
    p.add_argument("--route", type=number(0, above=True), default=200.0, help="route length, m")
    p.add_argument("--step", type=number(0, above=True), default=0.25, help="m between poses")
    p.add_argument("--rays", type=whole(10), default=2000, help="thin rays a pose")
    p.add_argument("--cell", type=number(0, above=True), default=0.05, help="cell size, m")
    p.add_argument("--size", type=number(0, above=True), default=20.0, help="window side, m")
    p.add_argument("--height", type=number(0, above=True), default=3.0, help="window height, m")
    p.add_argument(
        "--margin", type=number(0), default=6.0,
        help="re-centre when the robot is this close to the window's edge, m",
    )  # fmt: skip
    p.set_defaults(func=_cmd_bench_window)
