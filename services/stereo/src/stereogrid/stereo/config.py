"""Typed settings of the stereo stage, and the disparity search range they give a rig.

The 1996 report's stage (crayfish): the horizontal-only interest operator, the half-image scheme,
7 x 7 means-adjusted correlation windows, window-mean pre-rejection at 10 % of the brightness range,
p_rel = exp(-(m/n)/C) over the peaks, at most 4 hypotheses. Defaults beyond the report (4 x 4
interest windows, 9 x 9 shiftable correlation windows, the left-right check, feature selection by
the match curve, the relative scale C, the no-match term) are listed and measured in the README;
each can be set back to the report's behaviour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

from annotated_types import Ge, Gt, Interval

from stereogrid.geometry import StereoRig

InterestDirections = Literal["horizontal", "full"]
InterestScheme = Literal["half", "full_left", "full_both"]
Measure = Literal["adjusted", "ssd"]
INTEREST_DIRECTIONS = get_args(InterestDirections)
INTEREST_SCHEMES = get_args(InterestScheme)
MEASURES = get_args(Measure)


@dataclass
class InterestConfig:
    # Side of the non-overlapping interest windows (pixels). The report used 8 (about 2,500
    # features on its 768 x 576 pairs); 4 leaves >= 2,500 matched features per 640 x 480 pair on
    # the real pairs after the correlator's feature selection and the left-right check (README).
    window: int = 4
    # "horizontal": horizontal differences only (routine stereo); "full": the minimum over the
    # horizontal, vertical and both diagonal directions (vertical alignment).
    directions: InterestDirections = "horizontal"
    # "half": the report's scheme (right half of the left image, left half of the right image,
    # each matched in the other image); "full_left": every window of the left image;
    # "full_both": every window of both images.
    scheme: InterestScheme = "half"
    # Raw interest (mean squared difference per adjacent pair, grey levels^2) below which a window
    # is never chosen, whatever its neighbours: keeps flat walls and sensor noise out.
    min_raw: Annotated[float, Ge(0)] = 1.0
    # A feature is "strong" when its high-passed interest is at least this multiple of the median
    # high-passed interest of the chosen windows (the report's X against its dots).
    strong_factor: Annotated[float, Gt(0)] = 2.0


@dataclass
class CorrelatorConfig:
    # Side of the square correlation window (odd, pixels). The report's is 7; 9 with shifts of up
    # to 4 columns meets the goals on teddy, where 7 left it short (README, "Beyond the report").
    window: int = 9
    # "adjusted": sum (a-b)^2 - (sum a - sum b)^2 / n (means removed); "ssd": plain sum (a-b)^2.
    measure: Measure = "adjusted"
    # Reject a position without the full sum when the window means differ by more than this
    # fraction of the brightness range (<= 0 turns the pre-rejection off).
    mean_reject_fraction: Annotated[float, Interval(le=1)] = 0.10
    # Brightness range of the images (grey levels) the fraction refers to.
    brightness_range: float = 255.0
    # p_rel = exp(-(m / n) / C); m / n in grey levels^2 per pixel; C = cscale (the report's,
    # grey levels^2) or, with cscale_offset > 0, C = cscale * (m_best / n + cscale_offset).
    # Defaults (0.15, 1.0, null_measure 30): offset and no-match term fitted by Brier score on
    # sim:office seed 1; cscale with outlier_probability by ECE on the real pairs, checked
    # leave-one-out (the sweeps: docs/bench/stereo.md).
    cscale: float = 0.15
    # m/n (grey levels^2) of the "none of the peaks is the true match" term in the normalisation
    # (<= 0: off, the report's normalisation over the peaks alone).
    null_measure: float = 30.0
    # The probability, before the curve is seen, that none of a feature's peaks is its true match
    # (occlusions, depth edges, repeated texture): every weight is scaled by 1 - this.
    outlier_probability: float = 0.02
    # > 0: the scale is relative to the feature's best match, C = cscale * (m_best/n +
    # cscale_offset) (cscale then dimensionless); <= 0: the report's absolute Cscale.
    cscale_offset: float = 1.0
    # A peak within this many pixels of a better one is folded into it (0: every minimum counts).
    peak_merge_px: Annotated[int, Ge(0)] = 2
    # At most this many hypotheses per feature.
    max_hypotheses: int = 4
    # Hypotheses whose normalised probability is below this are dropped.
    min_probability: float = 0.02
    # Parabolic sub-pixel interpolation of each peak.
    subpixel: bool = True
    # Shiftable windows: each position's measure is the best over windows offset by up to this
    # many pixels that still contain the feature pixel (0: the report's centred window only).
    window_shift: Annotated[int, Ge(0)] = 4
    # Vertical extent of the shifts (rows, at most window_shift).
    window_shift_rows: Annotated[int, Ge(0)] = 0
    # Left-right check: the best match's window is searched back in the feature's image; a feature
    # whose back-match lands more than cross_check_px from it is dropped (<= 0: no check).
    cross_check_px: float = 0.5
    # Horizontal window shift of the back search (0: centred windows, the cheaper check).
    cross_check_shift: Annotated[int, Ge(0)] = 0
    # Feature selection by the match curve (before the back-check; a dropped feature keeps no
    # hypothesis). Distinctiveness: keep a feature only when the lowest peak of its curve lying
    # more than peak_merge_px from the best, m2, satisfies m2 >= uniqueness_ratio * m1 +
    # uniqueness_margin (m1: the best m/n; no second peak passes; uniqueness_ratio <= 0: off).
    uniqueness_ratio: float = 1.75
    uniqueness_margin: float = 0.5
    # Drop a feature whose best m/n (grey levels^2 per pixel) exceeds this (<= 0: off).
    max_best_measure: float = 12.0


@dataclass
class AlignmentConfig:
    # Vertical extent of the 2D correlator: rows -max_dy .. +max_dy.
    max_dy: int = 2
    # Features sampled (full interest operator) per check.
    sample: Annotated[int, Ge(1)] = 400
    # Histogram bin width of the sub-pixel vertical offsets (rows).
    bin_px: Annotated[float, Gt(0)] = 0.125
    # Apply a correction when the estimate differs from the calibration's by more than this.
    tolerance_px: Annotated[float, Ge(0)] = 0.25
    # Best matches whose m/n is above this are not counted (grey levels^2).
    max_measure: Annotated[float, Gt(0)] = 200.0
    # The node runs the check every this many frames (0 = only on demand / the first frame).
    every_n_frames: Annotated[int, Ge(0)] = 50


@dataclass
class StereoConfig:
    interest: InterestConfig = field(default_factory=InterestConfig)
    correlator: CorrelatorConfig = field(default_factory=CorrelatorConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)
    # Depth range the grid covers (metres): bounds the disparity search from the geometry.
    depth_min_m: float = 0.5
    depth_max_m: float = 20.0
    # Explicit disparity search range [min, max] in pixels; empty = from the depth range.
    disparity_range: list[float] = field(default_factory=list)

    def validate(self) -> None:
        i, c, a = self.interest, self.correlator, self.alignment
        if i.window < 3:
            raise ValueError(f"interest.window {i.window} must be at least 3 pixels")
        if i.directions not in INTEREST_DIRECTIONS:
            raise ValueError(
                f"interest.directions {i.directions!r}: expected one of {INTEREST_DIRECTIONS}"
            )
        if i.scheme not in INTEREST_SCHEMES:
            raise ValueError(f"interest.scheme {i.scheme!r}: expected one of {INTEREST_SCHEMES}")
        if c.window < 3 or c.window % 2 == 0:
            raise ValueError(f"correlator.window {c.window} must be odd and at least 3")
        if c.measure not in MEASURES:
            raise ValueError(f"correlator.measure {c.measure!r}: expected one of {MEASURES}")
        if not c.cscale > 0:
            raise ValueError(f"correlator.cscale {c.cscale} must be positive")
        if not 0 <= c.outlier_probability < 1:
            raise ValueError(
                f"correlator.outlier_probability {c.outlier_probability} must lie in [0, 1)"
            )
        if c.max_hypotheses < 1:
            raise ValueError("correlator.max_hypotheses must be at least 1")
        if not 0 <= c.min_probability < 1:
            raise ValueError("correlator.min_probability must lie in [0, 1)")
        if not c.brightness_range > 0:
            raise ValueError("correlator.brightness_range must be positive")
        if a.max_dy < 1:
            raise ValueError("alignment.max_dy must be at least 1")
        if not (0 < self.depth_min_m < self.depth_max_m):
            raise ValueError(
                f"depth range {self.depth_min_m} .. {self.depth_max_m} m must satisfy 0 < min < max"
            )
        if self.disparity_range:
            if len(self.disparity_range) != 2:
                raise ValueError("disparity_range must be [min, max] or empty")
            lo, hi = self.disparity_range
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"disparity_range {lo} .. {hi} must be finite with min < max")


def search_range(rig: StereoRig | None, config: StereoConfig) -> tuple[int, int]:
    """Integer disparity search bounds [lo, hi]: explicit, else from the depth range through the
    rig's rectified geometry."""
    if config.disparity_range:
        lo, hi = config.disparity_range
        return math.floor(lo), math.ceil(hi)
    if rig is None:
        raise ValueError("a disparity range or a rig with a depth range is needed")
    rig.check_metric("a disparity search from the depth range")
    lo = rig.disparity_for_depth(config.depth_max_m)
    hi = rig.disparity_for_depth(config.depth_min_m)
    lo_i = max(0, math.floor(lo))
    hi_i = min(math.ceil(hi), rig.width - 1)
    if hi_i <= lo_i:
        raise ValueError(
            f"depth range {config.depth_min_m} .. {config.depth_max_m} m gives an empty "
            f"disparity search {lo:.2f} .. {hi:.2f} px"
        )
    return lo_i, hi_i


