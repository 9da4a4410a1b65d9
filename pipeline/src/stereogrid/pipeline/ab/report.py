"""The A/B report: figures per variant, the grid-level diff, the determinism check, and the files
(report.json, report.md, PNG plots drawn with OpenCV, one rerun recording of every variant side
by side)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import cv2
import numpy as np

from stereogrid.pipeline.evaluate import score_map

from .log import RecordedRun, Truth
from .replay import VariantRun

STAGE_NAMES = ("stereo", "grid", "localize", "total")
COLOURS = [(200, 90, 30), (40, 130, 230), (60, 170, 60), (150, 60, 170), (30, 30, 200)]  # BGR


# ---------------------------------------------------------------- scoring
def classify_units(grid_config: dict, scale: float) -> tuple[float, float]:
    """(occupied at or above, free at or below) in evidence units, from a grid config's
    probability thresholds (the grid's defaults where it gives none)."""
    from stereogrid.grid import Thresholds

    t = grid_config.get("thresholds") or {}
    occ = float(t.get("occupied", Thresholds.occupied))
    free = float(t.get("free", Thresholds.free))
    Thresholds(occ, free)
    return math.log(occ / (1 - occ)) * scale, math.log(free / (1 - free)) * scale


def classes(evidence: np.ndarray, units: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    return evidence >= units[0], evidence <= units[1]


def scorer(truth: Truth | None, grid_config: dict):
    """score(evidence, scale, classify_units) -> (quality or None, occupied cells)."""

    def score(evidence, scale, units):
        units = units or classify_units(grid_config, scale)
        occ, free = classes(evidence, units)
        cells = np.argwhere(occ).astype(np.int16)
        if truth is None or evidence.shape != truth.occupied.shape:
            return None, cells
        q = score_map(occ, free, truth.occupied, truth.free, truth.visible)
        return q, cells

    return score


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation angle error deg)."""
    from stereogrid.geometry import rotation_angle

    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return dt, math.degrees(rotation_angle(T_est[:3, :3] @ T_true[:3, :3].T))


def pose_errors(run: VariantRun, log: RecordedRun) -> dict | None:
    """Localize's estimates against the log's recorded truth (camera/truth_pose), per frame and
    p50 / max, beside the odometry's own error (the estimate's prior); None without localize."""
    if "localize" not in run.stages:
        return None
    per, est_t, est_r, odo_t, odo_r = [], [], [], [], []
    for r in run.frames:
        truth = log.truth_poses.get(r.stamp_ns)
        row = {"index": r.index, "estimated": r.estimate is not None, "t_cm": None,
               "rot_deg": None, "odometry_t_cm": None}  # fmt: skip
        if truth is not None and r.estimate is not None:
            dt, dr = _pose_error(r.estimate, truth[1])
            ot, orot = _pose_error(r.prior, truth[1])
            row.update(t_cm=dt * 100, rot_deg=dr, odometry_t_cm=ot * 100, odometry_rot_deg=orot)
            est_t.append(dt * 100)
            est_r.append(dr)
            odo_t.append(ot * 100)
            odo_r.append(orot)
        per.append(row)
    return {
        "truth": "camera/truth_pose" if log.truth_poses else None,
        "frames": len(run.frames),
        "estimated": sum(r.estimate is not None for r in run.frames),
        "scored": len(est_t),
        "t_cm_p50": _pct(est_t, 50), "t_cm_max": max(est_t, default=None),
        "rot_deg_p50": _pct(est_r, 50), "rot_deg_max": max(est_r, default=None),
        "odometry_t_cm_p50": _pct(odo_t, 50), "odometry_t_cm_max": max(odo_t, default=None),
        "odometry_rot_deg_p50": _pct(odo_r, 50),
        "odometry_rot_deg_max": max(odo_r, default=None),
        "per_frame": per,
    }  # fmt: skip


def variant_figures(run: VariantRun, log: RecordedRun, frames_wanted: int) -> dict:
    recs = run.frames
    latency = {}
    for stage in (*run.stages, "total"):
        vals = [v for r in recs if (v := r.ms(stage)) is not None]
        latency[stage] = {"p50": _pct(vals, 50), "p99": _pct(vals, 99), "n": len(vals)}
    delivered = sum(r.delivered for r in recs)
    services = {}
    for sid in run.stages:
        st = run.statuses.get(sid, {})
        services[sid] = {k: st.get(k) for k in ("received", "processed", "dropped", "rejected")}
        services[sid]["cpu_s"] = run.cpu_s.get(sid)
        services[sid]["command"] = " ".join(run.commands.get(sid, []))
        services[sid]["exit_code"] = run.exit_codes.get(sid)
    drops = sum((s.get("dropped") or 0) for s in services.values())
    parts = sum(r.parts for r in recs)
    # every input delivered: an update per input (and a pose per pair, with localize), nothing
    # dropped or rejected on the way, and stereo (when it ran) received each frame once
    rejected = sum((s.get("rejected") or 0) for s in services.values())
    posed = sum(r.pose_s is not None for r in recs)
    lockstep_ok = (
        delivered == frames_wanted == len(recs)
        and ("localize" not in run.stages or posed == frames_wanted)
        and drops == 0
        and rejected == 0
        and all(run.statuses.get(s) for s in run.stages)
        and ("stereo" not in run.stages or run.statuses["stereo"].get("received") == frames_wanted)
    )
    last = recs[-1].quality if recs and recs[-1].quality else None
    return {
        "impls": {s: run.variant.impl(s) for s in run.stages},
        "robot": run.robot,
        "latency_ms": latency,
        "cpu_s": {s: run.cpu_s.get(s) for s in run.stages},
        "cpu_s_total": float(sum(v for v in run.cpu_s.values() if v is not None)),
        "grid_fetch_cpu_s": run.fetch_cpu_s,  # serving the driver's fetches, not in cpu_s
        "messages": {
            "inputs_put": run.inputs_put,
            "resent": run.resent,
            "evidence_parts": parts,
            "grid_updates": delivered,
            "poses": posed,
            "frames": len(recs),
        },
        "services": services,
        "lockstep": {
            "frames": frames_wanted,
            "delivered": delivered,
            "dropped": drops,
            "rejected": rejected,
            "ok": bool(lockstep_ok),
        },
        "quality": None
        if last is None
        else {
            k: last[k]
            for k in (
                "f1",
                "precision",
                "recall",
                "free_acc",
                "free_coverage",
                "occupied_cells",
                "truth_occupied_cells",
            )
        },
        "f1": None if last is None else last["f1"],
        "free_acc": None if last is None else last["free_acc"],
        "pose_error": pose_errors(run, log),
        "classified_by": "the grid's own rule (its NodeStatus)"
        if run.classify_units
        else "the graph's grid thresholds",
        "per_frame": [
            {
                "index": r.index,
                "stamp_ns": r.stamp_ns,
                "parts": r.parts,
                **{f"{s}_ms": r.ms(s) for s in (*run.stages, "total")},
                "f1": r.quality["f1"] if r.quality else None,
                "free_acc": r.quality["free_acc"] if r.quality else None,
                **(
                    {"pose_t_cm": p["t_cm"], "pose_rot_deg": p["rot_deg"]}
                    if (p := _pose_row(run, log, r.index))
                    else {}
                ),
            }
            for r in recs
        ],
        "startup_s": run.startup_s,
        "replay_s": run.replay_s,
    }


def _pose_row(run: VariantRun, log: RecordedRun, index: int) -> dict | None:
    if "localize" not in run.stages:
        return None
    r = run.frames[index]
    truth = log.truth_poses.get(r.stamp_ns)
    if truth is None or r.estimate is None:
        return {"t_cm": None, "rot_deg": None}
    dt, dr = _pose_error(r.estimate, truth[1])
    return {"t_cm": dt * 100, "rot_deg": dr}


# ---------------------------------------------------------------- determinism
def determinism(first: VariantRun, again: VariantRun) -> dict:
    """Whether two runs of one variant gave identical outputs: every frame's evidence parts,
    every GridUpdate (its insert time and publish time aside) and the final grid."""
    mismatch = None
    n = min(len(first.frames), len(again.frames))
    if len(first.frames) != len(again.frames):
        mismatch = f"{len(first.frames)} frames against {len(again.frames)}"
    for a, b in zip(first.frames, again.frames, strict=False):
        if mismatch:
            break
        if a.parts != b.parts or a.evidence_digest != b.evidence_digest:
            mismatch = f"frame {a.index}: the evidence differs ({a.parts} parts against {b.parts})"
        elif a.update_digest != b.update_digest:
            mismatch = f"frame {a.index}: the GridUpdate differs"
        elif a.pose_digest != b.pose_digest:
            mismatch = f"frame {a.index}: the PoseEstimate differs"
        elif not a.delivered or not b.delivered:
            mismatch = f"frame {a.index}: no output in one of the runs"
    if mismatch is None and first.snapshot_digest != again.snapshot_digest:
        cells = 0
        if first.evidence is not None and again.evidence is not None:
            cells = int((first.evidence != again.evidence).sum())
        mismatch = f"the final grids differ in {cells} cells"
    return {
        "variant": first.variant.label,
        "robots": [first.robot, again.robot],
        "frames_compared": n,
        "deterministic": mismatch is None and n > 0,
        "mismatch": mismatch,
        "snapshot_sha256": first.snapshot_digest,
    }


# ---------------------------------------------------------------- grid diff
def grid_diff(a: VariantRun, b: VariantRun, units_a, units_b, path: Path, slices: int = 4) -> dict:
    """Cells occupied in one map and free in the other, counted, and z-slice images of the
    slices where they disagree most (red: occupied in a, free in b; blue: free in a, occupied in
    b; dark: occupied in both; light: free in both)."""
    occ_a, free_a = classes(a.evidence, units_a)
    occ_b, free_b = classes(b.evidence, units_b)
    ab, ba = occ_a & free_b, free_a & occ_b
    per_z = (ab | ba).sum(axis=(0, 1))
    zs = sorted(int(z) for z in np.argsort(per_z)[::-1][:slices]) if per_z.any() else []
    tiles = []
    scale = max(1, 384 // max(a.evidence.shape[:2]))
    for z in zs:
        img = np.full((*a.evidence.shape[:2], 3), 128, np.uint8)
        img[free_a[:, :, z] & free_b[:, :, z]] = (225, 225, 225)
        img[occ_a[:, :, z] & occ_b[:, :, z]] = (40, 40, 40)
        img[ab[:, :, z]] = (30, 30, 220)
        img[ba[:, :, z]] = (220, 90, 30)
        img = np.flipud(np.transpose(img, (1, 0, 2)))  # x right, y up
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        img = cv2.copyMakeBorder(img, 26, 4, 4, 4, cv2.BORDER_CONSTANT, value=(255, 255, 255))
        cv2.putText(img, f"z={z}: {int(ab[:, :, z].sum())} red, {int(ba[:, :, z].sum())} blue",
                    (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
        tiles.append(img)
    if tiles:
        cv2.imwrite(str(path), np.hstack(tiles))
    return {
        "against": a.variant.label,
        "occupied_in_a_free_in_b": int(ab.sum()),
        "free_in_a_occupied_in_b": int(ba.sum()),
        "occupied_in_both": int((occ_a & occ_b).sum()),
        "slices_z": zs,
        "image": path.name if tiles else None,
    }


# ---------------------------------------------------------------- plots (OpenCV)
def line_plot(path: Path, title: str, ylabel: str, series: dict[str, list[float | None]],
              width: int = 820, height: int = 360) -> None:  # fmt: skip
    """A line chart of per-frame values, one line per series, drawn with OpenCV."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 40, 45
    vals = [v for s in series.values() for v in s if v is not None and math.isfinite(v)]
    n = max((len(s) for s in series.values()), default=1)
    lo, hi = (min(vals), max(vals)) if vals else (0.0, 1.0)
    lo = min(lo, 0.0)
    hi = hi if hi > lo else lo + 1.0
    hi += 0.05 * (hi - lo)

    def xy(i, v):
        x = left + (i / max(1, n - 1)) * (width - left - right)
        y = top + (1 - (v - lo) / (hi - lo)) * (height - top - bottom)
        return round(x), round(y)

    cv2.rectangle(img, (left, top), (width - right, height - bottom), (0, 0, 0), 1)
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        _, y = xy(0, v)
        cv2.line(img, (left - 4, y), (width - right, y), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.3g}", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for i in range(n):
        x, _ = xy(i, lo)
        cv2.putText(img, str(i), (x - 4, height - bottom + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1)  # fmt: skip
    cv2.putText(img, title, (left, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"frame  ({ylabel})", (left, height - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (0, 0, 0), 1)  # fmt: skip
    for j, (name, s) in enumerate(series.items()):
        colour = COLOURS[j % len(COLOURS)]
        pts = [xy(i, v) for i, v in enumerate(s) if v is not None and math.isfinite(v)]
        for p, q in itertools.pairwise(pts):
            cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, colour, -1, cv2.LINE_AA)
        ly = top + 16 + 16 * j
        cv2.line(img, (width - right - 230, ly - 4), (width - right - 210, ly - 4), colour, 2)
        cv2.putText(img, name, (width - right - 205, ly), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    cv2.imwrite(str(path), img)


def plots(out: Path, figures: dict) -> list[str]:
    files = []
    variants = figures["variants"]
    for stage in (*figures["stages"], "total"):
        name = f"latency_{stage}.png"
        line_plot(out / name, f"{stage} latency per frame" if stage != "total"
                  else "input put -> grid updated, per frame", "ms",
                  {f"{k}: {_impls(v)}": [f.get(f"{stage}_ms") for f in v["per_frame"]]
                   for k, v in variants.items()})  # fmt: skip
        files.append(name)
    if any(v["f1"] is not None for v in variants.values()):
        for metric in ("f1", "free_acc"):
            name = f"quality_{metric}.png"
            line_plot(out / name, f"map {metric} against the recorded truth, after each frame",
                      metric, {f"{k}: {_impls(v)}": [f[metric] for f in v["per_frame"]]
                               for k, v in variants.items()})  # fmt: skip
            files.append(name)
    if any((v.get("pose_error") or {}).get("scored") for v in variants.values()):
        name = "quality_pose_error.png"
        line_plot(out / name, "localize: translation error against the recorded truth, per frame",
                  "cm", {f"{k}: {_impls(v)}": [f.get("pose_t_cm") for f in v["per_frame"]]
                         for k, v in variants.items()})  # fmt: skip
        files.append(name)
    return files


def _impls(v: dict) -> str:
    return ", ".join(f"{s}={i}" for s, i in v["impls"].items())


# ---------------------------------------------------------------- rerun
def write_rerun(path: Path, runs: list[VariantRun], truth: Truth | None,
                truth_poses: dict | None = None) -> None:  # fmt: skip
    """One recording: each variant's map after every frame under /{label}/world/grid/occupied,
    its latencies and scores under /{label}/stats, the truth under /{label}/world/truth; with
    localize, its estimated path under /{label}/world/localize/path (the true one beside it) and
    the translation error under /{label}/stats/pose_error_cm; a blueprint with one 3D column per
    variant and their curves below."""
    import rerun as rr
    import rerun.blueprint as rrb

    from stereogrid.runtime.recording import APPLICATION_ID, new_recording_id

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=new_recording_id())
    labels = [r.variant.label for r in runs]
    bp = rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                *(
                    rrb.Spatial3DView(
                        name=f"{r.variant.label}: {r.variant.describe()}",
                        origin=f"/{r.variant.label}/world",
                    )
                    for r in runs
                )
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    name="latency (ms)", contents=[f"/{lab}/stats/latency_ms/**" for lab in labels]
                ),
                rrb.TimeSeriesView(name="map F1", contents=[f"/{lab}/stats/f1" for lab in labels]),
                *(
                    [
                        rrb.TimeSeriesView(
                            name="pose error (cm)",
                            contents=[f"/{lab}/stats/pose_error_cm" for lab in labels],
                        )
                    ]
                    if any("localize" in r.stages for r in runs)
                    else []
                ),
            ),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )
    rec.save(str(path), default_blueprint=bp)
    for run in runs:
        lab = run.variant.label
        cell = run.spec.cell_size if run.spec is not None else 0.05
        origin = np.asarray(run.spec.origin) if run.spec is not None else np.zeros(3)
        if truth is not None:
            idx = np.argwhere(truth.occupied & truth.visible)
            rec.log(f"{lab}/world/truth/occupied",
                    rr.Points3D(origin + (idx + 0.5) * cell, radii=cell * 0.15,
                                colors=(120, 200, 120)), static=True)  # fmt: skip
        path_est, path_true = [], []
        for r in run.frames:
            rec.set_time("frame", sequence=r.index)
            if r.estimate is not None:
                path_est.append(r.estimate[:3, 3])
                rec.log(f"{lab}/world/localize/path", rr.LineStrips3D(
                    [np.asarray(path_est)], colors=COLOURS[labels.index(lab) % len(COLOURS)][::-1]))  # fmt: skip
                t = (truth_poses or {}).get(r.stamp_ns)
                if t is not None:
                    path_true.append(t[1][:3, 3])
                    rec.log(f"{lab}/world/localize/truth", rr.LineStrips3D(
                        [np.asarray(path_true)], colors=(120, 200, 120)))  # fmt: skip
                    err = float(np.linalg.norm(r.estimate[:3, 3] - t[1][:3, 3])) * 100
                    rec.log(f"{lab}/stats/pose_error_cm", rr.Scalars(err))
            rec.set_time("capture_time", timestamp=np.datetime64(int(r.stamp_ns), "ns"))
            if r.cells is not None:
                rec.log(f"{lab}/world/grid/occupied", rr.Boxes3D(
                    centers=(origin + (r.cells + 0.5) * cell).astype(np.float32),
                    half_sizes=np.full((len(r.cells), 3), cell / 2, np.float32),
                    colors=COLOURS[labels.index(lab) % len(COLOURS)][::-1]))  # fmt: skip
            for stage in (*run.stages, "total"):
                v = r.ms(stage)
                if v is not None:
                    rec.log(f"{lab}/stats/latency_ms/{stage}", rr.Scalars(v))
            if r.quality:
                rec.log(f"{lab}/stats/f1", rr.Scalars(r.quality["f1"]))
    rec.flush()
    rr.disconnect(recording=rec)


