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
