"""`stereogrid demo` (`make demo`): the synthetic office mapped by the real services over the bus.

The demo runs the graph file deploy/local.json5 (deploy/local_fisheye.json5 with --fisheye) as it
is: its services, commands and settings; a run changes only what `RUN_SETTINGS` lists (the
frames to send and their rate, where the MCAP goes) and runs on its own router port, with its
rerun files under --out. The runtime's graph Supervisor starts the graph's camera, stereo, grid and recorder as
separate processes on a zenoh router on loopback. The camera renders the office's stereo pairs,
stereo turns them into weighted 3D hypotheses, grid throws the evidence rays into a 3D evidence
grid and publishes snapshots, the recorder writes the bus to MCAP, and every process logs its stage
into one rerun recording (one recording id; the per-process .rrd files are merged at the end, with
the default blueprint). The demo then scores the grid the services built against the office's
exact ground truth and prints where everything is.

`--fisheye`: the office through a raw fisheye rig. The calibrate service starts first and calibrates
the rig from the flatfish target (rendered through the rig's lenses) over its procedure; the camera's
frames are taken under that calibration, stereo rectifies with it and grid's model uses it.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from stereogrid.runtime import recording
from stereogrid.runtime.mcap_log import read_bus_log
from stereogrid.runtime.recording import RecordingConfig

# Every stage of every service, under the documented paths (checked in the merged recording).
EXPECTED_PATHS = (
    "/world/rig",
    "/world/rig/left/image",
    "/world/rig/right/image",
    "/world/rig/left/features",
    "/world/evidence",
    "/world/grid/occupied",
    "/world/truth/occupied",
    "/stats/camera/processed",
    "/stats/stereo/features",
    "/stats/stereo/match_ms",
    "/stats/grid/occupied_cells",
    "/stats/recorder/received",
)


def _grid_from_snapshot(msg):
    from stereogrid.grid import EvidenceGrid
    from stereogrid.messages.grid import msg_to_snapshot

    snap = msg_to_snapshot(msg)
    grid = EvidenceGrid(snap.region_spec)
    grid.data[...] = snap.evidence
    grid.updates = snap.updates
    return grid


def _stage_ms(statuses: dict) -> dict[str, float]:
    """ms per pair of each stage as its service reports it (p50 over its recent pairs)."""
    out = {}
    cam = statuses.get("camera")
    if cam is not None:
        out["camera (render + publish)"] = cam.latency_ms_p50
    st = statuses.get("stereo")
    if st is not None:
        out["stereo (received -> evidence out)"] = st.latency_ms_p50
        if "match_ms" in st.metrics:
            out["  of which match (last pair)"] = st.metrics["match_ms"]
    gr = statuses.get("grid")
    if gr is not None:
        # a pair's evidence comes in parts: the grid throws the first ones while stereo matches
        out["grid (last part received -> pair in)"] = gr.latency_ms_p50
        if "insert_ms" in gr.metrics:
            out["  rays of all parts (last pair)"] = gr.metrics["insert_ms"]
    return out


GRAPH = Path("deploy/local.json5")
FISHEYE_GRAPH = Path("deploy/local_fisheye.json5")
# What a demo run sets over the graph file, per service (the rest is the file's).
RUN_SETTINGS = {"camera": ("count", "rate_hz"), "recorder": ("output",)}


def run_configs(graph, frames: int, rate_hz: float) -> dict[str, dict]:
    """Each service's config as the demo runs the graph: the file's, with the frames to send and
    their rate (the recorder's output is the run's, set by bus_run.local_graph)."""
    configs = {s.id: dict(s.config) for s in graph.services}
    configs["camera"].update(count=frames, rate_hz=rate_hz)
    return configs


def graph_settings(graph) -> dict:
    """Each service's resolved settings (as `stereogrid validate` resolves them)."""
    from stereogrid.cli.main import service_settings

    return {s.id: service_settings(s) for s in graph.services}


FLATFISH_DISTANCE_M = 2.0  # the spot target's distance from the rig in the fisheye variant


