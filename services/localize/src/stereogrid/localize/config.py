"""The localize node's settings: the continuous localizer's (ContinuousConfig), where evidence
and the map come from, and the relocalize procedure's defaults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from annotated_types import Ge, Gt, Interval

from stereogrid.localize.continuous import ContinuousConfig


@dataclass
class LocalizeNodeConfig:
    localize: ContinuousConfig = field(default_factory=ContinuousConfig)
    evidence_service: str = "stereo"
    evidence_output: str = "evidence"
    grid_service: str = "grid"
    snapshot_output: str = "snapshot"
    map_file: str = ""  # a .sggrid file instead of snapshots
    # messages: a pair's evidence may come in several parts
    queue_size: Annotated[int, Ge(1)] = 16
    # defaults when a request names a prior but no window
    relocalize_window_m: Annotated[float, Gt(0)] = 1.0
    relocalize_window_deg: Annotated[float, Interval(gt=0, le=180)] = 30.0
    # log the score surfaces every this many frames (0 = never)
    surfaces_every: Annotated[int, Ge(0)] = 10