# ---------------------------------------------------------------- report.md
def markdown(figures: dict) -> str:
    v = figures["variants"]
    lines = [
        "# A/B replay",
        "",
        f"Log `{figures['log']}` (robot {figures['robot']}): {figures['frames']} inputs replayed "
        f"in lock-step through {', '.join(figures['stages'])}"
        + (f"; {figures['replayed_from_log']} from the log." if figures.get("replayed_from_log") else "."),
        f"Settings from `{figures['graph']}`. Run time {figures['run_s']:.1f} s.",
        "",
        "| variant | implementations | F1 | free acc | " + " | ".join(
            f"{s} p50 / p99 ms" for s in (*figures["stages"], "total")) + " | CPU s | in / out / drops | lock-step |",
        "|---|---|---|---|" + "---|" * (len(figures["stages"]) + 1) + "---|---|---|",
    ]  # fmt: skip
    for k, f in v.items():
        lat = " | ".join(_pp(f["latency_ms"][s]) for s in (*figures["stages"], "total"))
        m, ls = f["messages"], f["lockstep"]
        lines.append(
            f"| {k} | {_impls(f)} | {_num(f['f1'])} | {_num(f['free_acc'])} | {lat} | "
            f"{f['cpu_s_total']:.2f} | {m['inputs_put']} / {m['grid_updates']} / {ls['dropped']} | "
            f"{'ok' if ls['ok'] else 'NOT OK'} ({ls['delivered']} of {ls['frames']}) |"
        )
    if figures.get("heldout"):
        h = figures["heldout"]
        lines += ["", "## Held-out image agreement", "",
                  f"Every {h['every']}th frame ({len(h['frames'])}: {h['frames']}) left out of the "
                  f"replay; their OpenCV SGBM points ({h['points']}, disparities "
                  f"{h['disparity_range'][0]}-{h['disparity_range'][1]} px, out to "
                  f"{h['max_range_m']:g} m) at the frames' poses against each final map, scored "
                  "as `stereogrid eval heldout` scores them (hit: in or next to an occupied "
                  "cell; contradict: in a cell called empty).", "",
                  "| variant | implementations | hit | contradict | points in the grid |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for k, f in v.items():
            ho = f.get("heldout")
            if ho:
                lines.append(f"| {k} | {_impls(f)} | {ho['hit']:.3f} | {ho['contradict']:.3f} | "
                             f"{ho['points']} |")  # fmt: skip
    if any(f.get("pose_error") for f in v.values()):
        lines += ["", "## Pose error against the recorded truth", "",
                  "| variant | implementations | estimated | translation p50 / max cm | "
                  "rotation p50 / max deg | odometry p50 / max cm |", "|---|---|---|---|---|---|"]  # fmt: skip
        for k, f in v.items():
            pe = f.get("pose_error")
            if not pe:
                continue
            lines.append(
                f"| {k} | {_impls(f)} | {pe['estimated']} of {pe['frames']} | "
                f"{_num(pe['t_cm_p50'], 2)} / {_num(pe['t_cm_max'], 2)} | "
                f"{_num(pe['rot_deg_p50'], 2)} / {_num(pe['rot_deg_max'], 2)} | "
                f"{_num(pe['odometry_t_cm_p50'], 2)} / {_num(pe['odometry_t_cm_max'], 2)} |"
            )
    if any(f.get("plan") for f in v.values()):
        lines += ["", "## The route planned again on each final map", "",
                  "Each leg of the replayed route (a pair's pose to the next) planned on the "
                  "final map, the robot's body carved free along the route, with the graph's "
                  "planner settings; each planned path's swept volume checked against the truth "
                  "grid (clearance: how far the robot's box could grow on every side with no "
                  "path meeting a truly occupied cell).", "",
                  "| variant | implementations | legs planned | length m (driven) | clearance m | "
                  "meeting an obstacle | why not |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for k, f in v.items():
            pl = f.get("plan") or {}
            why = "; ".join(f"{n}x {r}" for r, n in (pl.get("why_not") or {}).items())
            lines.append(
                f"| {k} | {_impls(f)} | {pl.get('found', 0)} of {pl.get('legs', 0)} | "
                f"{_num(pl.get('length_m'), 2)} ({_num(pl.get('driven_m'), 2)}) | "
                f"{_num(pl.get('clearance_m'), 2)} | {pl.get('meeting_obstacles', '-')} | {why} |"
            )
    lines += ["", "Per service (NodeStatus at the end; CPU during the replay, the grid's without "
              "serving the driver's whole-grid fetches for scoring):", "",
              "| variant | service | command | received | processed | dropped | rejected | CPU s |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for k, f in v.items():
        for sid, s in f["services"].items():
            lines.append(f"| {k} | {sid} | `{s['command']}` | {s['received']} | {s['processed']} | "
                         f"{s['dropped']} | {s['rejected']} | {_num(s['cpu_s'], 2)} |")  # fmt: skip
    if figures.get("diff"):
        lines += ["", "## Where the maps disagree", ""]
        for k, d in figures["diff"].items():
            lines.append(
                f"- {d['against']} vs {k}: {d['occupied_in_a_free_in_b']} cells occupied in "
                f"{d['against']} and free in {k}, {d['free_in_a_occupied_in_b']} free in "
                f"{d['against']} and occupied in {k} ({d['occupied_in_both']} occupied in both)"
                + (f"; z slices {d['slices_z']}: ![diff]({d['image']})" if d["image"] else "")
            )
    det = figures.get("determinism")
    lines += ["", "## Determinism", ""]
    if det:
        lines.append(
            f"Variant {det['variant']} run twice ({', '.join(det['robots'])}): "
            + ("identical outputs" if det["deterministic"] else f"DIFFERENT: {det['mismatch']}")
            + f" over {det['frames_compared']} frames (evidence, grid updates, "
            + ("poses, " if "localize" in figures["stages"] else "")
            + "final grid)."
        )
    else:
        lines.append("Not checked (--no-determinism).")
    lines += ["", "## Files", ""] + [f"- `{p}`" for p in figures["files"]]
    if not any(f.get("pose_error") for f in v.values()):
        lines += ["", "Pose error: not measured (no localize service in the replayed chain)."]
    return "\n".join(lines) + "\n"


def _pp(d: dict) -> str:
    return f"{_num(d['p50'], 1)} / {_num(d['p99'], 1)}"


def _num(x, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def write(out: Path, figures: dict) -> None:
    (out / "report.json").write_text(json.dumps(figures, indent=2, sort_keys=True))
    (out / "report.md").write_text(markdown(figures))
