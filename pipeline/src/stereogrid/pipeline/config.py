"""Typed settings of the in-process pipeline: the stereo stage, the sensor model, the grid, the
classification thresholds, and the defaults each kind of source starts from.

Every setting is the owning core's (StereoConfig, grid.SensorModelConfig, grid.Thresholds); what
is here is the pipeline's tuning of them, chosen on the synthetic office (seeds 0-2, odometry
poses, 4.7 cm cells): every 5 x 5 interest window of both images, the report's centred 7 x 7
correlation window, sub-pixel disparities trusted to 0.3 px, one-pixel (thin) evidence rays with
-0.35 nats of empty evidence per cell crossed, a cell called occupied from p = 0.51 and empty
from p = 0.3.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

from annotated_types import Ge

from stereogrid.grid import SensorModelConfig, Thresholds
from stereogrid.grid.config import GridKind, Rays
from stereogrid.stereo import StereoConfig


def _map_weights(cfg: StereoConfig) -> StereoConfig:
    """The hypothesis weights the grid's sensor model was fitted with (cscale 0.3, no outlier
    mass). The stereo service's calibrated defaults (0.15, 0.02; ECE 0.002 against 0.032 on the
    real pairs) sharpen each feature's weights, and the office map loses by it: F1 0.674 / 0.673
    / 0.682 / 0.684 against 0.681 / 0.680 / 0.687 / 0.691 on seeds 0-3 (odometry poses)."""
    cfg.correlator.cscale = 0.3
    cfg.correlator.outlier_probability = 0.0
    return cfg


def _office_stereo() -> StereoConfig:
    cfg = _map_weights(StereoConfig())
    cfg.interest.scheme = "full_both"
    cfg.interest.window = 5
    # every hypothesis goes to the grid, weighted: the evidence grid, not a uniqueness test, sorts
    # the right peak from the wrong ones (the stereo service's own selection halves the recall)
    cfg.correlator.uniqueness_ratio = 0.0
    cfg.correlator.max_best_measure = 0.0
    _map_window(cfg)
    return cfg


def _map_window(cfg: StereoConfig) -> StereoConfig:
    """The report's centred 7 x 7 window and the 1 px left-right check, which the sensor model
    (SensorModelConfig.window_px) and the map figures were tuned with. In the grid the centred window
    maps better than shiftable ones (F1 0.68-0.70 against 0.66 on seeds 0-2, either poses) at
    about half the correlation cost; the stereo service's own defaults (9 x 9 shifted by up to 4,
    a 0.5 px check) were chosen for its best hypothesis alone."""
    cfg.correlator.window = 7
    cfg.correlator.window_shift = 0
    cfg.correlator.cross_check_px = 1.0
    return cfg


def _office_model() -> SensorModelConfig:
    """The sensor model the office map was tuned with (the module's figures): a one-pixel beam,
    disparities trusted to 0.3 px, -0.35 nats of empty evidence per cell crossed."""
    return SensorModelConfig(beam_px=1.0, disparity_sigma_px=0.3, empty_log_odds=-0.35)


def _office_thresholds() -> Thresholds:
    return Thresholds(occupied=0.51, free=0.3)


Poses = Literal["odometry", "truth", "none"]  # none: every pair at the origin (single pairs)
POSES = get_args(Poses)


@dataclass
class PipelineConfig:
    stereo: StereoConfig = field(default_factory=_office_stereo)
    # the sensor model's constants; the rig gives its focal length and baseline
    model: SensorModelConfig = field(default_factory=_office_model)
    # "auto" (from the source: a sim scene's bounds, a dataset's poses), a name, a cell size in
    # metres, or "x0,y0,z0:cell:nx,ny,nz" (see grids.parse_grid).
    grid: str = "auto"
    # Cell size "auto" uses for a sim scene: its longest side over this many cells.
    auto_cells: int = 128
    # Cell size "auto" uses for a dataset (metres), and the margin around its poses.
    dataset_cell_m: float = 0.2
    dataset_margin_m: Annotated[float, Ge(0)] = 20.0
    # "dense" (the whole box in memory: rooms) or "sparse" (bricks where rays wrote: floors and
    # streets; stereogrid.grid.sparse.SparseEvidenceGrid, the same evidence)
    grid_kind: GridKind = "dense"
    grid_brick: int = 16  # the sparse grid's bricks: 16^3 or 8^3 cells
    rays: Rays = "thin"  # "thin" (one cell wide) or "fat" (the model's cone)
    thresholds: Thresholds = field(default_factory=_office_thresholds)
    threads: int = 1
    poses: Poses = "odometry"

    def validate(self) -> None:
        self.stereo.validate()
        if self.rays not in get_args(Rays):
            raise ValueError(f"rays {self.rays!r}: expected one of {get_args(Rays)}")
        if self.grid_brick not in (8, 16):
            raise ValueError(f"grid_brick {self.grid_brick!r}: expected 8 or 16")
        if self.grid_kind not in get_args(GridKind):
            raise ValueError(f"grid_kind {self.grid_kind!r}: expected one of {get_args(GridKind)}")
        if self.poses not in POSES:
            raise ValueError(f"poses {self.poses!r}: expected one of {', '.join(POSES)}")
        if self.threads < 1:
            raise ValueError("threads must be at least 1")
        if self.auto_cells < 8:
            raise ValueError("auto_cells must be at least 8")
        if not self.dataset_cell_m > 0:
            raise ValueError("dataset_cell_m must be positive")


SCALES = ("auto", "road", "room")


def defaults_for(source_spec: str, scale: str = "auto") -> PipelineConfig:
    """The starting config for a source: the office tuning for sim scenes; for road-scale
    datasets (KITTI) 0.2 m cells, a 4-40 m depth range, evidence out to 40 m, the report's
    half-image interest scheme (the speed budget is 10 pairs/s on 1226 x 370 images) with the
    office's every-hypothesis, centred-window correlator, and weaker empty evidence per cell
    (-0.2: a 40 m ray crosses 200 cells; README). `scale` "road" or "room" names the one to
    start from whatever the source (a ROS 2 bag of a car is road scale); "auto" goes by the
    source's kind."""
    if scale not in SCALES:
        raise ValueError(f"scale {scale!r}: expected one of {', '.join(SCALES)}")
    kind = source_spec.partition(":")[0].lower()
    cfg = PipelineConfig()
    if scale == "road" or (scale == "auto" and kind in ("kitti", "kitti2015")):
        stereo = _map_weights(StereoConfig())
        stereo.depth_min_m = 4.0
        stereo.depth_max_m = 40.0
        stereo.correlator.uniqueness_ratio = 0.0
        stereo.correlator.max_best_measure = 0.0
        _map_window(stereo)
        cfg = dataclasses.replace(
            cfg,
            stereo=stereo,
            model=dataclasses.replace(
                cfg.model, min_range_m=2.0, max_range_m=40.0, empty_log_odds=-0.2
            ),
        )
    return cfg
