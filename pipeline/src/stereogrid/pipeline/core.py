"""camera -> stereo -> grid in one process: the same cores the services run, without the bus.

    mapper = Mapper(src.rig, spec, config)
    for pair in src:
        step = mapper.add_pair(pair)        # rectify, match, triangulate, throw the rays
    mapper.grid.counts(...)

Pure: numpy in, numpy out (no zenoh, rerun or protobuf); logging to rerun lives in record.py.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from stereogrid.camera import StereoPair
from stereogrid.geometry import GridSpec, StereoRig
from stereogrid.grid import EvidenceGrid, SensorModel
from stereogrid.pipeline.config import PipelineConfig
from stereogrid.stereo import MatchResult, Rectifier, match_pair, triangulate
from stereogrid.stereo.triangulate import Evidence3D

STAGES = ("rectify", "match", "triangulate", "grid")


class PipelineError(ValueError):
    """A source, pose or setting the pipeline cannot map with; the text says which and why."""


@dataclass
class Step:
    """What one stereo pair did: its stage times (ms), the stereo result and the evidence."""

    index: int
    stamp_ns: int
    T_world_rig: np.ndarray
    left: np.ndarray
    right: np.ndarray
    result: MatchResult
    evidence: Evidence3D
    rays: int
    ms: dict[str, float]

    @property
    def total_ms(self) -> float:
        return float(sum(self.ms.values()))


@dataclass
class MapRun:
    """A whole run: the grid, every step's timings and counts."""

    grid: EvidenceGrid
    spec: GridSpec
    steps: list[dict] = field(default_factory=list)
    render_ms: list[float] = field(default_factory=list)

    def ms_per_pair(self) -> dict[str, float]:
        """Median ms per pair of each stage, their total, and the source's (render / read)."""
        if not self.steps:
            return {}
        out = {s: float(np.median([st["ms"][s] for st in self.steps])) for s in STAGES}
        out["total"] = float(np.median([sum(st["ms"].values()) for st in self.steps]))
        if self.render_ms:
            out["source"] = float(np.median(self.render_ms))
        return out


def pose_of(pair: StereoPair, poses: str) -> np.ndarray:
    """The pose a pair is mapped with: odometry (what the robot believes), truth, or none (the
    identity: the map is in the rig frame, for sources without poses)."""
    if poses == "none":
        return np.eye(4)
    T = pair.T_world_rig if poses == "odometry" else pair.T_world_rig_truth
    if T is None:
        other = pair.T_world_rig_truth if poses == "odometry" else pair.T_world_rig
        hint = (
            f" (it has {'truth' if poses == 'odometry' else 'odometry'} poses)"
            if other is not None
            else ""
        )
        raise PipelineError(f"frame {pair.index} ({pair.name}) has no {poses} pose{hint}")
    return np.asarray(T, dtype=np.float64)


def sensor_model(rig: StereoRig, config: PipelineConfig) -> SensorModel:
    return config.model.for_rig(float(rig.fx), float(rig.baseline_m))


