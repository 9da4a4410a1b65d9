"""The grid node as a real process on a real zenoh loopback session: evidence in, snapshots out,
SIGKILL and restart from the last checkpoint, corrupt checkpoints refused, bad messages rejected."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from stereogrid.grid import EvidenceGrid, GridSpec
from stereogrid.messages import codec
from stereogrid.messages.evidence import evidence_to_msg, msg_to_evidence
from stereogrid.messages.grid import msg_to_snapshot
from stereogrid.runtime import bus, keys
from stereogrid.v1 import array_pb2, evidence_pb2, grid_pb2, pose_pb2, status_pb2

FB = 665.0 * 0.156
GRID_ARGS = ["--set", "dims=[60,60,30]", "--set", "cell_size=0.05", "--set", "origin=[0,-1.5,0]"]


def stereogrid_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("stereogrid")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "stereogrid.cli.main"]


def start_node(port, tmp_path, ckpt, *extra, name="node"):
    log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - closed by the caller via proc
    cmd = [
        *stereogrid_cmd(), "grid", "--mode", "peer", "--listen", "tcp/127.0.0.1:0",
        "--connect", f"tcp/127.0.0.1:{port}", *GRID_ARGS,
        "--set", f"checkpoint_path={ckpt}", "--set", "checkpoint_period_s=0.3",
        "--set", "snapshot_period_s=0.2", *extra,
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env=os.environ | {"SG_RERUN": "off"}
    )
    proc.log_path = tmp_path / f"{name}.log"
    return proc


def wait_ready(session, proc, timeout=60.0) -> grid_pb2.GridSnapshot:
    key = keys.procedure("robot1", "grid", "snapshot")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(
                f"node exited with {proc.returncode}:\n{proc.log_path.read_text()}"
            )
        try:
            return bus.call(
                session, key, grid_pb2.GridRegionQuery(), grid_pb2.GridSnapshot, timeout=1.0
            )
        except bus.RpcError:
            time.sleep(0.2)
    raise AssertionError(f"node not ready in {timeout} s:\n{proc.log_path.read_text()}")


def snapshot(session, query=None):
    return bus.call(
        session, keys.procedure("robot1", "grid", "snapshot"), query or grid_pb2.GridRegionQuery(),
        grid_pb2.GridSnapshot, timeout=5.0,
    )  # fmt: skip


def evidence(rng, seq, n=200):
    lo, ro = np.array([0.1, 0.078, 0.75]), np.array([0.1, -0.078, 0.75])
    ends = np.stack(
        [rng.uniform(1.0, 2.5, n), rng.uniform(-1.0, 1.0, n), rng.uniform(0.2, 1.3, n)], 1
    )
    disp = FB / (ends[:, 0] - 0.1)
    return evidence_to_msg(
        lo,
        ro,
        ends,
        rng.uniform(0.2, 1.0, n),
        disp,
        header=codec.header(time.time_ns(), seq, "world", "test"),
        frame_index=seq,
    )


def status(session) -> status_pb2.NodeStatus:
    found = bus.fetch_latest(
        session, keys.topic("robot1", "grid", "status"), status_pb2.NodeStatus, timeout=2.0
    )
    assert found, "no NodeStatus from the grid node"
    return next(iter(found.values()))


def stop(proc, sig=signal.SIGTERM, timeout=30):
    if proc.poll() is None:
        proc.send_signal(sig)
        proc.wait(timeout)


class Bus:
    def __init__(self):
        self.port = bus.free_port()
        self.session = bus.open_session(bus.loopback(self.port, listen=True))


@pytest.fixture
def loop():
    b = Bus()
    yield b
    b.session.close()


def test_sigkill_restart_restores_the_last_checkpoint_exactly(loop, tmp_path):
    session = loop.session
    ckpt = tmp_path / "grid.sggrid"
    rng = np.random.default_rng(0)
    pub = bus.Publisher(
        session,
        keys.topic("robot1", "stereo", "evidence"),
        evidence_pb2.StereoEvidence,
        block_when_congested=True,
    )
    published = []
    snap_sub = bus.Subscriber(
        session, keys.topic("robot1", "grid", "snapshot"), grid_pb2.GridSnapshot,
        # the publisher's zenoh timestamp: arrival times would fold in delivery jitter
        callback=lambda item: published.append((item.publish_ns * 1e-9, item.message.updates)),
    )  # fmt: skip
    updates = []  # the per-sensing GridUpdates, in arrival order
    update_sub = bus.Subscriber(
        session, keys.topic("robot1", "grid", "updates"), grid_pb2.GridUpdate,
        callback=lambda item: updates.append(item.message),
    )  # fmt: skip
    stamps = {}  # evidence stamp -> frame index, of everything published
    a = start_node(loop.port, tmp_path, ckpt, name="a")
    try:
        first = wait_ready(session, a)
        spec, data = region_and_evidence(first)
        assert spec.dims == (60, 60, 30) and not data.any()
        sent = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            msg = evidence(rng, sent)
            stamps[msg.header.stamp_ns] = sent
            pub.put(msg)
            sent += 1
            time.sleep(0.03)
            if ckpt.exists() and sent >= 40:
                break
        assert ckpt.exists(), a.log_path.read_text()
        for _ in range(10):  # keep evidence flowing while the node is killed
            msg = evidence(rng, sent)
            stamps[msg.header.stamp_ns] = sent
            pub.put(msg)
            sent += 1
            time.sleep(0.02)
        live = region_and_evidence(snapshot(session))[1]
        # One GridUpdate per sensing, in order, each naming the evidence it folded in.
        got = list(updates)
        assert [u.sensings for u in got] == list(range(1, len(got) + 1)), got[:3]
        assert len(got) >= 40
        assert all(stamps[u.header.stamp_ns] == u.frame_index for u in got)
        assert all(u.rays > 0 and u.cell_updates > 0 and u.insert_ms > 0 for u in got)
        # Snapshots were published while evidence flowed, no more often than every 0.2 s.
        assert len(published) >= 3 and published[-1][1] > 0, published
        gaps = np.diff([t for t, _ in published])
        assert gaps.min() > 0.15, gaps
        assert (live > 0).sum() > 100 and (live < 0).sum() > 1000
        a.send_signal(signal.SIGKILL)
        a.wait(10)
        killed_at = time.time()
    finally:
        stop(a, signal.SIGKILL)
    snap_sub.close()
    assert a.returncode == -signal.SIGKILL
    last = EvidenceGrid.load(ckpt)
    assert 0 < last.updates <= sent
    assert killed_at - ckpt.stat().st_mtime < 0.3 + 2.0  # at most about one interval old
    b = start_node(loop.port, tmp_path, ckpt, name="b")
    try:
        restored = wait_ready(session, b)
        spec, data = region_and_evidence(restored)
        assert restored.updates == last.updates
        np.testing.assert_array_equal(data, last.data)
        assert status(session).metrics["restored_sensings"] == last.updates
        # Bad input is rejected and counted; the grid is untouched.
        raw = session.declare_publisher(keys.topic("robot1", "stereo", "evidence"))
        raw.put(
            b"\x08\x96\x01 not protobuf", encoding=bus.encoding_for(evidence_pb2.StereoEvidence)
        )
        bad = evidence(rng, 999)
        bad.weight.CopyFrom(codec.array_to_msg(np.full(200, np.nan, np.float32)))
        pub.put(bad)
        short = evidence(rng, 1000)
        short.disparity.CopyFrom(codec.array_to_msg(np.ones(3, np.float32)))
        pub.put(short)
        far = evidence(rng, 1001)
        far.right_origin.CopyFrom(
            codec.vector_to_msg([0.1, -2.0, 0.75])
        )  # not the model's baseline
        pub.put(far)
        deadline = time.monotonic() + 10
        while status(session).rejected < 4 and time.monotonic() < deadline:
            time.sleep(0.3)
        st = status(session)
        assert st.rejected >= 4, st
        assert b.poll() is None
        np.testing.assert_array_equal(region_and_evidence(snapshot(session))[1], last.data)
        # A region query answers with its offset; a backwards box is a bad request.
        q = grid_pb2.GridRegionQuery(compression=array_pb2.COMPRESSION_ZLIB)
        q.min_corner.CopyFrom(codec.vector_to_msg([1.0, -0.5, 0.25]))
        q.max_corner.CopyFrom(codec.vector_to_msg([1.5, 0.5, 0.5]))
        region = snapshot(session, q)
        rspec, rdata = region_and_evidence(region)
        assert rspec.dims == (10, 20, 5) and rspec.origin == pytest.approx((1.0, -0.5, 0.25))
        assert (region.offset_i, region.offset_j, region.offset_k) == (20, 20, 5)
        assert msg_to_snapshot(region).spec == spec  # the whole grid's, the block at the offset
        np.testing.assert_array_equal(rdata, last.data[20:30, 20:40, 5:10])
        q.max_corner.CopyFrom(codec.vector_to_msg([0.0, -0.5, 0.25]))
        with pytest.raises(bus.RpcError, match="bad_request"):
            snapshot(session, q)
        # One more sensing, then SIGTERM: the shutdown checkpoint holds it.
        pub.put(evidence(rng, 2000))
        deadline = time.monotonic() + 10
        while snapshot(session).updates == last.updates and time.monotonic() < deadline:
            time.sleep(0.1)
        final = region_and_evidence(snapshot(session))[1]
        # the bad messages made no update; the good one after them did
        deadline = time.monotonic() + 5
        while updates[-1].frame_index != 2000 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert updates[-1].frame_index == 2000 and updates[-1].sensings == last.updates + 1
        assert not {999, 1000, 1001} & {u.frame_index for u in updates}
        stop(b)
        assert b.returncode == 0, b.log_path.read_text()
        after = EvidenceGrid.load(ckpt)
        assert after.updates == last.updates + 1
        np.testing.assert_array_equal(after.data, final)
    finally:
        stop(b, signal.SIGKILL)
        update_sub.close()


def test_corrupt_checkpoint_is_reported_never_loaded(loop, tmp_path):
    session = loop.session
    ckpt = tmp_path / "grid.sggrid"
    grid = EvidenceGrid(msg_to_snapshot_spec())
    grid.data[3, 4, 5] = 1234
    grid.save(ckpt)
    blob = bytearray(ckpt.read_bytes())
    blob[-5] ^= 0x55
    ckpt.write_bytes(bytes(blob))
    a = start_node(loop.port, tmp_path, ckpt, name="fail")
    try:
        a.wait(60)
    finally:
        stop(a, signal.SIGKILL)
    log = a.log_path.read_text()
    assert a.returncode != 0 and "checksum" in log and "refusing to start" in log, log
    assert ckpt.read_bytes() == bytes(blob)  # left alone for a person to look at
    b = start_node(loop.port, tmp_path, ckpt, "--set", "on_corrupt_checkpoint=fresh", name="fresh")
    try:
        snap = wait_ready(session, b)
        assert not region_and_evidence(snap)[1].any() and snap.updates == 0
        st = status(session)
        assert "checksum" in st.last_error and st.metrics["checkpoint_rejected"] == 1.0
        aside = [p for p in tmp_path.iterdir() if p.name.startswith("grid.sggrid.corrupt-")]
        assert len(aside) == 1 and aside[0].read_bytes() == bytes(blob)
    finally:
        stop(b, signal.SIGKILL)


def _another_grid(blob: bytes, ckpt: Path) -> bytes:
    other = EvidenceGrid(GridSpec((0.0, -1.5, 0.0), 0.05, (30, 30, 30)))
    other.save(ckpt.with_name("other.sggrid"))
    return ckpt.with_name("other.sggrid").read_bytes()


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (lambda blob, _: blob[:-5] + bytes([blob[-5] ^ 0x55]) + blob[-4:], "checksum"),
        (lambda blob, _: b"\x89PNG\r\n\x1a\n" + blob[8:], "bad magic"),  # another file
        (_another_grid, "holds a grid 30 x 30 x 30 cells"),  # another map's checkpoint
    ],
    ids=["bit-flip", "foreign-file", "another-grid"],
)
def test_a_refused_checkpoint_falls_back_to_the_previous_good_one(loop, tmp_path, damage, reason):
    """The newest checkpoint is damaged or foreign: the node (on_corrupt_checkpoint=fail, the
    default) starts from the one before it, says so in its status, keeps the refused file aside
    and goes on checkpointing; the good previous one stays."""
    from stereogrid.grid.persist import previous_path

    session = loop.session
    ckpt = tmp_path / "grid.sggrid"
    good = EvidenceGrid(msg_to_snapshot_spec())
    good.data[3, 4, 5] = 1234
    good.updates = 7
    good.save(ckpt)
    newer = EvidenceGrid(msg_to_snapshot_spec())
    newer.data[3, 4, 5] = 999
    newer.updates = 8
    newer.save(ckpt, keep_previous=True)  # the good one is now grid.sggrid.prev
    refused = damage(ckpt.read_bytes(), ckpt)
    ckpt.write_bytes(refused)
    node = start_node(loop.port, tmp_path, ckpt, name="fallback")
    try:
        snap = wait_ready(session, node)
        assert snap.updates == 7
        cells = region_and_evidence(snap)[1]
        assert cells[3, 4, 5] == 1234 and np.count_nonzero(cells) == 1
        st = status(session)
        assert reason in st.last_error and "restored the previous one" in st.last_error
        assert st.metrics["restored_previous"] == 1.0 and st.metrics["restored_sensings"] == 7
        aside = [p for p in tmp_path.iterdir() if p.name.startswith("grid.sggrid.corrupt-")]
        assert len(aside) == 1 and aside[0].read_bytes() == refused
        # one sensing more, then SIGTERM: its checkpoint holds 8, and the good one stays beside it
        pub = bus.Publisher(
            session, keys.topic("robot1", "stereo", "evidence"), evidence_pb2.StereoEvidence,
            block_when_congested=True,
        )  # fmt: skip
        pub.put(evidence(np.random.default_rng(1), 0))
        deadline = time.monotonic() + 20
        while snapshot(session).updates != 8 and time.monotonic() < deadline:
            time.sleep(0.1)
        stop(node)
        assert node.returncode == 0, node.log_path.read_text()
        assert EvidenceGrid.load(ckpt).updates == 8
        assert EvidenceGrid.load(previous_path(ckpt)).updates == 7  # untouched by that write
    finally:
        stop(node, signal.SIGKILL)


def region_and_evidence(msg):
    """(spec of the cells a snapshot holds, its evidence)."""
    snap = msg_to_snapshot(msg)
    return snap.region_spec, snap.evidence


def msg_to_snapshot_spec():
    from stereogrid.grid import GridSpec

    return GridSpec((0.0, -1.5, 0.0), 0.05, (60, 60, 30))


def pose_estimate(shift_x: float) -> pose_pb2.PoseEstimate:
    T = np.eye(4)
    T[0, 3] = shift_x
    msg = pose_pb2.PoseEstimate(converged=True)
    msg.prior.CopyFrom(codec.matrix_to_transform(np.eye(4)))
    msg.estimate.CopyFrom(codec.matrix_to_transform(T))
    return msg


def test_evidence_is_accumulated_at_the_localized_pose(loop, tmp_path):
    """With use_localized_poses the node moves evidence by localize's correction before throwing
    it; the grid then equals one built in process from the moved evidence."""
    from stereogrid.grid.config import GridNodeConfig

    proc = start_node(
        loop.port, tmp_path, tmp_path / "ckpt.sggrid", "--set", "use_localized_poses=true"
    )
    try:
        wait_ready(loop.session, proc)
        poses = bus.Publisher(
            loop.session, keys.topic("robot1", "localize", "pose"), pose_pb2.PoseEstimate
        )
        frames = bus.Publisher(
            loop.session, keys.topic("robot1", "stereo", "evidence"), evidence_pb2.StereoEvidence,
            block_when_congested=True,
        )  # fmt: skip
        assert poses.wait_for_subscribers(timeout=10, settle=0.3)
        assert frames.wait_for_subscribers(timeout=10, settle=0.3)
        bad = pose_estimate(0.2)
        bad.estimate.rotation.w = 5.0  # not a unit quaternion: rejected, correction unchanged
        poses.put(bad)
        poses.put(pose_estimate(0.2))
        deadline = time.monotonic() + 10
        while status(loop.session).metrics.get("pose_correction_m", 0.0) < 0.19:
            assert time.monotonic() < deadline, "the node did not take the pose estimate"
            poses.put(pose_estimate(0.2))
            time.sleep(0.3)
        msg = evidence(np.random.default_rng(5), 0)
        frames.put(msg)
        deadline = time.monotonic() + 20
        while snapshot(loop.session).updates < 1:
            assert time.monotonic() < deadline, "the evidence was not folded in"
            time.sleep(0.2)
        _, got = region_and_evidence(snapshot(loop.session))
        s = status(loop.session)
        assert s.rejected >= 1 and "norm" in s.last_error
    finally:
        stop(proc)
    cfg = GridNodeConfig(dims=[60, 60, 30], cell_size=0.05, origin=[0, -1.5, 0])
    shifted = np.eye(4)
    shifted[0, 3] = 0.2
    ev = msg_to_evidence(msg).moved(shifted)
    want = EvidenceGrid(cfg.spec(), forgetting=cfg.forgetting)
    want.insert_stereo(
        ev.left_origin, ev.right_origin, ev.endpoints, ev.weights, ev.disparities, cfg.model.build(),
        rays=cfg.rays,
    )  # fmt: skip
    np.testing.assert_array_equal(got, want.data)
    plain = EvidenceGrid(cfg.spec(), forgetting=cfg.forgetting)
    raw = msg_to_evidence(msg)
    plain.insert_stereo(
        raw.left_origin, raw.right_origin, raw.endpoints, raw.weights, raw.disparities,
        cfg.model.build(), rays=cfg.rays,
    )  # fmt: skip
    assert not np.array_equal(got, plain.data)


def pair_parts(rng, frame, parts, n=240):
    """One pair's evidence as `parts` messages (and the whole, for the in-process twin)."""
    whole = evidence(rng, frame, n)
    ev = {
        name: codec.msg_to_array(getattr(whole, name), name=name)
        for name in ("endpoint", "weight", "disparity")
    }
    cuts = np.linspace(0, n, parts + 1).astype(int)
    msgs = []
    for q in range(parts):
        sl = slice(cuts[q], cuts[q + 1])
        m = evidence_to_msg(
            codec.msg_to_vector(whole.left_origin), codec.msg_to_vector(whole.right_origin),
            ev["endpoint"][sl], ev["weight"][sl], ev["disparity"][sl], header=whole.header,
            frame_index=frame,
        )  # fmt: skip
        m.part, m.parts = q, parts
        msgs.append(m)
    return whole, msgs


