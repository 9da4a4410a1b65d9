"""grid node: StereoEvidence in (FIFO, bounded, never dropped), GridSnapshot out (compressed,
rate-limited), a snapshot procedure, periodic and final checkpoints restored at start, rerun views.

A pair's evidence may come in parts (StereoEvidence.part of .parts): each part is thrown as it
arrives, into one sensing that closes with the last part, so the grid works on a pair while the
stereo node still matches it. A pair whose parts do not all arrive (a new pair begins, or none
comes for part_timeout_s) is closed with what came, and counted in pairs_incomplete.

    sg/@v1/{robot}/stereo/evidence      StereoEvidence   in (evidence_topic overrides)
    sg/@v1/{robot}/grid/snapshot        GridSnapshot     out, at most every snapshot_period_s
    sg/@v1/{robot}/grid/@rpc/snapshot   GridRegionQuery -> GridSnapshot
    sg/@v1/{robot}/grid/status          NodeStatus (metrics: rays_per_s, sensings, ...)
    sg/@v1/{robot}/grid/handoff         GridSnapshot     out, with a window: the bricks it left

With `window.enabled` the grid is the robot's rolling window (grid.window): each pair's left
camera moves it, and the bricks it leaves go out on grid/handoff as GridSnapshot regions (the
grid's spec, a backlog for a base that was cut off). With `handoff_from` the node is the base's
map of such a robot: it takes no stereo evidence; each hand-off on that key is added to its
sparse grid (saturating int16 addition), and its own keys use `key_service` (e.g. "map").
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereogrid.geometry.grid_spec import GridSpec
from stereogrid.grid import export
from stereogrid.grid.config import GridNodeConfig
from stereogrid.grid.grid import EvidenceGrid, Forgetting
from stereogrid.grid.model import EVIDENCE_SCALE
from stereogrid.grid.persist import CheckpointError, previous_path
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import check_pair_order, msg_to_evidence
from stereogrid.messages.grid import (
    grid_update_to_msg,
    msg_to_region_query,
    msg_to_snapshot,
    snapshot_to_msg,
)
from stereogrid.messages.pose import msg_to_pose_estimate
from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import array_pb2, evidence_pb2, grid_pb2, pose_pb2

log = logging.getLogger("stereogrid.grid")


_COMPRESSION = {
    "zstd": array_pb2.COMPRESSION_ZSTD,
    "zlib": array_pb2.COMPRESSION_ZLIB,
    "none": array_pb2.COMPRESSION_NONE,
}


@dataclass
class _OpenPair:
    """A pair whose evidence comes in parts, folded so far into the grid's open sensing."""

    stamp_ns: int
    frame_index: int
    parts: int
    next_part: int
    complete: bool  # every part so far arrived, in order
    last_part_s: float  # monotonic time of its latest part
    frame_published_ns: int  # when the camera published the frame (0 unknown)
    correction: np.ndarray | None  # localize's correction when the pair began, for all its parts
    rays: int = 0
    skipped: int = 0
    cell_updates: int = 0
    insert_s: float = 0.0
    folded: int = 0  # parts thrown


# ---------------------------------------------------------------- the node