def _fisheye_prepare(office, configs: dict, held: dict):
    """The fisheye variant's calibration step, run once the calibrate service is alive: the flatfish
    spot target rendered through the rig's two raw lenses (what the robot's cameras would capture),
    sent to the calibrate procedure; the calibration it returns (and latches) is the one stereo
    rectifies with and grid's sensor model uses."""
    from stereogrid.camera.targets import render_spot_target_pair
    from stereogrid.messages import codec
    from stereogrid.pipeline import bus_run
    from stereogrid.runtime import keys
    from stereogrid.runtime.bus import RpcError, call
    from stereogrid.v1 import calibration_pb2

    rig = office.rig
    img_l, img_r, tl, tr = render_spot_target_pair(
        rig.left_model, rig.right_model, rig.baseline_m, FLATFISH_DISTANCE_M, aim=(0.2, 0.1), seed=0
    )
    configs["calibrate"]["spot_spacing_m"] = float(tl.spacing_m)  # the target this run renders
    hfov = float(np.degrees(2 * np.arctan(rig.width / (2 * rig.fx))))
    request = calibration_pb2.CalibrateRequest(
        target_images=[codec.image_to_msg(img_l), codec.image_to_msg(img_r)],
        target_kind="flatfish",
        target_distance_m=FLATFISH_DISTANCE_M,
        aim_points=[*tl.aim, *tr.aim],
        rectified_hfov_deg=hfov,
        rig_id=rig.rig_id,
    )

    def prepare(session) -> dict:
        t0 = time.monotonic()
        key = keys.procedure(bus_run.ROBOT, "calibrate", "calibrate")
        while True:
            asked = time.monotonic()
            try:
                msg = call(session, key, request, calibration_pb2.StereoCalibration, timeout=90.0)
                break
            except RpcError as exc:
                # an immediate "no reply": the node is alive but its procedure not yet routed
                if exc.code != "timeout" or time.monotonic() - asked > 5 or asked - t0 > 30:
                    raise
                time.sleep(0.2)
        held.update(calibration=msg, seconds=time.monotonic() - t0, hfov=hfov)
        grid_model = {
            **configs["grid"]["model"],
            "focal_px": float(msg.rectified.fx),
            "baseline_m": float(msg.baseline_m),
        }
        return {"camera": {"calibration_id": msg.calibration_id}, "grid": {"model": grid_model}}

    return prepare


