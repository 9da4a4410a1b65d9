"""The grid node's settings: the grid, the sensor model (SensorModelConfig with the rig's focal
length and baseline), forgetting, the classification thresholds, snapshots and checkpoints.

Each setting is defined here or in the core module that owns it (model.SensorModelConfig,
grid.Forgetting, grid.Thresholds); bounds are annotated-types metadata that the runtime's config
layer checks, beside the rules each class checks itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

from annotated_types import Ge, Gt

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid.grid import Forgetting, Thresholds
from stereogrid.grid.model import SensorModel, SensorModelConfig

Rays = Literal["fat", "thin"]
Compression = Literal["zstd", "zlib", "none"]
OnCorruptCheckpoint = Literal["fail", "fresh"]
GridKind = Literal["dense", "sparse"]
Outside = Literal["clip", "handoff"]


@dataclass
class WindowConfig:
    """The robot's rolling window (grid.window.WindowedEvidenceGrid; needs kind = "sparse"): the
    grid holds only a box of size_m (whole bricks) around the robot, across x and y and from the
    grid's floor up; it is re-centred when the robot (each pair's left camera) comes within
    margin_m of its x or y edge, and the bricks it leaves are handed off on grid/handoff
    (GridSnapshot regions, the grid's spec) and freed."""

    enabled: bool = False
    size_m: tuple[float, float, float] = (20.0, 20.0, 3.0)
    margin_m: Annotated[float, Ge(0)] = 6.0
    # evidence a pair put outside the window: "clip" drops it (counted), "handoff" sends it on
    outside: Outside = "clip"
    # at stop every brick held is handed off (the base's map then holds the whole route; the
    # checkpoint written after it is empty): off keeps the window in the checkpoint instead
    handoff_at_stop: bool = True
    handoff_backlog: Annotated[int, Ge(1)] = 2000  # hand-offs kept for a base that was cut off


@dataclass(frozen=True, kw_only=True)
class GridModelConfig(SensorModelConfig):
    """The node's sensor model: the constants and the rig's focal length and baseline (the
    baseline is checked against the distance between each message's camera centres)."""

    focal_px: Annotated[float, Gt(0)] = 665.0
    baseline_m: Annotated[float, Gt(0)] = 0.156

    def build(self) -> SensorModel:
        return self.for_rig(self.focal_px, self.baseline_m)


def _live_forgetting() -> Forgetting:
    return Forgetting(enabled=True, per_sensing=0.05, unsensed=0.0, blur=0.0, blur_every=0)


@dataclass
class GridNodeConfig:
    origin: tuple[float, float, float] = (0.0, -3.0, 0.0)
    cell_size: float = 6.0 / 256
    dims: tuple[int, int, int] = (256, 256, 64)
    rays: Rays = "fat"
    # dense: the whole box in memory (rooms); sparse: bricks where rays wrote (SparseEvidenceGrid)
    kind: GridKind = "dense"
    threads: int = 1
    clamp: tuple[int, int] = (-32767, 32767)
    model: GridModelConfig = field(default_factory=GridModelConfig)
    forgetting: Forgetting = field(default_factory=_live_forgetting)  # on in the live node
    evidence_topic: str = ""  # "" = sg/@v1/{robot}/stereo/evidence
    window: WindowConfig = field(default_factory=WindowConfig)
    # The base's map of a windowed robot grid: a key (e.g. sg/@v1/robot1/grid/handoff) whose
    # GridSnapshot hand-offs this node adds (saturating int16 log-odds: independent evidence)
    # into its own sparse grid of the same lattice, instead of throwing stereo evidence.
    handoff_from: str = ""
    # the service part of this node's keys: a second grid on one bus (the base's map beside a
    # robot's grid) takes another name, e.g. "map" (sg/@v1/{robot}/map/snapshot)
    key_service: str = "grid"
    # fetch the evidence this node missed from the stereo node's backlog: all of it on joining
    # late, and a cut link's gap once the link is back
    recover_evidence: bool = True
    # Accumulate with the localize service's corrected poses: evidence is moved by a
    # PoseEstimate's correction (estimate · prior⁻¹, prior = the odometry: T_world_odom) before it
    # is thrown, so the map tightens. The pair's own frame's estimate (same stamp) when it comes
    # within pose_wait_s, else the latest one (counted in pose_waits_timed_out). No wait for the
    # first sensing (localize has no map before it), nor after two timeouts in a row until an
    # estimate comes again (a stopped localize does not slow the grid down).
    use_localized_poses: bool = False
    pose_topic: str = ""  # "" = sg/@v1/{robot}/localize/pose
    # Throwing frame i at frame i-1's correction misplaces it by one step of odometry drift:
    # office loop F1 0.653 against 0.675 with its own frame's (services/grid/README.md)
    pose_wait_s: Annotated[float, Ge(0)] = 2.0
    queue_size: int = 16
    map_id: str = "map"
    # at most one GridSnapshot per period (0 = none published)
    snapshot_period_s: Annotated[float, Ge(0)] = 1.0
    snapshot_compression: Compression = "zstd"
    checkpoint_path: str = ""  # "" = no checkpoints
    checkpoint_period_s: Annotated[float, Gt(0)] = 10.0
    # "fail" (refuse to start) or "fresh" (set aside, start empty)
    on_corrupt_checkpoint: OnCorruptCheckpoint = "fail"
    rerun_period_s: Annotated[float, Gt(0)] = 2.0
    # which cells the node's views and counts call occupied or free
    thresholds: Thresholds = field(default_factory=Thresholds)
    # relative mismatch between message and model baselines
    baseline_tolerance: Annotated[float, Gt(0)] = 0.2
    part_timeout_s: float = 1.0  # a pair in parts is closed this long after its latest part

    def spec(self) -> GridSpec:
        return GridSpec(tuple(self.origin), self.cell_size, tuple(self.dims))

    def validate(self) -> None:
        for name, kind in (
            ("rays", Rays),
            ("kind", GridKind),
            ("snapshot_compression", Compression),
            ("on_corrupt_checkpoint", OnCorruptCheckpoint),
        ):
            if getattr(self, name) not in get_args(kind):
                raise ValueError(
                    f"grid.{name} must be one of {get_args(kind)}, got {getattr(self, name)!r}"
                )
        if self.threads < 1 or self.queue_size < 1:
            raise ValueError("grid.threads and grid.queue_size must be at least 1")
        if not self.part_timeout_s > 0:
            raise ValueError(f"grid.part_timeout_s must be positive, got {self.part_timeout_s}")
        self.forgetting.validate()
        self.spec()
        w = self.window
        if w.outside not in get_args(Outside):
            raise ValueError(
                f"grid.window.outside must be one of {get_args(Outside)}, got {w.outside!r}"
            )
        if w.enabled and self.kind != "sparse":
            raise ValueError('grid.window needs grid.kind = "sparse" (the window is a sparse grid)')
        if self.handoff_from and (self.kind != "sparse" or w.enabled):
            raise ValueError(
                'grid.handoff_from needs grid.kind = "sparse" and no window of its own (the '
                "base's map adds what a windowed robot grid hands off)"
            )
        if not self.key_service or "/" in self.key_service:
            raise ValueError(f"grid.key_service must be one key chunk, got {self.key_service!r}")
        if w.enabled:
            from stereogrid.grid.window import WindowedEvidenceGrid

            try:  # the window checks its own settings
                WindowedEvidenceGrid(self.spec(), size_m=w.size_m, margin_m=w.margin_m)
            except ValueError as exc:
                raise ValueError(f"grid.{exc}") from None
