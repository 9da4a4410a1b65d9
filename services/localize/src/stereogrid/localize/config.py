"""The localize node's settings: the continuous localizer's (ContinuousConfig), where evidence
and the map come from, and the relocalize procedure's defaults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from annotated_types import Ge, Gt, Interval

from stereogrid.grid import SensorModelConfig
from stereogrid.localize.continuous import ContinuousConfig


@dataclass
class LocalizeNodeConfig:
    localize: ContinuousConfig = field(default_factory=ContinuousConfig)
    evidence_service: str = "stereo"
    evidence_output: str = "evidence"
    grid_service: str = "grid"
    snapshot_output: str = "snapshot"
    map_file: str = ""  # a .sggrid file instead of snapshots
    # The local grids' sensor model constants (focal length and baseline come from the evidence).
    # Set them to the grid service's: a local surface smeared wider along the view than the map's
    # pulls registrations forward (office loop, 1 px against the map's 0.3 px: 3.7 cells worst
    # frame, 1.1 with the grid's constants; services/localize/README.md, "The loop").
    model: SensorModelConfig = field(default_factory=SensorModelConfig)
    # A map built live from this robot's evidence (snapshots, not map_file) starts where the
    # odometry put the first frames, so the first frame registered against it has a prior known
    # to the odometry error model over the distance driven since the first evidence this node
    # saw. Off: that first registration is taken alone (one frame's map is a weak reference).
    bootstrap_from_odometry: bool = True
    # messages: a pair's evidence may come in several parts
    queue_size: Annotated[int, Ge(1)] = 16
    # Take the evidence this node missed from the stereo node's backlog (its evidence_backlog):
    # on joining late and after a cut link, so that every pair is localized and the grid folds
    # each at its own estimate. Give it a queue_size that holds the backlog's burst.
    recover_evidence: bool = False
    # Pairs that come before the first map (a live map's first snapshot follows the first pair
    # by the grid's fold and a snapshot) are held, up to this many, and localized once it comes:
    # the first metres are localized too, not folded at the odometry. 0: refused at once.
    hold_before_map: Annotated[int, Ge(0)] = 32
    # Register each pair against a map that holds the pair before it (a snapshot stamped at or
    # after that pair's stamp), waiting up to map_wait_s for it: in a live loop (the grid folding
    # at these poses) each pair then meets the same map whatever the machine's speed or load,
    # not whichever snapshot came last (a burst of pairs registered against a map pairs behind
    # drifted to 3.4 cells where the same run unloaded held 1.4). Off: the newest map there is.
    wait_for_own_map: bool = False
    map_wait_s: Annotated[float, Gt(0)] = 2.0
    # defaults when a request names a prior but no window
    relocalize_window_m: Annotated[float, Gt(0)] = 1.0
    relocalize_window_deg: Annotated[float, Interval(gt=0, le=180)] = 30.0
    # log the score surfaces every this many frames (0 = never)
    surfaces_every: Annotated[int, Ge(0)] = 10