def main(args: argparse.Namespace) -> int:
    from stereogrid.camera import open_source
    from stereogrid.pipeline import bus_run, record
    from stereogrid.pipeline.evaluate import score_map
    from stereogrid.runtime import graph

    if not getattr(args, "fisheye", False) and not getattr(args, "graph", None):
        from stereogrid.cli import deployment

        return deployment.demo_main(args)
    t_start = time.monotonic()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in (out / "demo.rrd", out / "bus.mcap"):
        stale.unlink(missing_ok=True)
    fisheye = bool(getattr(args, "fisheye", False))
    path = Path(getattr(args, "graph", None) or (FISHEYE_GRAPH if fisheye else GRAPH))
    try:
        shipped = graph.load(path)
        settings = graph_settings(shipped)
    except graph.GraphError as exc:
        print(f"problem: {exc}", file=sys.stderr)
        return 1
    camera, grid_cfg = settings["camera"], settings["grid"]
    thresholds = grid_cfg.thresholds
    scene = camera.source
    office = open_source(scene, seed=camera.seed)
    frames = max(1, min(int(args.frames), len(office)))
    spec = grid_cfg.spec()
    recording_id = recording.new_recording_id()

    print("stereogrid demo: the synthetic office (the 1996 report's set-up) mapped by the real")
    print("services over zenoh on loopback: camera -> stereo -> grid, with the recorder, each its")
    print("own process started by the graph supervisor; every stage logs into one rerun recording.")
    print(f"graph: {path}; grid: {spec.describe()}\n")

    # The demo's own part of the recording: the layout (blueprint) and a note on what it holds.
    rec = recording.open_recording(
        RecordingConfig(
            sink="file", path=str(out / "rerun" / "demo.rrd"), recording_id=recording_id
        )
    )
    record.send_blueprint(rec)

    configs = run_configs(shipped, frames, args_rate(args))
    prepare, held = None, {}
    if "calibrate" in configs:
        prepare = _fisheye_prepare(office, configs, held)

    # Compile (or load) the camera's kernels here while stereo and grid start up and compile
    # theirs, so that the camera process, started once they are up, finds them in the cache.
    import threading

    def warm_camera() -> None:
        small = open_source("sim:office", seed=0, width=32, height=24, frames=1)
        small[0]
        small.scene.ground_truth_grid((0.0, 0.0, 0.0), 0.5, (12, 12, 4))

    warm = threading.Thread(target=warm_camera, daemon=True)
    warm.start()

    from tqdm import tqdm

    bar = tqdm(total=frames, desc="pairs folded into the grid", unit="pair")

    def progress(done: int) -> None:
        bar.update(max(0, min(done, frames) - bar.n))

    from stereogrid.runtime.bus import RpcError

    try:
        run = bus_run.run_graph(
            out,
            configs,
            expected=frames,
            recording_id=recording_id,
            on_progress=progress,
            prepare=prepare,
            base=shipped,
        )
    except RpcError as exc:
        print(f"problem: the calibrate procedure failed: {exc}", file=sys.stderr)
        return 1
    finally:
        bar.close()
        if rec is not None:
            rec.flush()
            rec.disconnect()

    problems = []
    if run.snapshot is None:
        problems.append("no grid snapshot arrived")
    if run.sensings < frames:
        problems.append(
            f"the grid folded in {run.sensings} of {frames} pairs" + _losses(run.statuses)
        )
    if prepare is not None and "calibration" not in held:
        problems.append("the calibrate service returned no calibration")
    for service in configs:
        code = run.exit_codes.get(service)
        if code not in (0, None):
            problems.append(
                f"{service} exited with {code} (log: {out / 'run' / (service + '.log')})"
            )

    quality = counts = None
    if run.snapshot is not None:
        grid = _grid_from_snapshot(run.snapshot)
        counts = grid.counts(thresholds.occupied, thresholds.free)
        occ, free, vis = office.scene.ground_truth_grid(spec.origin, spec.cell_size, spec.dims)
        c = grid.classify(thresholds.occupied, thresholds.free)
        quality = score_map(c == 1, c == -1, occ, free, vis)
        grid.save(out / "map.sggrid")
        from stereogrid.grid import export

        export.export_slices(grid, out)
        export.export_ply(grid, out / "occupied.ply", thresholds.occupied)

    mcap_path = out / "bus.mcap"
    messages = list(read_bus_log(mcap_path)) if mcap_path.exists() else []
    by_key: dict[str, int] = {}
    for m in messages:
        by_key[m.key] = by_key.get(m.key, 0) + 1
    check = subprocess.run(
        [recording.rerun_cli(), "mcap", "check", str(mcap_path)], capture_output=True, text=True
    )
    merged = bus_run.merge_recordings(out, "demo.rrd")
    verify = recording.verify_rrd(merged)
    ids, paths = recording.rrd_contents(merged)
    missing = [p for p in EXPECTED_PATHS if p not in paths]
    if verify.returncode != 0:
        problems.append("rerun rrd verify failed: " + verify.stderr.strip()[:200])
    if len(ids) != 1:
        problems.append(f"the recording holds {len(ids)} recording ids, expected one")
    if missing:
        problems.append("missing from the recording: " + ", ".join(missing))
    elapsed = time.monotonic() - t_start

    def count(service: str, output: str) -> int:
        return by_key.get(f"sg/@v1/robot1/{service}/{output}", 0)

    print()
    print(
        f"services up           stereo, grid, recorder in {run.startup_s:.0f} s, then the camera "
        "(numba compiles the kernels on a first run; later runs load them)"
    )
    if "calibration" in held:
        cal, rig = held["calibration"], office.rig
        print(
            f"calibration           flatfish through the raw fisheye lenses in {held['seconds']:.1f} s "
            f"({cal.calibration_id}): rectified fx {cal.rectified.fx:.2f} px at "
            f"{held['hfov']:.0f} deg (truth {rig.fx:.2f}), baseline {cal.baseline_m * 1000:.1f} mm "
            f"(truth {rig.baseline_m * 1000:.1f})"
        )
    print(
        f"pairs                 {run.frames_published} published, {run.sensings} folded into the grid"
    )
    for name, ms in _stage_ms(run.statuses).items():
        print(f"  {name:34} {ms:7.1f} ms per pair")
    print(
        f"bus                   frame published -> grid updated p50 {run.latency_p50_ms:.0f} ms; "
        f"{run.pairs_per_s:.1f} pairs/s"
    )
    if counts is not None:
        print(
            f"cells                 occupied {counts['occupied']:,}, empty {counts['free']:,}, "
            f"unknown {counts['unknown']:,} (of {spec.n_cells:,})"
        )
    if quality is not None:
        print(
            f"map vs ground truth   F1 {quality['f1']:.3f} (precision {quality['precision']:.3f}, "
            f"recall {quality['recall']:.3f}; 1-cell tolerance, visible cells), "
            f"free-space accuracy {quality['free_acc']:.3f}"
        )
    print(
        f"recorded to MCAP      {len(messages)} messages: frames {count('camera', 'frames')}, "
        f"evidence {count('stereo', 'evidence')} (a pair in parts), grid snapshots {count('grid', 'snapshot')}; "
        f"rerun mcap check {'passed' if check.returncode == 0 and 'PROBLEM' not in check.stdout else 'FAILED'}"
    )
    print(
        f"rerun recording       {len(paths)} entity paths, one recording id: {len(ids) == 1}; "
        f"rrd verify {'passed' if verify.returncode == 0 else 'FAILED'}"
    )
    print(f"exit codes            {', '.join(f'{k} {v}' for k, v in run.exit_codes.items())}")
    print(f"took                  {elapsed:.1f} s\n")
    print("outputs:")
    print(f"  {merged}           open with:   rerun {merged}")
    print(f"  {mcap_path}           replay with: stereogrid replay {mcap_path}")
    print(
        f"  {out / 'map.sggrid'}         export:      stereogrid grid-export {out / 'map.sggrid'}"
    )
    print(f"  {out}/slices_[xyz].png, {out / 'occupied.ply'}")
    print(f"  {out / 'run'}/*.log, *.config.json  each service's log and resolved config")
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    return 1 if problems else 0


def _losses(statuses: dict) -> str:
    """Where pairs went missing, from each service's last status: its drops and rejections."""
    told = []
    for service, st in statuses.items():
        if st.dropped or st.rejected:
            why = f"; last error: {st.last_error}" if st.last_error else ""
            told.append(f"{service} dropped {st.dropped}, rejected {st.rejected}{why}")
    return " (" + "; ".join(told) + ")" if told else " (no service counted a drop or a rejection)"


def args_rate(args: argparse.Namespace) -> float:
    """Camera pace: frames per second (0 = as fast as the pipeline takes them)."""
    return float(getattr(args, "rate", 0.0) or 2.0)
