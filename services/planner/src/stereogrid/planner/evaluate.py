"""`stereogrid eval planner` and `stereogrid bench planner`: the measurements behind the issue's
acceptance, as plain functions returning dicts (the CLI prints them)."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from stereogrid.geometry.path2d import Arc, Line, Path, sample_path
from stereogrid.planner import office
from stereogrid.planner.astar import PlanOptions, plan
from stereogrid.planner.check import Checker, _t_log
from stereogrid.planner.cmap import UNKNOWN_PRIOR, CollisionMap
from stereogrid.planner.robot import LEVELS, N_HEADINGS, RobotShape

LOW = RobotShape.box(0.4, 0.4, 0.75, clearance=0.05, name="low")  # top at 0.80 m
TALL = RobotShape.box(0.4, 0.4, 1.35, clearance=0.05, name="tall")  # top at 1.40 m
ROUND = RobotShape(cylinders=np.array([[0.0, 0.0, 0.05, 0.22, 0.9, 1.0]]), name="round")


@dataclass
class EvalConfig:
    paths: int = 10_000
    seed: int = 0
    threshold: float = PlanOptions.threshold
    unknown_prior: float = UNKNOWN_PRIOR
    n_headings: int = N_HEADINGS
    levels: int = LEVELS
    random_plans: int = 8
    ray_map: bool = True
    # (threshold, unknown prior) settings checked on sweep_paths more paths each
    sweep: tuple = ((0.05, 0.0), (0.2, 0.02), (0.9, 0.5))
    sweep_paths: int = 1000


def random_path(rng: np.random.Generator, cmap: CollisionMap, margin: float = 0.05) -> Path:
    """1-3 segments (lines and arcs, some turning in place) from a random pose, inside the grid."""
    lo = cmap.spec.min_corner[:2] + margin
    hi = cmap.spec.max_corner[:2] - margin
    while True:
        start = (
            rng.uniform(lo[0], hi[0]),
            rng.uniform(lo[1], hi[1]),
            rng.uniform(-math.pi, math.pi),
        )
        segs = []
        x, y, th = start
        for _ in range(int(rng.integers(1, 4))):
            if rng.uniform() < 0.5:
                d = rng.uniform(0.1, 1.5)
                a = th + rng.uniform(-0.6, 0.6)
                x, y = x + d * math.cos(a), y + d * math.sin(a)
                th = float(rng.uniform(-math.pi, math.pi)) if rng.uniform() < 0.3 else a
                segs.append(Line((x, y, th)))
            else:
                segs.append(Arc(rng.uniform(0.0, 1.5), rng.uniform(-math.pi / 2, math.pi / 2)))
                x, y, th = (float(v) for v in sample_path(Path(start, segs), math.inf, 0.0)[0][-1])
        path = Path(start, segs)
        if cmap.inside(sample_path(path, 0.02, 0.0)[0][:, :2]).all():
            return path


def compare_c2f_dense(checkers: dict, cmap: CollisionMap, thr: float, n_paths: int,
                      rng: np.random.Generator, levels: int, progress=None) -> dict:  # fmt: skip
    """Coarse to fine against dense brute force on random paths, robots taken in turn."""
    names = list(checkers)
    fn = fp = above = first_mismatch = 0
    poses_total = 0
    t_c2f = t_dense = 0.0
    level_hist = np.zeros(levels + 1, dtype=np.int64)
    exact_poses = 0
    t_log = _t_log(thr)
    for k in range(n_paths):
        ch = checkers[names[k % len(names)]]
        path = random_path(rng, cmap)
        a = time.perf_counter()
        c = ch.check_path(path, thr, method="c2f")
        b = time.perf_counter()
        d = ch.check_path(path, thr, method="dense")
        e = time.perf_counter()
        t_c2f += b - a
        t_dense += e - b
        poses_total += len(c.poses)
        dense_conf = d.log_free <= t_log  # P >= threshold, no slack
        dense_hit = bool(dense_conf.any())
        c2f_hit = not c.collision_free
        above += dense_hit
        fn += dense_hit and not c2f_hit
        fp += c2f_hit and not dense_hit
        dense_first = int(np.argmax(dense_conf)) if dense_hit else -1
        first_mismatch += dense_first != c.first_conflict
        level_hist += np.bincount(c.level.astype(np.int64), minlength=levels + 1)
        exact_poses += int((c.kind == 1).sum())
        if progress and (k + 1) % 500 == 0:
            progress(k + 1, n_paths)
    n = max(n_paths, 1)
    return dict(
        paths=n_paths,
        poses=poses_total,
        paths_above_threshold=above,
        false_negatives=fn,
        false_positives=fp,
        first_conflict_mismatches=first_mismatch,
        c2f_ms_per_path=t_c2f / n * 1e3,
        dense_ms_per_path=t_dense / n * 1e3,
        c2f_speedup_vs_dense=t_dense / max(t_c2f, 1e-12),
        c2f_decided_at_level={str(i): int(v) for i, v in enumerate(level_hist)},
        c2f_exact_poses=exact_poses,
    )


def _maps(cfg: EvalConfig):
    truth = office.truth_map()
    out = {"truth": truth}
    if cfg.ray_map:
        out["rays"] = office.ray_map()[0]
    return out


def _plan_case(checker: Checker, start, goal, opt: PlanOptions) -> dict:
    r = plan(checker, start, goal, opt)
    out = {
        "found": r.found,
        "under_table": office.under_table(r.poses) if r.found else False,
        "length_m": round(r.length_m, 3),
        "expanded": r.expanded,
        "ms": r.seconds * 1e3,
        "max_probability": r.max_probability,
        "reason": r.reason,
    }
    return out, r


def run_eval(cfg: EvalConfig | None = None, progress=None) -> dict:
    cfg = cfg or EvalConfig()
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    maps = _maps(cfg)
    result: dict = {"config": asdict(cfg), "map_build_s": time.perf_counter() - t0}
    truth = maps["truth"]
    cmap = CollisionMap(truth.probability, truth.spec, unknown_prior=cfg.unknown_prior,
                        unknown=truth.unknown)  # fmt: skip
    cs = truth.spec.cell_size
    t0 = time.perf_counter()
    robots = {s.name: s.templates(cs, cfg.n_headings, cfg.levels) for s in (LOW, TALL, ROUND)}
    checkers = {n: Checker(cmap, t) for n, t in robots.items()}
    result["robot_build_s"] = time.perf_counter() - t0
    thr = cfg.threshold

    # ---------------------------------------------------------------- c2f against dense
    rng = np.random.default_rng(cfg.seed)
    main = compare_c2f_dense(checkers, cmap, thr, cfg.paths, rng, cfg.levels, progress)
    result.update(main)
    # more settings, fewer paths each: thresholds and priors that put more poses near the line
    sweep = {}
    for t_s, prior in cfg.sweep:
        cm_s = CollisionMap(truth.probability, truth.spec, unknown_prior=prior,
                            unknown=truth.unknown)  # fmt: skip
        ch_s = {n: Checker(cm_s, t) for n, t in robots.items()}
        r = compare_c2f_dense(ch_s, cm_s, t_s, cfg.sweep_paths, rng, cfg.levels)
        sweep[f"threshold={t_s:g},prior={prior:g}"] = {
            k: r[k]
            for k in (
                "paths",
                "paths_above_threshold",
                "false_negatives",
                "false_positives",
                "first_conflict_mismatches",
            )
        }
    result["sweep"] = sweep
    result["false_negatives_all_settings"] = main["false_negatives"] + sum(
        v["false_negatives"] for v in sweep.values()
    )

    # ---------------------------------------------------------------- 3D matters: the table
    opt = PlanOptions(threshold=thr)
    s, g = office.TABLE_START, office.TABLE_GOAL
    # steady state, as in the node (which compiles its kernels before it serves): one untimed plan
    plan(checkers["low"], s, (s[0], s[1] + 0.3, s[2]), opt)
    low, low_r = _plan_case(checkers["low"], s, g, opt)
    tall, tall_r = _plan_case(checkers["tall"], s, g, opt)
    # a plan counts only if its own 3D check (done by plan()) keeps it below the threshold
    result["under_table_ok"] = bool(
        low["found"] and low["under_table"] and low["max_probability"] < thr
    )
    result["tall_robot_ok"] = bool(
        tall["found"] and not tall["under_table"] and tall["max_probability"] < thr
    )
    # a 2D footprint check: the map projected over every height above the floor (a 2D occupancy
    # grid), the robots' plan-view footprints
    proj = cmap.projected(0.05, truth.spec.max_corner[2])
    fp2 = {n: Checker(proj, s2.footprint(cs).templates(cs, cfg.n_headings, cfg.levels))
           for n, s2 in (("low", LOW), ("tall", TALL))}  # fmt: skip
    low2, low2_r = _plan_case(fp2["low"], s, g, opt)
    tall2, _ = _plan_case(fp2["tall"], s, g, opt)
    # ... and a single-height 2D scan (a laser at 0.3 m)
    scan = cmap.projected(0.3, 0.3 + cs)
    fp_scan = {n: Checker(scan, s2.footprint(cs).templates(cs, cfg.n_headings, cfg.levels))
               for n, s2 in (("low", LOW), ("tall", TALL))}  # fmt: skip
    tall_scan, tall_scan_r = _plan_case(fp_scan["tall"], s, g, opt)
    if tall_scan_r.found:
        chk = checkers["tall"].check_path(tall_scan_r.path(), thr)
        tall_scan["collides_in_3d"] = not chk.collision_free
        tall_scan["max_probability_3d"] = chk.max_probability
    low2_ok = low2["found"] and low2["under_table"]
    tall2_ok = tall2["found"] and not tall2["under_table"]
    result["footprint_2d_wrong"] = bool(not low2_ok or not tall2_ok)
    result["table_plans"] = {
        "low_3d": low, "tall_3d": tall, "low_2d_projected": low2, "tall_2d_projected": tall2,
        "tall_2d_scan_0p3m": tall_scan,
    }  # fmt: skip
    result["footprint_2d_scan_wrong"] = bool(
        tall_scan["found"] and tall_scan.get("collides_in_3d", False)
    )

    # ---------------------------------------------------------------- plan timing
    times = [low["ms"], tall["ms"]]
    prng = np.random.default_rng(cfg.seed + 1)
    random_plans = []
    for n in ("low", "tall"):
        ch = checkers[n]
        pts = office.random_free_poses(ch, 2 * cfg.random_plans, prng, thr)
        for q in range(cfg.random_plans):
            case, _ = _plan_case(ch, pts[2 * q], pts[2 * q + 1], opt)
            times.append(case["ms"])
            random_plans.append({"robot": n, "found": case["found"], "ms": round(case["ms"], 2),
                                 "expanded": case["expanded"], "length_m": case["length_m"]})  # fmt: skip
    result["plan_ms_median"] = float(np.median(times))
    result["plan_ms_max"] = float(np.max(times))
    result["plans_timed"] = len(times)
    result["random_plans"] = random_plans

    # ---------------------------------------------------------------- the ray-built map
    if "rays" in maps:
        rm = maps["rays"]
        rcm = CollisionMap(rm.probability, rm.spec, unknown_prior=cfg.unknown_prior,
                           unknown=rm.unknown)  # fmt: skip
        rl, _ = _plan_case(Checker(rcm, robots["low"]), s, g, opt)
        rt, _ = _plan_case(Checker(rcm, robots["tall"]), s, g, opt)
        result["ray_map"] = {
            "unknown_fraction": rcm.unknown_fraction,
            "under_table_ok": bool(rl["found"] and rl["under_table"]),
            "tall_robot_ok": bool(rt["found"] and not rt["under_table"]),
            "low": rl, "tall": rt,
        }  # fmt: skip
    result["eval_s"] = time.perf_counter() - t_all
    result["_plans"] = {"low": low_r, "tall": tall_r, "low_2d": low2_r}
    return result


# ---------------------------------------------------------------------- bench


@dataclass
class BenchConfig:
    paths: int = 200
    length_m: float = 3.0
    seed: int = 0
    threshold: float = 0.5
    repeats: int = 3


def octree_from_cells(cells: np.ndarray, spec) -> object:
    """An fcl.OcTree holding exactly the given cells (octomap keys aligned with the grid)."""
    import fcl
    import pyoctomap

    tree = pyoctomap.OcTree(spec.cell_size)
    centres = np.asarray(spec.origin) + (cells + 0.5) * spec.cell_size
    tree.updateNodes(np.ascontiguousarray(centres, dtype=np.float64), True)
    import os
    import tempfile

    fd, name = tempfile.mkstemp(suffix=".bt")
    os.close(fd)
    try:
        tree.writeBinary(name)
        with open(name, "rb") as f:
            data = f.read()
    finally:
        os.unlink(name)
    raw = data.split(b"data\n", 1)[1]
    return fcl.OcTree(spec.cell_size, np.frombuffer(raw, np.int8).tolist()), tree


def run_bench(cfg: BenchConfig | None = None) -> dict:
    import fcl

    cfg = cfg or BenchConfig()
    truth = office.truth_map()
    spec = truth.spec
    cs = spec.cell_size
    # unknown cells count as free here, so both checkers see exactly the occupied cells
    cmap = CollisionMap(truth.probability, spec, unknown_prior=0.0, unknown=truth.unknown)
    occupied = np.argwhere((truth.probability >= 0.5) & ~truth.unknown)
    t0 = time.perf_counter()
    shape = RobotShape.box(0.5, 0.5, 1.2, clearance=0.05, name="box")
    checker = Checker(cmap, shape.templates(cs))
    prep_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    octree, _ = octree_from_cells(occupied, spec)
    octree_s = time.perf_counter() - t0
    rng = np.random.default_rng(cfg.seed)
    lo, hi = spec.min_corner[:2] + 0.05, spec.max_corner[:2] - 0.05
    paths = []
    while len(paths) < cfg.paths:
        x, y, th = (
            rng.uniform(lo[0], hi[0]),
            rng.uniform(lo[1], hi[1]),
            rng.uniform(-math.pi, math.pi),
        )
        ex, ey = x + cfg.length_m * math.cos(th), y + cfg.length_m * math.sin(th)
        if lo[0] <= ex < hi[0] and lo[1] <= ey < hi[1]:
            paths.append(Path((x, y, th), [Line((ex, ey, th))]))
    poses = [checker.sample(p)[0] for p in paths]
    # warm
    checker.check_path(paths[0], cfg.threshold)
    ours_best = math.inf
    ours = []
    for _ in range(cfg.repeats):
        t0 = time.perf_counter()
        ours = [checker.check_path(p, cfg.threshold) for p in paths]
        ours_best = min(ours_best, time.perf_counter() - t0)
    box = fcl.CollisionObject(fcl.Box(0.5, 0.5, 1.2), fcl.Transform())
    tree_obj = fcl.CollisionObject(octree, fcl.Transform())
    req = fcl.CollisionRequest()
    fcl_best = math.inf
    fcl_hits = []
    zc = cmap.ground_z + 0.05 + 0.6
    # rotations and translations prepared outside the timed loop: FCL is timed on setTransform
    # and collide only
    frames = []
    for ps in poses:
        c, s = np.cos(ps[:, 2]), np.sin(ps[:, 2])
        R = np.zeros((len(ps), 3, 3))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        T = np.column_stack([ps[:, 0], ps[:, 1], np.full(len(ps), zc)])
        frames.append((R, T))
    for _ in range(cfg.repeats):
        fcl_hits = []
        t0 = time.perf_counter()
        for R, T in frames:
            hits = np.zeros(len(T), dtype=bool)
            for q in range(len(T)):
                box.setTransform(fcl.Transform(R[q], T[q]))
                hits[q] = fcl.collide(box, tree_obj, req, fcl.CollisionResult()) > 0
            fcl_hits.append(hits)
        fcl_best = min(fcl_best, time.perf_counter() - t0)
    ours_conf = np.concatenate([r.conflict for r in ours])
    fcl_conf = np.concatenate(fcl_hits)
    n_poses = int(sum(len(p) for p in poses))
    path_ours = np.array([not r.collision_free for r in ours])
    path_fcl = np.array([h.any() for h in fcl_hits])
    return {
        "config": asdict(cfg),
        "robot": "box 0.5 x 0.5 x 1.2 m (0.05 m ground clearance)",
        "map": f"office ground truth, {spec.dims} cells of {cs} m, {len(occupied)} occupied",
        "poses": n_poses,
        "poses_per_path": n_poses / cfg.paths,
        "our_ms_per_path": ours_best / cfg.paths * 1e3,
        "fcl_ms_per_path": fcl_best / cfg.paths * 1e3,
        "speedup": fcl_best / ours_best,
        "pose_agreement": float((ours_conf == fcl_conf).mean()),
        "path_agreement": float((path_ours == path_fcl).mean()),
        "paths_in_collision_ours": int(path_ours.sum()),
        "paths_in_collision_fcl": int(path_fcl.sum()),
        "our_prep_s": prep_s,
        "fcl_octree_build_s": octree_s,
    }
