"""camera node: publishes StereoFrames from any source (sim or dataset) on
sg/@v1/{robot}/camera/frames, and the source's StereoCalibration, latched, on
sg/@v1/{robot}/camera/calibration (a late joiner fetches it with bus.fetch_latest).

rate_hz > 0 paces the frames; rate_hz = 0 publishes as fast as the slowest subscriber keeps up
(congestion control BLOCK: a full transport queue holds the publisher back). A stream (a live
camera, a video file: stereogrid.camera.capture) is read in order: a camera is read as fast as it
delivers and rate_hz > 0 publishes only the frames that are due (the rest are counted as
frames_skipped); its drops, losses and reopens are the metrics frames_dropped, camera_lost and
camera_reopens. pace_topic (a grid's updates) steps the camera in lock-step with the map: each
frame goes out once the one before it is in the grid, the next pair read while it waits.
"""

from __future__ import annotations

import logging
import math
import time
from typing import get_args

import numpy as np

from stereogrid.camera.config import CameraConfig, Congestion
from stereogrid.camera.datasets import FileSource
from stereogrid.camera.rig import SourceError, StereoPair
from stereogrid.camera.sources import open_source
from stereogrid.geometry import StereoRig
from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg
from stereogrid.messages.frame import stereo_frame_to_msg
from stereogrid.runtime import bus, recording
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import calibration_pb2, grid_pb2, pose_pb2, stereo_frame_pb2

log = logging.getLogger("stereogrid.camera")


def pair_to_frame(
    pair: StereoPair, rig: StereoRig, seq: int, source: str, calibration_id: str = ""
) -> stereo_frame_pb2.StereoFrame:
    header = codec.header(pair.stamp_ns, seq, "rig", source)
    return stereo_frame_to_msg(
        pair.left,
        pair.right,
        header=header,
        T_world_rig=pair.T_world_rig,
        T_world_rig_truth=pair.T_world_rig_truth,
        rig_id=rig.rig_id,
        calibration_id=calibration_id or rig.calibration_id,
        frame_index=pair.index,
    )


# ----------------------------------------------------------------------- rerun