@contextmanager
def parts_node(loop, tmp_path, part_timeout_s):
    """A grid node process taking evidence: (publisher of evidence, the GridUpdates it sent)."""
    proc = start_node(
        loop.port, tmp_path, tmp_path / "ckpt.sggrid", "--set", f"part_timeout_s={part_timeout_s}"
    )
    updates = []
    sub = bus.Subscriber(
        loop.session, keys.topic("robot1", "grid", "updates"), grid_pb2.GridUpdate,
        callback=lambda item: updates.append(item.message),
    )  # fmt: skip
    try:
        wait_ready(loop.session, proc)
        pub = bus.Publisher(
            loop.session, keys.topic("robot1", "stereo", "evidence"), evidence_pb2.StereoEvidence,
            block_when_congested=True,
        )  # fmt: skip
        assert pub.wait_for_subscribers(timeout=10, settle=0.3)
        yield pub, updates
    finally:
        stop(proc)
        sub.close()


def wait_incomplete(session, n: float) -> status_pb2.NodeStatus:
    """The node's status once it has counted n incomplete pairs."""
    deadline = time.monotonic() + 10
    while (st := status(session)).metrics.get("pairs_incomplete", 0.0) < n:
        assert time.monotonic() < deadline, st
        time.sleep(0.2)
    return st