class GridNode(Node):
    service = "grid"

    def __init__(self, config: NodeConfig, grid_config: GridNodeConfig):
        grid_config.validate()
        self.service = grid_config.key_service
        super().__init__(config, grid_config)
        self.cfg = grid_config
        self.spec = grid_config.spec()
        self.model = grid_config.model.build()
        self.grid: EvidenceGrid | None = None
        self._sub = None
        self._pose_sub = None
        self._correction: np.ndarray | None = None  # latest T_world_odom from localize
        self._corrections: OrderedDict[int, np.ndarray] = OrderedDict()  # by frame stamp
        self._held = None  # evidence waiting for its frame's estimate, and since when
        self._held_since = 0.0
        self._pose_timeouts_in_row = 0
        self._snap_pub = None
        self._update_pub = None
        self._proc = None
        self._dirty_snapshot = False
        self._dirty_checkpoint = False
        self._next_snapshot = 0.0
        self._next_checkpoint = 0.0
        self._next_rerun = 0.0
        self._rays_total = 0
        self._ray_seconds = 0.0
        self._last_stamp = 0
        self._checkpoints = 0
        self._pair: _OpenPair | None = None
        self._incomplete = 0
        self._lock = threading.Lock()
        self._windowed = grid_config.window.enabled
        self._handoff_pub = None
        self._handoffs_out = 0
        self._handoffs_in = 0
        self._recentres_checkpointed = 0

    # ------------------------------------------------------------ lifecycle
    def warm_up(self) -> None:
        # Compile every kernel on a scratch grid before subscribing.
        cs = self.spec.cell_size
        for forgetting in (Forgetting(), Forgetting(enabled=True, unsensed=0.01)):
            scratch = self._grid_class()(GridSpec((0, 0, 0), cs, (4, 4, 4)), forgetting=forgetting)
            pts = np.array([[3.5, 2.5, 1.5]]) * cs
            scratch.insert_points((0.01, 0.01, 0.01), pts)
            d = self.model.fb / self.model.min_range_m * 0.9
            for rays in ("thin", "fat"):
                scratch.insert_stereo(
                    (0.01, 0.01, 0.01), (0.02, 0.01, 0.01), pts, [1.0], [d], self.model, rays=rays
                )
        if self.cfg.handoff_from:
            scratch = self._grid_class()(GridSpec((0, 0, 0), cs, (4, 4, 4)))
            scratch.add_block((0, 0, 0), np.ones((2, 2, 2), np.int16))
        if self._windowed:  # a move: the hand-off's blocks, the removal and the rehash
            from stereogrid.grid.window import WindowedEvidenceGrid

            spec = GridSpec((0, 0, 0), cs, (96, 32, 16))  # bricks of 16: a window of 2 x 2
            scratch = WindowedEvidenceGrid(spec, size_m=(32 * cs, 32 * cs, 16 * cs),
                                           margin_m=0.0, centre=(16 * cs, 16 * cs, 0))  # fmt: skip
            scratch.insert_points((cs, cs, cs), [[3 * cs, 2 * cs, 2 * cs]])
            scratch.follow((90 * cs, 16 * cs, cs))
            scratch.take_handoff()
        self.grid = self._restore()
        self.metrics.update(
            grid_cells=float(self.spec.n_cells),
            grid_bytes=float(self.grid.memory_bytes),
            checkpoints_written=0.0,
        )

    def _grid_class(self):
        if self.cfg.kind == "sparse":
            from stereogrid.grid.sparse import SparseEvidenceGrid

            return SparseEvidenceGrid
        return EvidenceGrid

    def _window_settings(self) -> dict:
        w = self.cfg.window
        return {"size_m": tuple(w.size_m), "margin_m": w.margin_m, "outside": w.outside}

    def _new_grid(self) -> EvidenceGrid:
        kwargs = {
            "clamp": tuple(self.cfg.clamp),
            "forgetting": Forgetting(**vars(self.cfg.forgetting)),
        }
        if self._windowed:
            from stereogrid.grid.window import WindowedEvidenceGrid

            return WindowedEvidenceGrid(self.spec, **kwargs, **self._window_settings())
        return self._grid_class()(self.spec, **kwargs)

    def _load_checkpoint(self, path: Path) -> EvidenceGrid:
        grid = self._grid_class().load(path, forgetting=Forgetting(**vars(self.cfg.forgetting)))
        if self._windowed and grid.spec == self.spec:
            from stereogrid.grid.window import WindowedEvidenceGrid

            grid = WindowedEvidenceGrid.from_sparse(grid, **self._window_settings())
        if grid.spec != self.spec:
            raise CheckpointError(
                f"checkpoint {path} holds a grid {grid.spec.describe()}, but this node is "
                f"configured for {self.spec.describe()}"
            )
        return grid

    def _restore(self) -> EvidenceGrid:
        """The newest sound checkpoint: the current file, else the one before it (kept beside it
        as NAME.prev); a refused one is set aside with its reason in the status."""
        path = Path(self.cfg.checkpoint_path) if self.cfg.checkpoint_path else None
        if path is None:
            return self._new_grid()
        prev = previous_path(path)
        if not path.exists() and not prev.exists():
            return self._new_grid()
        refused = ""
        grid = None
        if path.exists():
            try:
                grid = self._load_checkpoint(path)
            except CheckpointError as exc:
                refused = str(exc)
        if grid is None and prev.exists():
            try:
                grid = self._load_checkpoint(prev)
            except CheckpointError as exc:
                refused = f"{refused}; the previous one too: {exc}" if refused else str(exc)
        if grid is None:
            if self.cfg.on_corrupt_checkpoint == "fail":
                log.error("refusing to start: %s", refused)
                raise SystemExit(
                    f"grid: refusing to start: {refused}; move it away, or set "
                    "on_corrupt_checkpoint=fresh to start an empty grid"
                ) from None
            aside = self._set_aside(path) if path.exists() else self._set_aside(prev)
            reason = f"checkpoint not loaded ({refused}); set aside as {aside.name}, starting empty"
            self.counters.error(reason)
            self.metrics["checkpoint_rejected"] = 1.0
            return self._new_grid()
        if refused:
            # the newest was damaged or foreign: the one before it is the map now
            aside = self._set_aside(path) if path.exists() else None
            kept = f"; the refused file is kept as {aside.name}" if aside else ""
            self.counters.error(
                f"checkpoint refused ({refused}); restored the previous one, {prev.name} "
                f"({grid.updates} sensings){kept}"
            )
            self.metrics.update(checkpoint_rejected=1.0, restored_previous=1.0)
        source = prev if refused else path
        log.info("restored %s from %s (%d sensings)", grid.spec.describe(), source, grid.updates)
        self.metrics["restored_sensings"] = float(grid.updates)
        # evidence up to the checkpoint's newest is in it: the stereo node's backlog sends it
        # again to a restarted grid, which must not count it twice
        self._restored_stamp_ns = grid.last_stamp_ns
        return grid

    @staticmethod
    def _set_aside(path: Path) -> Path:
        aside = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        os.replace(path, aside)
        return aside

    _restored_stamp_ns = 0
    _already_folded = 0

    def start(self) -> None:
        topic = self.cfg.evidence_topic or keys.topic(self.robot, "stereo", "evidence")
        message_cls = evidence_pb2.StereoEvidence
        if self.cfg.handoff_from:
            topic, message_cls = self.cfg.handoff_from, grid_pb2.GridSnapshot
        self._snap_pub = bus.Publisher(self.session, self.topic("snapshot"), grid_pb2.GridSnapshot)
        if self._windowed:
            self._handoff_pub = bus.Publisher(
                self.session, self.topic("handoff"), grid_pb2.GridSnapshot,
                block_when_congested=True, backlog=self.cfg.window.handoff_backlog,
            )  # fmt: skip
            self.metrics.update(handoffs_published=0.0, window_recentres=0.0)
        self._update_pub = bus.Publisher(self.session, self.topic("updates"), grid_pb2.GridUpdate)
        self._proc = bus.Procedure(
            self.session,
            self.procedure("snapshot"),
            grid_pb2.GridRegionQuery,
            grid_pb2.GridSnapshot,
            self._on_query,
            counters=self.counters,
        )
        self._sub = bus.Subscriber(
            self.session,
            topic,
            message_cls,
            counters=self.counters,
            queue_size=self.cfg.queue_size,
            policy="block",
            wake=self.wake,
            recover=self.cfg.recover_evidence,
        )
        if self.cfg.use_localized_poses:
            self._pose_sub = bus.Subscriber(
                self.session,
                self.cfg.pose_topic or keys.topic(self.robot, "localize", "pose"),
                pose_pb2.PoseEstimate,
                counters=self.counters,
                callback=self._on_pose,
                validate=msg_to_pose_estimate,
                wake=self.wake,
            )
            self.metrics.update(pose_waits_timed_out=0.0, poses_applied_own=0.0)
        now = time.monotonic()
        self._next_checkpoint = now + self.cfg.checkpoint_period_s
        self._next_snapshot = now
        if self.rec is not None:
            self._log_model_picture()
        log.info("grid: %s; evidence from %s", self.spec.describe(), topic)

    def step(self) -> bool:
        item, self._held = self._held, None
        if item is None:
            item = self._sub.get(timeout=0.005)
            self._held_since = time.monotonic()
        worked = False
        if item is not None and self.cfg.handoff_from:
            self._add_handoff(item)
            worked = True
        elif item is not None and self._awaits_pose(item):
            self._held = item
        elif item is not None:
            self._handle(item)
            worked = True
        now = time.monotonic()
        pair = self._pair
        if pair is not None:
            if now - pair.last_part_s < self.cfg.part_timeout_s:
                return worked  # snapshots, checkpoints and views wait for the whole pair
            self._close_pair(
                f"no part for {self.cfg.part_timeout_s:g} s after part {pair.next_part - 1}"
            )
        if self.cfg.snapshot_period_s > 0 and self._dirty_snapshot and now >= self._next_snapshot:
            self._publish_snapshot()
            # the period counts from the put, not from before the snapshot was built: a build
            # that ran late must not make the next snapshot follow it closer than the period
            self._next_snapshot = time.monotonic() + self.cfg.snapshot_period_s
        if self.cfg.checkpoint_path and self._dirty_checkpoint and now >= self._next_checkpoint:
            self.checkpoint()
            self._next_checkpoint = now + self.cfg.checkpoint_period_s
        if self.rec is not None and now >= self._next_rerun and self._dirty_rerun:
            self._log_rerun()
            self._next_rerun = now + self.cfg.rerun_period_s
        self.metrics["queue_pending"] = float(self._sub.pending())
        return worked

    _dirty_rerun = False

    def stop(self) -> None:
        if self._sub is not None:
            self._sub.close()
        if self._pose_sub is not None:
            self._pose_sub.close()
        if self._held is not None:  # evidence that waited for its pose is thrown, not lost
            item, self._held = self._held, None
            self._handle(item)
        if self._proc is not None:
            self._proc.close()
        if self._pair is not None:
            self._close_pair("the node stopped before its last part")
        if self._handoff_pub is not None:
            if self.cfg.window.handoff_at_stop and self.grid.n_bricks:
                self._publish_handoff(self.grid.handoff_all())
                self._dirty_checkpoint = True
            self._publish_handoff()  # what is left pending
        if self.grid is not None and self.cfg.checkpoint_path and self._dirty_checkpoint:
            self.checkpoint()
        if self._snap_pub is not None:
            self._snap_pub.close()
        if self._update_pub is not None:
            self._update_pub.close()
        if self._handoff_pub is not None:
            self._handoff_pub.close()
        if self.grid is not None:
            self.grid.close()

    # ------------------------------------------------------------ work
    def _on_pose(self, item) -> None:
        est = msg_to_pose_estimate(item.message)
        T = est.correction
        with self._lock:
            self._correction = T
            self._corrections[est.stamp_ns] = T
            while len(self._corrections) > 64:
                self._corrections.popitem(last=False)
            self._pose_timeouts_in_row = 0
        self.metrics["pose_correction_m"] = float(np.linalg.norm(T[:3, 3]))

    def _awaits_pose(self, item) -> bool:
        """Whether a pair's first part still waits for localize's estimate of its frame."""
        if not self.cfg.use_localized_poses or self.cfg.pose_wait_s <= 0 or self._pair is not None:
            return False
        with self._lock:
            if item.message.header.stamp_ns in self._corrections:
                return False
            if self.grid.updates == 0 or self._pose_timeouts_in_row >= 2:
                return False
            if time.monotonic() - self._held_since < self.cfg.pose_wait_s:
                return True
            self._pose_timeouts_in_row += 1
        self.metrics["pose_waits_timed_out"] += 1.0
        log.info("grid: no pose estimate for frame stamp %d; the latest correction goes",
                 item.message.header.stamp_ns)  # fmt: skip
        return False

    def _correction_for(self, stamp_ns: int) -> np.ndarray | None:
        own = self._corrections.get(stamp_ns)
        if own is not None:
            self.metrics["poses_applied_own"] = self.metrics.get("poses_applied_own", 0.0) + 1.0
            return own
        return self._correction

    def _handle(self, item) -> None:
        t0 = time.perf_counter()
        msg = item.message
        parts, part = max(1, msg.parts), msg.part
        if 0 < msg.header.stamp_ns <= self._restored_stamp_ns:
            self._already_folded += 1
            self.metrics["evidence_already_in_checkpoint"] = float(self._already_folded)
            return
        try:
            ev = msg_to_evidence(msg)  # refuses a part beyond the pair's parts
            baseline = float(np.linalg.norm(ev.right_origin - ev.left_origin))
            want = self.model.baseline_m
            if abs(baseline - want) > self.cfg.baseline_tolerance * want:
                raise MessageError(
                    f"camera centres are {baseline:.4f} m apart; the sensor model's baseline is "
                    f"{want:.4f} m"
                )
            pair = self._pair
            if pair is not None and (pair.stamp_ns, pair.frame_index) == (
                ev.stamp_ns,
                ev.frame_index,
            ):
                if part < pair.next_part:
                    raise MessageError(
                        f"part {part} of frame {ev.frame_index} again (part {pair.next_part} "
                        "was next)"
                    )
            elif pair is not None:
                self._close_pair(f"frame {ev.frame_index} began after part {pair.next_part - 1}")
                pair = None
            if pair is None:
                self._check_new_pair(ev)
            with self._lock:
                if pair is None:
                    correction = self._correction_for(ev.stamp_ns)
                    if self._windowed:  # the window follows the pair's left camera
                        moved = ev.moved(correction) if correction is not None else ev
                        self.grid.follow(moved.left_origin)
                    self.grid.begin_sensing()
                    pair = self._pair = _OpenPair(
                        ev.stamp_ns, ev.frame_index, parts, part, part == 0, time.monotonic(),
                        msg.frame_published_ns, correction,
                    )  # fmt: skip
                if pair.correction is not None:
                    ev = ev.moved(pair.correction)
                stats = self.grid.insert_stereo(
                    ev.left_origin, ev.right_origin, ev.endpoints, ev.weights, ev.disparities,
                    self.model, rays=self.cfg.rays, threads=self.cfg.threads,
                )  # fmt: skip
        except (MessageError, ValueError) as exc:
            self.counters.reject(f"{item.key}: {exc}")
            pair = self._pair
            if pair is not None and part == parts - 1 and msg.frame_index == pair.frame_index:
                # no later part of this pair can come: close it now, not at the timeout
                self._close_pair(f"its last part ({part}) was rejected: {exc}")
            return
        dt = time.perf_counter() - t0
        pair.complete &= part == pair.next_part
        pair.next_part = part + 1
        pair.last_part_s = time.monotonic()
        pair.rays += stats.rays
        pair.skipped += stats.skipped
        pair.cell_updates += stats.cell_updates
        pair.insert_s += dt
        pair.folded += 1
        self._rays_total += stats.rays
        self._ray_seconds += dt
        self._last_stamp = ev.stamp_ns
        self.grid.last_stamp_ns = max(self.grid.last_stamp_ns, ev.stamp_ns)
        if pair.next_part == pair.parts:
            self._close_pair(None, item.recv_ns)

    def _check_new_pair(self, ev) -> None:
        """MessageError for a pair the grid must not fold: a frame_index its GridUpdate cannot
        carry (uint32), the pair just folded again, or a stamp that runs backwards while the
        frame_index goes forward (a replay that starts over, both going back, is taken)."""
        if ev.frame_index > 0xFFFFFFFF:
            raise MessageError(
                f"frame_index {ev.frame_index} does not fit the uint32 of GridUpdate"
            )
        check_pair_order(self._last_pair_key, ev.stamp_ns, ev.frame_index, "folded")

    _last_pair_key: tuple[int, int] | None = None

    def _close_pair(self, missing: str | None, recv_ns: int | None = None) -> None:
        """End the open pair's sensing and publish its update; missing says why it is cut short
        (None: its last part came, recv_ns when)."""
        pair, self._pair = self._pair, None
        self._last_pair_key = (pair.stamp_ns, pair.frame_index)
        with self._lock:
            self.grid.end_sensing(threads=self.cfg.threads)
        if missing is not None or not pair.complete:
            self._incomplete += 1
            log.warning(
                "grid: frame %d folded with %d of its %d parts (%s)",
                pair.frame_index, pair.folded, pair.parts, missing or "parts missing or out of order",
            )  # fmt: skip
        self._dirty_snapshot = self._dirty_checkpoint = self._dirty_rerun = True
        self._publish_update(pair)
        if self._handoff_pub is not None:
            moved = self.grid.recentres != self._recentres_checkpointed
            self._publish_handoff()
            if moved and self.cfg.checkpoint_path:
                # the bricks the window left are the base's now: a checkpoint that still held
                # them would hand them off again after a crash (the base would count them twice)
                self.checkpoint()
                self._recentres_checkpointed = self.grid.recentres
        self.counters.add(processed=1)
        if recv_ns is not None:
            self.counters.latency((time.monotonic_ns() - recv_ns) * 1e-6)
        dt = pair.insert_s
        self.metrics.update(
            rays_per_s=pair.rays / dt if dt > 0 else 0.0,
            rays_per_s_mean=self._rays_total / self._ray_seconds if self._ray_seconds else 0.0,
            rays_total=float(self._rays_total),
            rays_last=float(pair.rays),
            hypotheses_skipped=float(pair.skipped),
            cell_updates_last=float(pair.cell_updates),
            sensings=float(self.grid.updates),
            insert_ms=dt * 1e3,
            parts_last=float(pair.folded),
            pairs_incomplete=float(self._incomplete),
        )
        if self.rec is not None:
            recording.set_time(self.rec, pair.stamp_ns, pair.frame_index)

    def _publish_update(self, pair: _OpenPair) -> None:
        """The small per-sensing notice, out before any snapshot is built."""
        sensings = self.grid.updates
        msg = grid_update_to_msg(
            header=codec.header(pair.stamp_ns, sensings, "world", self.source),
            sensings=sensings,
            frame_index=pair.frame_index,  # a uint32 from the StereoEvidence it came in
            rays=pair.rays,
            cell_updates=pair.cell_updates,
            insert_ms=pair.insert_s * 1e3,
            map_id=self.cfg.map_id,
            frame_published_ns=pair.frame_published_ns,
        )
        self._update_pub.put(msg)

    # ------------------------------------------------------------ the window's hand-offs
    def _publish_handoff(self, blocks=None) -> None:
        """The blocks the window handed off (default: those pending), one GridSnapshot region
        each, numbered by header.seq."""
        with self._lock:
            blocks = self.grid.take_handoff() if blocks is None else blocks
            updates = self.grid.updates
        for offset, block in blocks:
            self._handoffs_out += 1
            header = codec.header(self._last_stamp or time.time_ns(), self._handoffs_out,
                                  "world", self.source)  # fmt: skip
            self._handoff_pub.put(snapshot_to_msg(
                self.spec, block, evidence_scale=EVIDENCE_SCALE, header=header, updates=updates,
                map_id=self.cfg.map_id, offset=offset,
                compression=_COMPRESSION[self.cfg.snapshot_compression],
            ))  # fmt: skip
        g = self.grid
        self.metrics.update(
            handoffs_published=float(self._handoffs_out),
            window_recentres=float(g.recentres),
            window_bricks=float(g.n_bricks),
            handed_off_bricks=float(g.handed_off_bricks),
            clipped_cells=float(g.clipped_cells),
            grid_bytes=float(g.memory_bytes),
        )

    def _add_handoff(self, item) -> None:
        """A robot's hand-off (GridSnapshot region) added to this base's map."""
        from stereogrid.grid.window import lattice_offset

        try:
            snap = msg_to_snapshot(item.message)
            if snap.evidence_scale != EVIDENCE_SCALE:
                raise MessageError(
                    f"evidence_scale {snap.evidence_scale:g}, this map's is {EVIDENCE_SCALE}"
                )
            shift = lattice_offset(snap.spec, self.spec)
        except (MessageError, ValueError) as exc:
            self.counters.reject(f"{item.key}: hand-off refused: {exc}")
            return
        t0 = time.perf_counter()
        with self._lock:
            got = self.grid.add_block(np.asarray(snap.offset) + shift, snap.evidence)
            self.grid.updates += 1
            self.grid.last_stamp_ns = max(self.grid.last_stamp_ns, snap.stamp_ns)
        self._handoffs_in += 1
        self._last_stamp = max(self._last_stamp, snap.stamp_ns)
        self._dirty_snapshot = self._dirty_checkpoint = self._dirty_rerun = True
        self.counters.add(processed=1)
        m = self.metrics
        m["handoffs_added"] = float(self._handoffs_in)
        m["handoff_cells_changed"] = m.get("handoff_cells_changed", 0.0) + got["cells_changed"]
        m["handoff_cells_outside"] = m.get("handoff_cells_outside", 0.0) + got["cells_outside"]
        m["handoff_ms"] = (time.perf_counter() - t0) * 1e3
        m["grid_bytes"] = float(self.grid.memory_bytes)
        m["sensings"] = float(self.grid.updates)

    def checkpoint(self) -> None:
        t0 = time.perf_counter()
        with self._lock:
            blob_grid = self.grid.copy()
        blob_grid.save(self.cfg.checkpoint_path, keep_previous=True)
        self._dirty_checkpoint = False
        self._checkpoints += 1
        self.metrics.update(
            checkpoints_written=float(self._checkpoints),
            checkpoint_ms=(time.perf_counter() - t0) * 1e3,
            checkpoint_sensings=float(blob_grid.updates),
        )

    def _snapshot(
        self, min_corner=None, max_corner=None, compression=None
    ) -> grid_pb2.GridSnapshot:
        with self._lock:
            if min_corner is None and self._windowed:  # the whole window: what the robot holds
                offset, data = self.grid.window_region()
            elif min_corner is None:
                data, offset = self.grid.data.copy(), (0, 0, 0)
            else:
                offset, data = self.grid.region_cells(min_corner, max_corner)
                if min(data.shape) == 0:
                    raise bus.BadRequest(
                        f"region {list(min_corner)} .. {list(max_corner)} lies outside the grid"
                    )
            updates = self.grid.updates
        header = codec.header(self._last_stamp or time.time_ns(), updates, "world", self.source)
        return snapshot_to_msg(
            self.spec, data, evidence_scale=EVIDENCE_SCALE, header=header, updates=updates,
            map_id=self.cfg.map_id, offset=offset,
            compression=_COMPRESSION[self.cfg.snapshot_compression] if compression is None else compression,
        )  # fmt: skip

    def _publish_snapshot(self) -> None:
        msg = self._snapshot()
        self._snap_pub.put(msg)
        self._dirty_snapshot = False
        self.metrics["snapshot_bytes"] = float(len(msg.evidence.data))

    def _on_query(self, msg: grid_pb2.GridRegionQuery) -> grid_pb2.GridSnapshot:
        query = msg_to_region_query(msg)  # a MessageError answers bad_request
        if query.whole:
            return self._snapshot(compression=query.compression)
        return self._snapshot(query.min_corner, query.max_corner, query.compression)

    # ------------------------------------------------------------ rerun
    def _log_model_picture(self) -> None:
        import rerun as rr

        img = self.model.picture(self.spec.cell_size)
        self.rec.log("world/grid/sensor_model", rr.Image(img), static=True)

    def _log_rerun(self) -> None:
        import rerun as rr

        with self._lock:
            view = self.grid.copy()
        xyz, rgb, _ = export.occupied_points(view, self.cfg.thresholds.occupied)
        self.rec.log(
            "world/grid/occupied",
            rr.Boxes3D(
                centers=xyz.astype(np.float32),
                half_sizes=np.full((len(xyz), 3), self.spec.cell_size / 2, np.float32),
                colors=rgb,
            ),
        )
        for axis, name in enumerate("xyz"):
            idx = self.spec.dims[axis] // 2
            self.rec.log(f"world/grid/slices/{name}", rr.Image(export.slice_image(view, axis, idx)))
        counts = view.counts(self.cfg.thresholds.occupied, self.cfg.thresholds.free)
        for key, value in counts.items():
            recording.log_stat(self.rec, "grid", f"{key}_cells", value)
        self.metrics.update({f"{k}_cells": float(v) for k, v in counts.items()})
        self._dirty_rerun = False