def log_pair(rec, rig: StereoRig, pair: StereoPair) -> None:
    """Images, ground-truth depth and rig poses (odometry at world/rig, truth at world/rig_truth)."""
    if rec is None:
        return
    import rerun as rr

    recording.set_time(rec, pair.stamp_ns, pair.index)
    if pair.T_world_rig is not None:
        recording.log_pose(rec, "world/rig", pair.T_world_rig)
    if pair.T_world_rig_truth is not None:
        recording.log_pose(rec, "world/rig_truth", pair.T_world_rig_truth)
    # the left eye's true depth only, in millimetres (a fifth of both eyes' float32 maps: these
    # were most of a long run's .rrd)
    for which, img, depth in (
        ("left", pair.left, None if pair.gt is None else pair.gt.depth_left),
        ("right", pair.right, None),
    ):
        T = rig.T_rig_left if which == "left" else rig.T_rig_right
        recording.log_pose(rec, f"world/rig/{which}", T)
        if math.isfinite(rig.fx):
            cam = (
                rig.rectified_camera(which)
                if rig.rectified
                else (rig.left_model if which == "left" else rig.right_model)
            )
            rec.log(  # the camera entity holds the pinhole; its image sits below it
                f"world/rig/{which}",
                rr.Pinhole(
                    focal_length=[cam.fx, cam.fy],
                    principal_point=[cam.cx, cam.cy],
                    width=cam.width,
                    height=cam.height,
                ),
            )
        recording.log_image(rec, f"world/rig/{which}/image", img)
        if depth is not None:
            rec.log(
                f"world/rig/{which}/image/depth_truth", rr.DepthImage(depth_mm(depth), meter=1000.0)
            )


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres as uint16 millimetres; 0 where unknown (NaN, <= 0) or past 65.534 m."""
    d = np.asarray(depth_m, np.float64) * 1000.0
    ok = np.isfinite(d) & (d > 0) & (d < 65534.5)
    return np.where(ok, np.rint(np.where(ok, d, 0.0)), 0).astype(np.uint16)


def log_truth_grid(
    rec, centers: np.ndarray, cell_m: float, path: str = "world/truth/occupied"
) -> None:
    if rec is None:
        return
    import rerun as rr

    rec.log(
        path,
        rr.Boxes3D(centers=centers, half_sizes=np.full((len(centers), 3), cell_m / 2.0)),
        static=True,
    )


# ----------------------------------------------------------------------- the node


PRELOAD_MAX = 256  # frames a camera preloads at most (640 x 480 pairs: 157 MB)


class CameraNode(Node):
    service = "camera"

    def __init__(self, config: NodeConfig, camera: CameraConfig, source=None):
        super().__init__(config, camera)
        self.camera = camera
        self.src = source
        self._owns_src = False  # opened here (closed at stop: a camera device is released)
        self._frames: bus.Publisher | None = None
        self._calibration: bus.Latched | None = None
        self._next_index = camera.start
        self._published = 0
        self._seq = 0
        self._next_due = 0.0
        self._next_capture_due: float | None = None  # a live camera's next frame to publish
        self._waited = False
        self._t_first = 0.0
        # lock-step pacing: the stamp of the frame whose update we wait for, and the next pair,
        # read while waiting
        self._pace: bus.Subscriber | None = None
        self._acked: set[int] = set()
        self._awaiting: int | None = None
        self._await_deadline = 0.0
        self._ready: tuple[int, StereoPair] | None = None
        self._preloaded: dict[int, StereoPair] = {}
        self._truth = None  # camera.truth: (GridSpec, codes) of a sim run, and its publishers
        self._truth_pose: bus.Publisher | None = None
        self._truth_grid: bus.Latched | None = None

    @property
    def source_label(self) -> str:
        return self.source  # "{service}/{node_id}" (Node.source)

    def warm_up(self) -> None:
        if self.camera.congestion not in get_args(Congestion):
            raise ValueError(
                f"congestion {self.camera.congestion!r}: expected one of {get_args(Congestion)}"
            )
        if self.src is None:
            opts = {}
            if self.camera.source.startswith("sim") and self.camera.width:
                opts = {
                    "width": self.camera.width,
                    "height": self.camera.height or self.camera.width * 3 // 4,
                }
            self.src = open_source(self.camera.source, seed=self.camera.seed, **opts)
            self._owns_src = True
            if (
                self.rec is None
                and isinstance(self.src, FileSource)
                and not self.camera.truth_topics
            ):
                # ground truth only goes to the recording: without one, its files are not read
                # (they can cost ten times the images, on a core the pipeline shares)
                self.src.truth = False
        if getattr(self.src, "stream", False):
            self._warm_up_stream()
            return
        if len(self.src) == 0:
            raise ValueError(f"source {self.camera.source} has no frames")
        if not 0 <= self.camera.start < len(self.src):
            raise ValueError(f"start frame {self.camera.start} is outside 0..{len(self.src) - 1}")
        # render / read one frame now: compiles the kernels, catches a bad folder before subscribing
        self.src[self.camera.start]
        if self.camera.preload:
            self._preload()
        if (
            self.rec is not None
            and self.camera.truth_grid_cell_m > 0
            and getattr(self.src, "scene", None) is not None
        ):
            scene = self.src.scene
            lo, hi = scene.bounds
            cell = self.camera.truth_grid_cell_m
            dims = np.ceil((hi - lo) / cell).astype(int)
            occ, _, vis = scene.ground_truth_grid(lo, cell, dims)
            log_truth_grid(self.rec, scene.cell_centers_of(occ & vis, lo, cell), cell)

        if self.camera.truth_topics:
            self._truth = self._truth_grid_codes()

    def _warm_up_stream(self) -> None:
        """A stream opened (its first pair read and checked at open): what it cannot do is
        refused here, before subscribing."""
        for name, bad in (("start", self.camera.start), ("preload", self.camera.preload),
                          ("loop", self.camera.loop)):  # fmt: skip
            if bad:
                raise ValueError(
                    f"{name}: source {self.camera.source} is a stream, read in order once; "
                    f"it has no frames to {'start at' if name == 'start' else name}"
                )
        if self.camera.truth_topics:
            raise ValueError(f"truth_topics: source {self.camera.source} has no ground truth")

    def _truth_grid_codes(self):
        """(spec, codes) of the run's truth grid (a sim scene), None for a source without one."""
        from stereogrid.camera.truth import truth_grid_for
        from stereogrid.geometry import GridSpec

        scene = getattr(self.src, "scene", None)
        poses = getattr(self.src, "poses_truth", None)
        if scene is None or poses is None:
            return None
        cell = self.camera.truth_grid_cell_m
        if cell <= 0:
            raise ValueError("truth_topics on a sim scene needs truth_grid_cell_m > 0 (the cells)")
        if tuple(self.camera.truth_grid_dims) == (0, 0, 0):
            lo, hi = (np.asarray(b, dtype=np.float64) for b in scene.bounds)
            spec = GridSpec(tuple(lo), cell, tuple(int(d) for d in np.ceil((hi - lo) / cell)))
        else:
            spec = GridSpec(tuple(self.camera.truth_grid_origin), cell,
                            tuple(self.camera.truth_grid_dims))  # fmt: skip
        first = self.camera.start
        last = (
            len(self.src)
            if not self.camera.count
            else min(len(self.src), first + self.camera.count)
        )
        t0 = time.perf_counter()
        codes = truth_grid_for(scene, spec, poses[first:last])
        log.info("camera: truth grid %s over frames %d..%d in %.1f s",
                 spec.describe(), first, last - 1, time.perf_counter() - t0)  # fmt: skip
        return spec, codes

    def _start_truth(self) -> None:
        from stereogrid.camera.truth import TRUTH_MAP_ID
        from stereogrid.messages.grid import snapshot_to_msg

        self._truth_pose = bus.Publisher(self.session, self.topic("truth_pose"),
                                         pose_pb2.PoseEstimate, block_when_congested=True)  # fmt: skip
        if self._truth is not None:
            spec, codes = self._truth
            self._truth_grid = bus.Latched(self.session, self.topic("truth_grid"),
                                           grid_pb2.GridSnapshot)  # fmt: skip
            header = codec.header(time.time_ns(), 0, "world", self.source_label)
            self._truth_grid.put(snapshot_to_msg(
                spec, codes, evidence_scale=1.0, header=header, updates=0, map_id=TRUTH_MAP_ID,
            ))  # fmt: skip

    def _put_truth_pose(self, pair: StereoPair, seq: int) -> None:
        from stereogrid.messages.pose import pose_estimate_to_msg

        if self._truth_pose is None or pair.T_world_rig_truth is None:
            return
        odometry = pair.T_world_rig if pair.T_world_rig is not None else pair.T_world_rig_truth
        self._truth_pose.put(pose_estimate_to_msg(
            odometry, pair.T_world_rig_truth,
            header=codec.header(pair.stamp_ns, seq, "world", self.source_label),
            score=1.0, converged=True, map_id="truth", frame_index=pair.index,
        ))  # fmt: skip

    def start(self) -> None:
        if self.camera.truth_topics:
            self._start_truth()
        mode = self.camera.congestion
        block = mode == "block" or (mode == "auto" and self.camera.rate_hz <= 0)
        self._frames = bus.Publisher(
            self.session,
            self.topic("frames"),
            stereo_frame_pb2.StereoFrame,
            block_when_congested=block,
            low_priority=True,  # below evidence on a shared link: frames cross only for review
            backlog=self.camera.frames_backlog,
        )
        if not self.camera.calibration_id:
            self._calibration = bus.Latched(
                self.session, self.topic("calibration"), calibration_pb2.StereoCalibration
            )
            header = codec.header(time.time_ns(), 0, "rig", self.source_label)
            self._calibration.put(calibration_to_msg(self.src.rig, header=header))
        self.metrics["frames_published"] = 0.0
        self._wait_deadline = time.monotonic() + self.camera.wait_for_subscriber_s
        if self.camera.pace_topic:
            self.metrics["pace_timeouts"] = 0.0
            self._pace = bus.Subscriber(
                self.session, self.camera.pace_topic, grid_pb2.GridUpdate,
                counters=self.counters, callback=self._on_ack, wake=self.wake,
            )  # fmt: skip

    def _on_ack(self, item) -> None:
        self._acked.add(item.message.header.stamp_ns)

    def _paced_out(self) -> bool:
        """True while the last frame's update has neither come nor timed out."""
        if self._awaiting is None:
            return False
        if self._awaiting in self._acked:
            self._acked.clear()
        elif time.monotonic() < self._await_deadline:
            return True
        else:
            self.metrics["pace_timeouts"] += 1.0
            log.warning("camera: no grid update for frame stamp %d; going on", self._awaiting)
        self._awaiting = None
        return False

    def _preload(self) -> None:
        end = len(self.src) if self.camera.count == 0 else self.camera.start + self.camera.count
        end = min(end, len(self.src))
        if end - self.camera.start > PRELOAD_MAX:
            raise ValueError(
                f"preload: {end - self.camera.start} frames is over {PRELOAD_MAX}; set count"
            )
        for index in range(self.camera.start, end):
            try:
                self._preloaded[index] = self.src[index]
            except SourceError as exc:  # skipped when its turn comes, as unpreloaded
                log.warning("camera: frame %d does not preload: %s", index, exc)
        log.info("camera: %d frames preloaded", len(self._preloaded))

    def _read(self, index: int) -> StereoPair | None:
        """The pair at index (read ahead while a lock-step wait is on), or None when unreadable:
        skipped, counted and logged; the camera keeps going."""
        if self._ready is not None and self._ready[0] == index:
            pair = self._ready[1]
            self._ready = None
            return pair
        if index in self._preloaded:
            return self._preloaded[index]
        try:
            return self.src[index]
        except SourceError as exc:
            self.counters.reject(f"frame {index}: {exc}")
            return None

    def _wait_for_subscribers(self) -> bool:
        """Before the first frame: True once a subscriber is matched and settled (or the wait
        ran out), False while still waiting."""
        if not self._frames.has_subscribers and time.monotonic() < self._wait_deadline:
            return False
        if self._frames.has_subscribers and self.camera.settle_s > 0:
            self.stop_event.wait(self.camera.settle_s)
        self._waited = True
        # the latched values again, now that someone listens: the puts at start may precede
        # the routes to a recorder that joined with the frames' subscribers (a repeat is
        # harmless: the same calibration id, the same truth)
        if self._calibration is not None:
            self._calibration.put_again()
        if self._truth_grid is not None:
            self._truth_grid.put_again()
        self._t_first = time.monotonic()
        self._next_due = self._t_first
        return True

    def step(self) -> bool:
        if self._frames is None:
            return False
        if not self._waited and not self._wait_for_subscribers():
            return False
        if getattr(self.src, "stream", False):
            return self._step_stream()
        if self.camera.count > 0 and self._published >= self.camera.count:
            return self._finish()
        if self._next_index >= len(self.src):
            if not self.camera.loop:
                return self._finish()
            self._next_index = 0
        if self._paced_out():
            if self._ready is None and self._next_index < len(self.src):
                pair = self._read(self._next_index)
                if pair is None:
                    self._next_index += 1
                else:
                    self._ready = (self._next_index, pair)
                return True
            return False
        if self.camera.rate_hz > 0:
            now = time.monotonic()
            if now < self._next_due:
                self.stop_event.wait(min(self._next_due - now, 0.05))
                return True
            self._next_due = max(
                self._next_due + 1.0 / self.camera.rate_hz, now - 1.0 / self.camera.rate_hz
            )
        t0 = time.perf_counter()
        pair = self._read(self._next_index)
        if pair is None:
            self._next_index += 1
            return True
        self._publish(pair, t0)
        self._next_index += 1
        return True

    def _step_stream(self) -> bool:
        """One read of a stream: a camera as fast as it delivers (publishing the frames rate_hz
        makes due), a video file paced by rate_hz like a dataset."""
        src = self.src
        if self.camera.count > 0 and self._published >= self.camera.count:
            return self._finish()
        if self._paced_out():
            return False
        rate = self.camera.rate_hz
        if rate > 0 and not src.live:
            now = time.monotonic()
            if now < self._next_due:
                self.stop_event.wait(min(self._next_due - now, 0.05))
                return True
            self._next_due = max(self._next_due + 1.0 / rate, now - 1.0 / rate)
        t0 = time.perf_counter()
        pair = src.poll()
        stats = src.stats
        self.metrics["frames_dropped"] = float(stats.dropped)
        self.metrics["camera_lost"] = float(stats.lost)
        self.metrics["camera_reopens"] = float(stats.reopens)
        if pair is None:
            if src.ended:
                if src.error:
                    self.counters.reject(src.error)
                return self._finish()
            if src.wait_s > 0:
                self.stop_event.wait(src.wait_s)
            return True
        if rate > 0 and src.live:
            # chosen by capture stamp (the host clock's): a frame captured before the next is
            # due is skipped; on time, the next is due a period after this one was; late (the
            # camera was away), at least half a period after it: no burst to catch up
            t = pair.stamp_ns / 1e9
            due = t if self._next_capture_due is None else self._next_capture_due
            if t < due:
                self.metrics["frames_skipped"] = self.metrics.get("frames_skipped", 0.0) + 1.0
                return True
            self._next_capture_due = max(due + 1.0 / rate, t + 0.5 / rate)
        self._publish(pair, t0)
        return True

    def _publish(self, pair: StereoPair, t0: float) -> None:
        msg = pair_to_frame(
            pair, self.src.rig, self._seq, self.source_label, self.camera.calibration_id
        )
        if self._pace is not None:
            self._awaiting = msg.header.stamp_ns
            self._await_deadline = time.monotonic() + self.camera.pace_timeout_s
        self._frames.put(msg)
        self._put_truth_pose(pair, self._seq)
        self.counters.add(processed=1)
        self.counters.latency((time.perf_counter() - t0) * 1e3)
        log_pair(self.rec, self.src.rig, pair)
        self._seq += 1
        self._published += 1
        elapsed = time.monotonic() - self._t_first
        self.metrics["frames_published"] = float(self._published)
        if elapsed > 0:
            self.metrics["publish_hz"] = self._published / elapsed

    def _finish(self) -> bool:
        if self.camera.exit_at_end and not self.stop_event.is_set():
            log.info("camera: %d frames published; source done", self._published)
            self.request_stop()
        return False

    def stop(self) -> None:
        for closing in ("_truth_pose", "_truth_grid"):
            if getattr(self, closing) is not None:
                getattr(self, closing).close()
                setattr(self, closing, None)
        if self._pace is not None:
            self._pace.close()
            self._pace = None
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        if self._calibration is not None:
            self._calibration.close()
            self._calibration = None
        if self._owns_src and hasattr(self.src, "close"):
            self.src.close()

    @property
    def published(self) -> int:
        return self._published