def twin_grid():
    """An in-process grid with the node's settings in these tests, and a throw(msg) into it."""
    from stereogrid.grid.config import GridNodeConfig

    cfg = GridNodeConfig(dims=[60, 60, 30], cell_size=0.05, origin=[0, -1.5, 0])
    model = cfg.model.build()
    want = EvidenceGrid(cfg.spec(), forgetting=cfg.forgetting)

    def throw(msg):
        ev = msg_to_evidence(msg)
        want.insert_stereo(
            ev.left_origin, ev.right_origin, ev.endpoints, ev.weights, ev.disparities, model,
            rays=cfg.rays,
        )  # fmt: skip

    return want, throw


def test_a_pair_in_parts_is_one_sensing(loop, tmp_path):
    """Parts of a pair fold into one sensing (forgetting on, as the live node runs): one
    GridUpdate per pair, and the grid an in-process twin gets from the same inserts. A pair cut
    short (a new pair begins, or no part comes for part_timeout_s) is closed with what came and
    counted; a part number past the pair's count is rejected."""
    with parts_node(loop, tmp_path, 0.5) as (pub, updates):
        rng = np.random.default_rng(11)
        a_whole, a = pair_parts(rng, 1, 3)
        _, b = pair_parts(rng, 2, 3)
        c_whole, _ = pair_parts(rng, 3, 1)
        _, d = pair_parts(rng, 4, 2)
        for m in a:
            m.frame_published_ns = 1_700_000_000_123_456_789
        bad = d[0].__deepcopy__()
        bad.part = 2  # of 2
        for m in [*a, b[0], b[1], c_whole, bad, d[1]]:
            pub.put(m)
            time.sleep(0.02)
        deadline = time.monotonic() + 20
        while len(updates) < 4:
            assert time.monotonic() < deadline, f"{len(updates)} updates: {updates}"
            time.sleep(0.1)
        _, got = region_and_evidence(snapshot(loop.session))
        st = wait_incomplete(loop.session, 2.0)
    assert [u.frame_index for u in updates] == [1, 2, 3, 4]
    assert [u.sensings for u in updates] == [1, 2, 3, 4]
    assert updates[0].frame_published_ns == 1_700_000_000_123_456_789  # handed on
    assert updates[0].rays == sum(len(codec.msg_to_array(m.weight)) for m in a) * 2
    assert st.metrics["pairs_incomplete"] == 2.0
    assert st.rejected >= 1 and "part 2 of a pair in 2 parts" in st.last_error
    want, throw = twin_grid()
    throw(a_whole)  # the three parts, as one insert
    with want.sensing():
        throw(b[0])
        throw(b[1])
    throw(c_whole)
    throw(d[1])
    assert want.updates == 4
    np.testing.assert_array_equal(got, want.data)


def test_a_pair_whose_last_part_is_rejected_closes_at_once(loop, tmp_path):
    """No later part can come after the last one: when it is rejected, the pair closes with the
    parts that came, at once (not at part_timeout_s, here 30 s), and is counted incomplete."""
    with parts_node(loop, tmp_path, 30) as (pub, updates):
        _, parts = pair_parts(np.random.default_rng(5), 7, 3)
        bad = parts[2].__deepcopy__()
        bad.right_origin.CopyFrom(codec.vector_to_msg(np.array([0.1, -0.4, 0.75])))
        t0 = time.monotonic()
        for m in (parts[0], parts[1], bad):
            pub.put(m)
            time.sleep(0.02)
        while not updates:
            assert time.monotonic() - t0 < 10, "the pair was not closed after its last part"
            time.sleep(0.05)
        closed_after = time.monotonic() - t0
        _, got = region_and_evidence(snapshot(loop.session))
        st = wait_incomplete(loop.session, 1.0)
    assert closed_after < 10 and [u.frame_index for u in updates] == [7]
    assert st.rejected == 1 and "baseline" in st.last_error
    want, throw = twin_grid()
    with want.sensing():
        throw(parts[0])
        throw(parts[1])
    np.testing.assert_array_equal(got, want.data)