@dataclass
class StereoNodeConfig:
    """The stereo node's settings: the stage's (StereoConfig) and where its input comes from,
    how it queues, logs and parts its output."""

    stereo: StereoConfig = field(default_factory=StereoConfig)
    # Where frames and the calibration come from: keys.topic(robot, camera_service, output).
    camera_service: str = "camera"
    frames_output: str = "frames"
    calibration_output: str = "calibration"
    # The service whose latched calibration the frames are taken under ("" = camera_service;
    # e.g. "calibrate" for a rig the calibrate service calibrated).
    calibration_service: str = ""
    # Frames waiting beyond this many are dropped (oldest first) and counted.
    queue_size: Annotated[int, Ge(1)] = 2
    # Take every queued frame in turn (a batch run that maps each pair) rather than only the
    # newest (a live robot, which wants the freshest view).
    in_order: bool = False
    # Correlation curves logged to rerun per frame (0 = none).
    rerun_curves: Annotated[int, Ge(0)] = 4
    # Seconds to wait for a latched calibration at start.
    calibration_fetch_s: Annotated[float, Ge(0)] = 1.0
    # Messages per pair's evidence (1 = the whole pair in one), each with evidence_taper times
    # the features of the one before (1 = equal parts).
    evidence_parts: Annotated[int, Ge(1)] = 4
    evidence_taper: Annotated[float, Interval(gt=0, le=1)] = 0.6
    # Evidence messages kept for a subscriber that joins late or whose link was cut (it fetches
    # what it missed; past this bound the oldest go first and it counts them); 0 = none kept.
    # 2,000 parts of 4 is 50 s of pairs at 10 Hz.
    evidence_backlog: Annotated[int, Ge(0)] = 2000
    # Take the frames this node missed from the camera's backlog (its frames_backlog): on joining
    # late (a slow start, a restart after a crash) and after a gap
    recover_frames: bool = False
    # Evidence in the compact form (the rectified camera instead of endpoints and depth bounds,
    # pixels, disparities and weights in fixed point): 10 bytes a hypothesis instead of 40, for
    # a link; consumers decode both forms alike.
    compact_evidence: bool = False