class Mapper:
    """One evidence grid fed pair by pair through the stereo and grid cores."""

    def __init__(self, rig: StereoRig, spec: GridSpec, config: PipelineConfig | None = None):
        config = config or PipelineConfig()
        config.validate()
        if not rig.metric:
            raise PipelineError(
                f"rig {rig.rig_id or '(unnamed)'} has no focal length or baseline "
                "(an uncalibrated source cannot be mapped)"
            )
        self.rig = rig
        self.spec = spec
        self.config = config
        self.model = sensor_model(rig, config)
        self.model.tables(spec.cell_size)  # build the patterns before the first pair
        if config.grid_kind == "sparse":
            from stereogrid.grid.sparse import SparseEvidenceGrid

            self.grid = SparseEvidenceGrid(spec, brick=config.grid_brick)
        else:
            self.grid = EvidenceGrid(spec)
        # the stereo node's rectifier: float32 grey, NaN where a rectified pixel has no source
        self.rectifier = Rectifier.from_rig(rig)

    def rectify(self, pair: StereoPair) -> tuple[np.ndarray, np.ndarray]:
        return self.rectifier.rectify(pair.left, pair.right)

    def add_pair(self, pair: StereoPair, T_world_rig: np.ndarray | None = None) -> Step:
        T = pose_of(pair, self.config.poses) if T_world_rig is None else T_world_rig
        t0 = time.perf_counter()
        left, right = self.rectify(pair)
        t1 = time.perf_counter()
        result = match_pair(left, right, self.rig, self.config.stereo, check_images=False)
        t2 = time.perf_counter()
        ev = triangulate(result, self.rig, T)
        t3 = time.perf_counter()
        stats = self.insert(ev)
        t4 = time.perf_counter()
        return Step(
            index=pair.index,
            stamp_ns=pair.stamp_ns,
            T_world_rig=T,
            left=left,
            right=right,
            result=result,
            evidence=ev,
            rays=stats.rays,
            ms={
                "rectify": (t1 - t0) * 1e3,
                "match": (t2 - t1) * 1e3,
                "triangulate": (t3 - t2) * 1e3,
                "grid": (t4 - t3) * 1e3,
            },
        )

    def insert(self, ev: Evidence3D):
        """Throw the evidence rays of one pair (both cameras, every hypothesis)."""
        return self.grid.insert_stereo(
            ev.left_origin,
            ev.right_origin,
            ev.endpoints,
            np.clip(ev.weight, 0.0, 1.0),
            ev.disparity,
            self.model,
            rays=self.config.rays,
            threads=self.config.threads,
        )

    def classes(self) -> np.ndarray:
        """int8 per cell: 1 occupied, -1 empty, 0 unknown, at the config's thresholds."""
        return self.grid.classify(self.config.thresholds.occupied, self.config.thresholds.free)

    def counts(self) -> dict[str, int]:
        return self.grid.counts(self.config.thresholds.occupied, self.config.thresholds.free)


def warm_up() -> None:
    """Compile the stereo and grid kernels (numba caches them on disk) on small inputs."""
    from stereogrid.stereo import warm_up as stereo_warm_up

    stereo_warm_up()
    spec = GridSpec((0.0, 0.0, 0.0), 0.1, (8, 8, 8))
    grid = EvidenceGrid(spec)
    model = SensorModel(focal_px=50.0, baseline_m=0.1, min_range_m=0.3, max_range_m=2.0)
    end = np.array([[0.7, 0.4, 0.4]])
    for rays in ("thin", "fat"):
        grid.insert_stereo((0.05, 0.4, 0.4), (0.05, 0.5, 0.4), end, [1.0], [7.0], model, rays=rays)
    grid.insert_points((0.05, 0.4, 0.4), end)


def map_pairs(
    mapper: Mapper,
    pairs: Iterable[StereoPair],
    *,
    on_step: Callable[[Step, StereoPair], None] | None = None,
    skip: Callable[[int], bool] | None = None,
) -> MapRun:
    """Feed pairs into mapper; on_step sees each step (progress, rerun); skip(i) leaves pair i out."""
    run = MapRun(mapper.grid, mapper.spec)
    it = iter(pairs)
    while True:
        t0 = time.perf_counter()
        try:
            pair = next(it)
        except StopIteration:
            break
        run.render_ms.append((time.perf_counter() - t0) * 1e3)
        if skip is not None and skip(pair.index):
            continue
        step = mapper.add_pair(pair)
        run.steps.append(
            {
                "index": step.index,
                "ms": step.ms,
                "features": step.result.n_features,
                "matched": step.result.n_matched,
                "hypotheses": len(step.evidence),
                "rays": step.rays,
            }
        )
        if on_step is not None:
            on_step(step, pair)
    return run
