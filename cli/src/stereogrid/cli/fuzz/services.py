"""The four services' campaigns: how each is brought into a state worth keeping (from the conform
kit's inputs: the synthetic office's frames, evidence and map), how its state is read back over
the bus, and its hostile cases."""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from stereogrid.cli.conform import inputs, kit
from stereogrid.cli.conform.grid import GridContract
from stereogrid.cli.conform.localize import LocalizeContract
from stereogrid.cli.conform.planner import SPEC as WALL_SPEC
from stereogrid.cli.conform.planner import PlannerContract, _query, robot, wall_map
from stereogrid.cli.conform.stereo import StereoContract
from stereogrid.messages import codec
from stereogrid.messages.grid import snapshot_to_msg
from stereogrid.runtime import bus
from stereogrid.v1 import (
    array_pb2,
    calibration_pb2,
    evidence_pb2,
    geometry_pb2,
    grid_pb2,
    image_pb2,
    planner_pb2,
    pose_pb2,
    status_pb2,
    stereo_frame_pb2,
)

from . import evidence as evm
from .campaign import (
    Campaign,
    Case,
    FuzzError,
    call_msg,
    digest,
    generic_calls,
    generic_puts,
    mutate,
    put_msg,
)

NAN, INF = float("nan"), float("inf")


