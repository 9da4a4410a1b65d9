"""The calibrate node's settings: the targets it expects, where calibrations go, the rig's mount."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from annotated_types import Ge, Gt, Interval


@dataclass
class CalibrateConfig:
    spot_spacing_m: Annotated[float, Gt(0)] = 0.08  # the flatfish pattern's spot spacing
    # flatfish rectified field of view when a request gives none
    default_hfov_deg: Annotated[float, Interval(gt=0, lt=180)] = 90.0
    target_cols: Annotated[int, Ge(2)] = 9  # chessboard inner corners / circles per row
    target_rows: Annotated[int, Ge(2)] = 6
    # square or circle spacing (the baseline comes out in this unit)
    target_spacing: Annotated[float, Gt(0)] = 1.0
    camera_model: Literal["radtan", "equidistant", "fisheye"] = "radtan"  # fisheye = equidistant
    initial_calibration: str = ""  # a calibration file published at start ("" = none)
    save_dir: str = ""  # each new calibration is also written here ("" = nowhere)
    trace_dir: str = ""  # flatfish trace PNGs per request ("" = none)
    # The rectified left camera's mount in the rig frame, T_rig_left (16 numbers, row-major),
    # from the robot's design: a target calibrates the cameras, not where they sit on the robot.
    # Empty: the method's own (a level camera looking along the rig's x axis).
    T_rig_left: list[float] = field(default_factory=list)
