"""The camera node's settings: which source, how fast, how many frames, how it paces and waits."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from annotated_types import Ge, Gt

# A frame that meets a congested link: "drop" it, "block" until it goes, or "auto" (CameraConfig).
Congestion = Literal["auto", "block", "drop"]


@dataclass
class CameraConfig:
    source: str = "sim:office"
    seed: Annotated[int, Ge(0)] = 0
    rate_hz: Annotated[float, Ge(0)] = 2.0  # 0: as fast as the slowest subscriber keeps up
    loop: bool = False
    start: Annotated[int, Ge(0)] = 0
    count: Annotated[int, Ge(0)] = 0  # frames to publish (0: to the end of the source)
    # Before the first frame, wait up to this long for a subscriber (0: do not wait).
    wait_for_subscriber_s: Annotated[float, Ge(0)] = 5.0
    # Once a subscriber is matched, wait this long before frame 0 (its routes settle).
    settle_s: Annotated[float, Ge(0)] = 0.25
    # stop the node when the source is done (else keep serving calibration)
    exit_at_end: bool = True
    # sim only: image size (0 = the scene's default)
    width: Annotated[int, Ge(0)] = 0
    height: Annotated[int, Ge(0)] = 0
    # rerun: log the ground-truth occupied cells of a sim scene once, at this cell size (0: off)
    truth_grid_cell_m: Annotated[float, Ge(0)] = 0.0
    # Ground truth on the bus, for the log (camera/truth.py): each frame's true pose beside its
    # odometry on camera/truth_pose, and, for a sim scene, the truth grid of the run (the frames
    # it publishes) latched on camera/truth_grid: cells of truth_grid_cell_m from
    # truth_grid_origin, truth_grid_dims of them (0, 0, 0: the scene's bounds).
    truth_topics: bool = False
    truth_grid_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    truth_grid_dims: tuple[int, int, int] = (0, 0, 0)
    # The calibration the frames are taken under when another service publishes it (e.g. the
    # calibrate service's, for a raw fisheye rig): frames carry this id and the camera publishes
    # no calibration of its own. "" = the source's own, latched on camera/calibration.
    calibration_id: str = ""
    # Lock-step replay: a key carrying GridUpdates (e.g. "sg/@v1/robot1/grid/updates"); each
    # frame then waits until the update for the one before it arrives (or pace_timeout_s passes,
    # counted as pace_timeouts), so the pipeline takes every frame as fast as it can, with no
    # drops and no idle gaps. "" = paced by rate_hz alone.
    pace_topic: str = ""
    pace_timeout_s: Annotated[float, Gt(0)] = 5.0
    # A frame that meets a congested link on the way (zenoh, at this node or at a router): "drop"
    # it (a live camera: the next frame is fresher), "block" until it goes (a run that maps every
    # frame), or "auto": drop at a fixed rate_hz, block when rate_hz is 0.
    congestion: Congestion = "auto"
    # Frames kept for a subscriber that joins late or restarts (the stereo node with
    # recover_frames: it takes them from here); 0 = none. 64 frames of 640 x 480 are 39 MB.
    frames_backlog: Annotated[int, Ge(0)] = 0
    # Render or read every frame to publish before going live (at most 256), then publish from
    # memory: a camera whose capture costs this host nothing, as a real camera's does (the
    # simulator's rendering, ~0.1-0.5 s a pair, otherwise shares the cores with the pipeline).
    preload: bool = False