def _wait(predicate, timeout: float, what: str, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc is not None and proc.exited():
            raise FuzzError(f"the service exited with code {proc.returncode} while {what}"
                            f"{proc.tail()}")  # fmt: skip
        if time.monotonic() > deadline:
            raise FuzzError(f"timed out after {timeout:g} s {what}")
        time.sleep(0.02)


# ---------------------------------------------------------------- grid snapshots (as input)


def _snapshot_mutations(map_msg: grid_pb2.GridSnapshot, with_spec_changes: bool):
    """(kind, mutation) of a GridSnapshot that every consumer must refuse; with_spec_changes adds
    a well-formed map of another spec or scale (refused by a consumer that holds its map)."""

    def short(m, rng):
        m.evidence.shape[:] = [m.spec.nx, m.spec.ny, m.spec.nz + 1]

    out = [
        ("evidence shape one layer over its spec", short),
        ("evidence data 2 bytes short", lambda m, rng: setattr(m.evidence, "data", m.evidence.data[:-2])),
        ("cell size NaN", lambda m, rng: setattr(m.spec, "cell_size_m", NAN)),
        ("cell size zero", lambda m, rng: setattr(m.spec, "cell_size_m", 0.0)),
        ("cell size negative", lambda m, rng: setattr(m.spec, "cell_size_m", -0.05)),
        ("origin infinite", lambda m, rng: setattr(m.spec.origin, "x", INF)),
        ("dims zero", lambda m, rng: setattr(m.spec, "nz", 0)),
        ("dims 2^31 each", lambda m, rng: (setattr(m.spec, "nx", 2**31), setattr(m.spec, "ny", 2**31))),
        ("evidence scale NaN", lambda m, rng: setattr(m, "evidence_scale", NAN)),
        ("evidence scale negative", lambda m, rng: setattr(m, "evidence_scale", -256.0)),
        ("evidence as float64", lambda m, rng: (setattr(m.evidence, "dtype", array_pb2.D_TYPE_FLOAT64))),
        ("region offset beyond the map", lambda m, rng: setattr(m, "offset_i", 2**32 - 1)),
        ("corrupt zstd evidence", lambda m, rng: (setattr(m.evidence, "compression", array_pb2.COMPRESSION_ZSTD),
                                                   setattr(m.evidence, "data", rng.randbytes(512)))),
        ("evidence shape 2^40 cells", lambda m, rng: m.evidence.shape.__setitem__(0, 2**40)),
    ]  # fmt: skip
    if with_spec_changes:
        out += [
            ("a map of another cell size", lambda m, rng: setattr(m.spec, "cell_size_m", m.spec.cell_size_m * 2)),
            ("a map of another evidence scale", lambda m, rng: setattr(m, "evidence_scale", m.evidence_scale * 2)),
        ]  # fmt: skip
    return out


def _mutations(name, key, good, mutations):
    def make(kind, fn):
        return lambda rng: Case(
            f"{name}: {kind}", [put_msg(key, mutate(good(), lambda m: fn(m, rng)))]
        )

    return [(f"{name}: {k}", make(k, fn)) for k, fn in mutations]


def _call_mutations(name, key, good, reply_cls, mutations):
    def make(kind, fn):
        return lambda rng: Case(
            f"{name}: {kind}", call=call_msg(key, mutate(good(), lambda m: fn(m, rng)), reply_cls)
        )

    return [(f"{name}: {k}", make(k, fn)) for k, fn in mutations]


# ---------------------------------------------------------------- evidence consumers


class _EvidenceCampaign(Campaign):
    """Grid and localize: evidence of the office's pairs, mutated one field at a time."""

    frames = 2
    rate_hz = 10.0  # the camera's rated pair rate
    valid_mutations: tuple[str, ...] = ()  # mutations this service takes (its contract allows)

    def _evidence_setup(self) -> None:
        o = self.office = inputs.office(3)
        self.evidence = [inputs.truth_evidence(o, i) for i in range(3)]
        self.ev_pub = bus.Publisher(self.session, self.key("stereo", "evidence"),
                                    evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
        if not self.ev_pub.wait_for_subscribers(timeout=30, settle=0.3):
            raise FuzzError("nobody subscribed to the evidence within 30 s")
        self._stamp_bump = 0
        self.last_good: list[evidence_pb2.StereoEvidence] = []

    def pair(self, i: int, *, stamp_offset: int = 0, frame_index: int | None = None):
        ev = self.evidence[i]
        m = inputs.evidence_message(self.office, i, ev, seq=i)
        m.header.stamp_ns += stamp_offset
        if frame_index is not None:
            m.frame_index = frame_index
        return m

    def fresh(self) -> evidence_pb2.StereoEvidence:
        """A valid pair newer than any sent (mutated, it must be refused for its mutation)."""
        self._stamp_bump += 1000
        last = self.last_good[-1]
        return self.pair(self.frames - 1, stamp_offset=self._stamp_bump + 10**9,
                         frame_index=last.frame_index + self._stamp_bump)  # fmt: skip

    def evidence_kinds(self):
        key = self.key("stereo", "evidence")
        out = generic_puts("evidence", key, self.fresh, self.key("stereo", "evidence", self.other_robot),
                           self.rate_hz)  # fmt: skip
        out += _mutations("evidence", key, self.fresh,
                          [(k, f) for k, f in evm.MUTATIONS if k not in self.valid_mutations])  # fmt: skip

        def duplicate(rng):
            return Case(
                "evidence: a duplicate of the last pair", [put_msg(key, self.last_good[-1])]
            )

        def backwards(rng):
            last = self.last_good[-1]
            m = self.pair(0, stamp_offset=last.header.stamp_ns - self.office.pairs[0].stamp_ns - 1,
                          frame_index=last.frame_index + 1)  # fmt: skip
            return Case("evidence: timestamp running backwards", [put_msg(key, m)])

        out += [("evidence: a duplicate of the last pair", duplicate),
                ("evidence: timestamp running backwards", backwards)]  # fmt: skip
        return out


class GridCampaign(_EvidenceCampaign):
    service = "grid"
    command: ClassVar[list[str]] = [
        *GridContract.implementations["ours"],
        "--set",
        "snapshot_period_s=0",
    ]
    regressions = ("evidence: frame_index at uint64 max", "evidence: a duplicate of the last pair",
                   "evidence: timestamp running backwards", "evidence: parts at uint32 max",
                   "evidence: header frame_id not world")  # fmt: skip

    def prepare(self) -> None:
        self._evidence_setup()
        self.updates = kit.Capture(self.session, self.key("grid", "updates"))
        for i in range(self.frames):
            n = len(self.updates)
            m = self.pair(i)
            self.ev_pub.put(m)
            self.last_good.append(m)
            _wait(lambda n=n: len(self.updates) > n, 120, f"waiting for pair {i}'s GridUpdate",
                  self.proc)  # fmt: skip

    def state(self) -> str:
        kind, snap = self.call(
            call_msg(self.procedure("snapshot"), grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot),
            timeout=self.step_s,
        )
        if kind != "ok":
            raise FuzzError(f"the snapshot procedure answered {kind}: {snap}")
        ev = codec.msg_to_array(snap.evidence)
        return digest(snap.updates, ev.shape, ev.tobytes())

    def kinds(self):
        q = self.procedure("snapshot")

        def good():
            return grid_pb2.GridRegionQuery(min_corner=geometry_pb2.Vector3(x=0.5, y=0.5, z=0.1),
                                            max_corner=geometry_pb2.Vector3(x=1.5, y=1.5, z=0.5))  # fmt: skip

        def corner(which, **xyz):
            def f(m, rng):
                getattr(m, which).CopyFrom(geometry_pb2.Vector3(**xyz))

            return f

        out = self.evidence_kinds()
        out += generic_calls("snapshot rpc", q, good, grid_pb2.GridSnapshot, empty_is_bad=False)
        out += _call_mutations("snapshot rpc", q, good, grid_pb2.GridSnapshot, [
            ("a NaN corner", corner("min_corner", x=NAN, y=0, z=0)),
            ("an infinite corner", corner("max_corner", x=INF, y=1, z=1)),
            ("corners of 1e300 m", corner("max_corner", x=1e300, y=1e300, z=1e300)),
            ("max below min", corner("max_corner", x=0.1, y=0.1, z=0.05)),
            ("a region outside the grid", lambda m, rng: (corner("min_corner", x=-50, y=-50, z=-50)(m, rng),
                                                          corner("max_corner", x=-40, y=-40, z=-40)(m, rng))),
            ("only one corner", lambda m, rng: m.ClearField("max_corner")),
            ("compression code unknown", lambda m, rng: setattr(m, "compression", 42)),
        ])  # fmt: skip
        return out

    def after(self):
        n = len(self.updates)
        m = self.fresh()
        self.ev_pub.put(m)
        ok = self.updates.wait(lambda s: len(s) > n, self.step_s)
        return ok, ("a good pair after the campaign still gets its GridUpdate" if ok
                    else "no GridUpdate for a good pair after the campaign")  # fmt: skip

    def close(self) -> None:
        for x in ("updates", "ev_pub"):
            if hasattr(self, x):
                getattr(self, x).close()


class LocalizeCampaign(_EvidenceCampaign):
    service = "localize"
    command: ClassVar[list[str]] = list(LocalizeContract.implementations["ours"])
    valid_mutations = ("frame_index at uint64 max",)  # PoseEstimate carries a uint64
    regressions = ("evidence: baseline 10x the rig's", "evidence: camera centres coincide",
                   "evidence: a duplicate of the last pair", "evidence: timestamp running backwards",
                   "evidence: parts at uint32 max")  # fmt: skip

    def prepare(self) -> None:
        self._evidence_setup()
        o = self.office
        ev, scale = inputs.truth_map(o)
        self.map_msg = snapshot_to_msg(
            inputs.OFFICE_SPEC, ev, evidence_scale=scale,
            header=codec.header(o.pairs[0].stamp_ns, 0, "world", "grid/fuzz"), updates=1,
            map_id="office_truth", compression=array_pb2.COMPRESSION_ZSTD,
        )  # fmt: skip
        self.snap_pub = bus.Publisher(
            self.session, self.key("grid", "snapshot"), grid_pb2.GridSnapshot
        )
        self.snap_pub.wait_for_subscribers(timeout=10, settle=0.3)
        self.snap_pub.put(self.map_msg)
        self.poses = kit.Capture(self.session, self.key("localize", "pose"))
        time.sleep(0.5)
        for i in range(self.frames):
            n = len(self.poses)
            m = self.pair(i)
            self.ev_pub.put(m)
            self.last_good.append(m)
            _wait(lambda n=n: len(self.poses) > n, 120, f"waiting for pair {i}'s PoseEstimate",
                  self.proc)  # fmt: skip

    def state(self) -> str:
        s = self.status()
        last = self.poses.since(max(0, len(self.poses) - 1))
        return digest(len(self.poses), last[0].payload if last else b"",
                      s.processed if s else None)  # fmt: skip

    def kinds(self):
        key = self.key("grid", "snapshot")
        out = self.evidence_kinds()
        out += _mutations("map", key, lambda: self.map_msg, _snapshot_mutations(self.map_msg, True))
        out.append(("map: another robot's key", lambda rng: Case(
            "map: another robot's key",
            [put_msg(self.key("grid", "snapshot", self.other_robot), mutate(self.map_msg, lambda m: setattr(m.spec, "cell_size_m", 0.1)))],
            reject=False)))  # fmt: skip
        q = self.procedure("relocalize")

        def good():
            req = pose_pb2.RelocalizeRequest(window_m=0.5, window_deg=10)
            req.prior.CopyFrom(codec.matrix_to_transform(self.office.pairs[1].T_world_rig))
            return req

        out += generic_calls("relocalize rpc", q, good, pose_pb2.PoseEstimate, empty_is_bad=False)
        out += _call_mutations("relocalize rpc", q, good, pose_pb2.PoseEstimate, [
            ("a NaN prior rotation", lambda m, rng: setattr(m.prior.rotation, "w", NAN)),
            ("a prior quaternion of norm 3", lambda m, rng: setattr(m.prior.rotation, "w", 3.0)),
            ("an infinite prior translation", lambda m, rng: setattr(m.prior.translation, "x", INF)),
            ("a negative window", lambda m, rng: setattr(m, "window_m", -1.0)),
            ("an infinite window", lambda m, rng: setattr(m, "window_m", INF)),
            ("a window of 1e9 m", lambda m, rng: setattr(m, "window_m", 1e9)),
            ("a window of 1000 deg", lambda m, rng: setattr(m, "window_deg", 1000.0)),
            ("a NaN window", lambda m, rng: setattr(m, "window_deg", NAN)),
        ])  # fmt: skip
        out += [
            ("evidence: no t_world_rig", lambda rng: Case(
                "evidence: no t_world_rig",
                [put_msg(self.key("stereo", "evidence"), mutate(self.fresh(), lambda m: m.ClearField("t_world_rig")))])),
        ]  # fmt: skip
        return out

    def after(self):
        n = len(self.poses)
        self.ev_pub.put(self.fresh())
        ok = self.poses.wait(lambda s: len(s) > n, self.step_s)
        return ok, ("a good pair after the campaign still gets its PoseEstimate" if ok
                    else "no PoseEstimate for a good pair after the campaign")  # fmt: skip

    def close(self) -> None:
        for x in ("poses", "ev_pub", "snap_pub"):
            if hasattr(self, x):
                getattr(self, x).close()


# ---------------------------------------------------------------- planner


class PlannerCampaign(Campaign):
    service = "planner"
    command: ClassVar[list[str]] = list(PlannerContract.implementations["ours"])
    regressions = ("check_path rpc: 100000 segments",)
    rate_hz = 2.0  # the grid's snapshot rate

    def prepare(self) -> None:
        self.map_msg = snapshot_to_msg(WALL_SPEC, wall_map(), evidence_scale=256.0,
                                       header=codec.header(5_000, 0, "world", "grid/fuzz"),
                                       updates=1, map_id="wall")  # fmt: skip
        self.snap_pub = bus.Publisher(
            self.session, self.key("grid", "snapshot"), grid_pb2.GridSnapshot
        )
        if not self.snap_pub.wait_for_subscribers(timeout=30, settle=0.3):
            raise FuzzError("nobody subscribed to grid/snapshot within 30 s")
        self.snap_pub.put(self.map_msg)
        q = call_msg(self.procedure("check_path"), self._probe(), planner_pb2.PathCheck)
        deadline = time.monotonic() + 60
        while True:
            kind, rep = self.call(q, timeout=10)
            if kind == "ok":
                return
            if time.monotonic() > deadline:
                raise FuzzError(f"check_path never answered on the map: {kind} {rep}")
            time.sleep(0.2)

    @staticmethod
    def _probe():
        q = _query(2.5)
        q.header.stamp_ns = 0  # the reply carries the map's stamp: which map answered
        return q

    def state(self) -> str:
        kind, rep = self.call(call_msg(self.procedure("check_path"), self._probe(),
                                       planner_pb2.PathCheck), timeout=self.step_s)  # fmt: skip
        if kind != "ok":
            raise FuzzError(f"check_path answered {kind}: {rep}")
        return digest(rep.header.stamp_ns, list(rep.probabilities), rep.first_conflict_index)

    def kinds(self):
        key = self.key("grid", "snapshot")
        out = generic_puts("map", key, lambda: self.map_msg, self.key("grid", "snapshot", self.other_robot),
                           self.rate_hz)  # fmt: skip
        out += _mutations(
            "map", key, lambda: self.map_msg, _snapshot_mutations(self.map_msg, False)
        )
        out.append(("map: the same map again", lambda rng: Case(
            "map: the same map again", [put_msg(key, self.map_msg)], reject=False)))  # fmt: skip
        cp, pl = self.procedure("check_path"), self.procedure("plan")

        def good_plan():
            return planner_pb2.PlanRequest(
                header=codec.header(2_000), start=geometry_pb2.Pose2(x=0.5, y=0.6, yaw=0.0),
                goal=geometry_pb2.Pose2(x=2.5, y=0.6, yaw=0.0), robot=robot(), threshold=0.5,
                unknown_prior=0.5, timeout_s=5.0,
            )  # fmt: skip

        def seg_end(**kw):
            def f(m, rng):
                for k, v in kw.items():
                    setattr(m.path.segments[0].line.end, k, v)

            return f

        def arc(length, turn):
            def f(m, rng):
                m.path.segments[0].arc.length_m = length
                m.path.segments[0].arc.turn_rad = turn

            return f

        def many_segments(m, rng):
            end = m.path.segments[0].line.end
            for _ in range(100_000):
                m.path.segments.add().line.end.CopyFrom(end)

        def box(**kw):
            def f(m, rng):
                b = m.robot.boxes[0]
                for k, v in kw.items():
                    obj, attr = k.split("__")
                    setattr(getattr(b, obj) if obj != "b" else b, attr, v)

            return f

        def cylinder(radius, height, prob=1.0):
            def f(m, rng):
                c = m.robot.cylinders.add(radius_m=radius, height_m=height, probability=prob)
                c.base_centre.CopyFrom(geometry_pb2.Vector3(x=0, y=0, z=0.05))

            return f

        out += generic_calls(
            "check_path rpc", cp, self._probe, planner_pb2.PathCheck, empty_is_bad=True
        )
        out += _call_mutations("check_path rpc", cp, self._probe, planner_pb2.PathCheck, [
            ("threshold NaN", lambda m, rng: setattr(m, "threshold", NAN)),
            ("threshold negative", lambda m, rng: setattr(m, "threshold", -0.5)),
            ("threshold 2", lambda m, rng: setattr(m, "threshold", 2.0)),
            ("unknown_prior infinite", lambda m, rng: setattr(m, "unknown_prior", INF)),
            ("a NaN path start", lambda m, rng: setattr(m.path.start, "x", NAN)),
            ("a path end at infinity", seg_end(x=INF)),
            ("a path start 1e6 m out", lambda m, rng: setattr(m.path.start, "x", 1e6)),
            ("a path end 1e300 m out", seg_end(x=1e300)),
            ("an arc of 1e9 m", arc(1e9, 0.0)),
            ("an arc turning NaN", arc(1.0, NAN)),
            ("an arc of negative length", arc(-1.0, 0.5)),
            ("100000 segments", many_segments),
            ("no path", lambda m, rng: m.ClearField("path")),
            ("a robot box with a NaN corner", box(min_corner__x=NAN)),
            ("a robot box inside out", box(min_corner__x=0.5)),
            ("a robot box of probability 2", box(b__probability=2.0)),
            ("a robot box of probability -1", box(b__probability=-1.0)),
            ("a robot box 1e6 m wide", box(max_corner__x=1e6)),
            ("a robot cylinder of negative radius", cylinder(-0.2, 0.5)),
            ("a robot cylinder NaN high", cylinder(0.2, NAN)),
        ])  # fmt: skip
        out += generic_calls("plan rpc", pl, good_plan, planner_pb2.Plan, empty_is_bad=True)
        out += _call_mutations("plan rpc", pl, good_plan, planner_pb2.Plan, [
            ("a NaN start", lambda m, rng: setattr(m.start, "x", NAN)),
            ("an infinite goal yaw", lambda m, rng: setattr(m.goal, "yaw", INF)),
            ("a goal 1e6 m out", lambda m, rng: setattr(m.goal, "y", 1e6)),
            ("timeout negative", lambda m, rng: setattr(m, "timeout_s", -1.0)),
            ("timeout 1e9 s", lambda m, rng: setattr(m, "timeout_s", 1e9)),
            ("risk_weight negative", lambda m, rng: setattr(m, "risk_weight", -2.0)),
            ("no goal", lambda m, rng: m.ClearField("goal")),
            ("a robot box with an infinite corner", lambda m, rng: setattr(m.robot.boxes[0].max_corner, "z", INF)),
        ])  # fmt: skip
        return out

    def after(self):
        kind, rep = self.call(call_msg(self.procedure("check_path"), _query(1.0), planner_pb2.PathCheck),
                              timeout=self.step_s)  # fmt: skip
        ok = kind == "ok" and rep.collision_free
        return ok, ("a good check after the campaign still answers on the map" if ok
                    else f"a good check after the campaign answered {kind}: {rep}"[:160])  # fmt: skip

    def close(self) -> None:
        if hasattr(self, "snap_pub"):
            self.snap_pub.close()


# ---------------------------------------------------------------- stereo


class StereoCampaign(Campaign):
    service = "stereo"
    command: ClassVar[list[str]] = list(StereoContract.implementations["ours"])
    regressions = ("calibration: t_left_right quaternion of norm 2",)
    rate_hz = 10.0

    def prepare(self) -> None:
        self.office = inputs.office(2)
        self.calib_msg = self.office.calibration()
        self.calib = bus.Latched(self.session, self.key("camera", "calibration"),
                                 calibration_pb2.StereoCalibration)  # fmt: skip
        self.calib.put(self.calib_msg)
        self.pub = bus.Publisher(self.session, self.key("camera", "frames"),
                                 stereo_frame_pb2.StereoFrame, block_when_congested=True)  # fmt: skip
        self.cap = kit.Capture(self.session, self.key("stereo", "evidence"))
        if not self.pub.wait_for_subscribers(timeout=60, settle=0.3):
            raise FuzzError("nobody subscribed to camera/frames within 60 s")
        self.calib.put(self.calib_msg)
        time.sleep(0.3)
        self._probe_index = 1000
        self._cached: str | None = None
        self._state_at = -1

    def good_frame(self, i: int = 0) -> stereo_frame_pb2.StereoFrame:
        return self.office.frame(i)

    def state(self) -> str:
        """The evidence of the same good frame: the same while its calibration is the same.
        Read once per case (its `after` is the next case's `before`) unless frames came."""
        s = self.status()
        if self._cached is not None and s is not None and s.processed == self._state_at:
            return self._cached
        self._probe_index += 1
        m = self.good_frame(0)
        m.frame_index = self._probe_index
        n = len(self.cap)
        self.pub.put(m)

        def whole(samples):
            rows = [kit.decode_sample(x, evidence_pb2.StereoEvidence)[0] for x in samples[n:]]
            rows = [r for r in rows if r is not None and r.frame_index == self._probe_index]
            return bool(rows) and {r.part for r in rows} >= set(range(max(1, rows[0].parts)))

        if not self.cap.wait(whole, self.step_s * 3):
            raise FuzzError("no evidence for a good frame")
        rows = [kit.decode_sample(x, evidence_pb2.StereoEvidence)[0] for x in self.cap.since(n)]
        rows = [r for r in rows if r is not None and r.frame_index == self._probe_index]
        parts = [(r.part, r.endpoint.data, r.weight.data, r.disparity.data) for r in rows]
        self._cached = digest(sorted(parts))
        s, _ = self.fresh_status(time.time_ns(), self.step_s)
        self._state_at = s.processed if s else -1
        return self._cached

    def kinds(self):
        fk, ck = self.key("camera", "frames"), self.key("camera", "calibration")
        out = generic_puts("frame", fk, self.good_frame, self.key("camera", "frames", self.other_robot),
                           self.rate_hz)  # fmt: skip

        def image(side, **kw):
            def f(m, rng):
                for k, v in kw.items():
                    setattr(getattr(m, side), k, v)

            return f

        def nan_float_image(m, rng):
            a = np.zeros((m.left.height, m.left.width), np.float32)
            a[rng.randrange(a.shape[0]), rng.randrange(a.shape[1])] = NAN
            m.left.CopyFrom(codec.image_to_msg(a))

        def double_size(m, rng):
            for side in (m.left, m.right):
                a = codec.msg_to_image(side)
                side.CopyFrom(codec.image_to_msg(np.repeat(np.repeat(a, 2, 0), 2, 1)))

        out += _mutations("frame", fk, self.good_frame, [
            ("left image 1000 bytes short", lambda m, rng: setattr(m.left, "data", m.left.data[:-1000])),
            ("right image one row narrower than its data", image("right", width=639)),
            ("left image of zero width", image("left", width=0)),
            ("images 2^31 x 2^31 claimed", image("left", width=2**31, height=2**31)),
            ("pixel format unknown (99)", image("left", pixel_format=99)),
            ("pixel format RGB8 over mono data", image("right", pixel_format=image_pb2.PIXEL_FORMAT_RGB8)),
            ("a float image with a NaN pixel", nan_float_image),
            ("images twice the calibration's size", double_size),
            ("another calibration's frame", lambda m, rng: setattr(m, "calibration_id", "not_the_held_one")),
            ("t_world_rig quaternion NaN", lambda m, rng: setattr(m.t_world_rig.rotation, "x", NAN)),
            ("t_world_rig quaternion of norm 5", lambda m, rng: setattr(m.t_world_rig.rotation, "w", 5.0)),
            ("right image missing", lambda m, rng: m.ClearField("right")),
        ])  # fmt: skip
        out.append(("frame: the same frame twice", lambda rng: Case(
            "frame: the same frame twice", [put_msg(fk, self.good_frame(1))] * 2, reject=False)))  # fmt: skip
        out.append(("calibration: the same calibration again", lambda rng: Case(
            "calibration: the same calibration again", [put_msg(ck, self.calib_msg)], reject=False)))  # fmt: skip
        out += generic_puts("calibration", ck, lambda: self.calib_msg,
                            self.key("camera", "calibration", self.other_robot), 1.0)[:6]  # fmt: skip

        def rect(**kw):
            def f(m, rng):
                for k, v in kw.items():
                    setattr(m.rectified, k, v)

            return f

        out += _mutations("calibration", ck, lambda: self.calib_msg, [
            ("rectified fx NaN", rect(fx=NAN)),
            ("rectified fx zero", rect(fx=0.0)),
            ("rectified fy negative", rect(fy=-500.0)),
            ("rectified width zero", rect(width=0)),
            ("baseline zero", lambda m, rng: setattr(m, "baseline_m", 0.0)),
            ("baseline negative", lambda m, rng: setattr(m, "baseline_m", -0.1)),
            ("baseline infinite", lambda m, rng: setattr(m, "baseline_m", INF)),
            ("t_left_right quaternion of norm 2", lambda m, rng: setattr(m.t_left_right.rotation, "w", 2.0)),
            ("left camera fx NaN", lambda m, rng: setattr(m.left, "fx", NAN)),
            ("vertical shift NaN", lambda m, rng: setattr(m, "vertical_shift_px", NAN)),
        ])  # fmt: skip
        ak = self.procedure("check_alignment")
        out += generic_calls("check_alignment rpc", ak, status_pb2.Empty, status_pb2.NodeStatus,
                             empty_is_bad=False)[:2]  # fmt: skip
        return out

    def after(self):
        self._cached = None
        try:
            self.state()
        except FuzzError as exc:
            return False, str(exc)
        return True, "a good frame after the campaign still gets its evidence"

    def close(self) -> None:
        for x in ("cap", "pub", "calib"):
            if hasattr(self, x):
                getattr(self, x).close()


CAMPAIGNS = {
    c.service: c for c in (StereoCampaign, GridCampaign, LocalizeCampaign, PlannerCampaign)
}
SERVICES = tuple(CAMPAIGNS)
