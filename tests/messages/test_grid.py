"""Grid messages: snapshots, updates and region queries round-trip, and bad ones are refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereogrid.geometry import GridSpec
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.messages.grid import (
    grid_update_to_msg,
    msg_to_grid_update,
    msg_to_region_query,
    msg_to_snapshot,
    region_query_to_msg,
    snapshot_to_msg,
)
from stereogrid.v1 import array_pb2, grid_pb2

SPEC = GridSpec((-1.0, -2.0, 0.0), 0.05, (12, 10, 6))


def _wire(msg, cls):
    return codec.decode(cls, msg.SerializeToString())


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    lo=st.tuples(st.integers(0, 11), st.integers(0, 9), st.integers(0, 5)),
    dtype=st.sampled_from(["<i1", "<i2", "<i4"]),
    compression=st.sampled_from(
        [array_pb2.COMPRESSION_NONE, array_pb2.COMPRESSION_ZLIB, array_pb2.COMPRESSION_ZSTD]
    ),
)
def test_snapshot_blocks_round_trip(seed, lo, dtype, compression):
    rng = np.random.default_rng(seed)
    shape = tuple(int(rng.integers(1, d - o + 1)) for o, d in zip(lo, SPEC.dims, strict=True))
    info = np.iinfo(dtype)
    block = rng.integers(info.min, info.max, size=shape, endpoint=True).astype(dtype)
    msg = snapshot_to_msg(
        SPEC, block, evidence_scale=256.0, header=codec.header(7), updates=3, map_id="m",
        offset=lo, compression=compression,
    )  # fmt: skip
    snap = msg_to_snapshot(_wire(msg, grid_pb2.GridSnapshot))
    assert snap.spec == SPEC and snap.offset == lo and snap.updates == 3 and snap.map_id == "m"
    assert snap.stamp_ns == 7 and snap.evidence_scale == 256.0
    np.testing.assert_array_equal(snap.evidence, block)
    assert snap.whole == (lo == (0, 0, 0) and shape == SPEC.dims)
    region = snap.region_spec
    assert region.dims == shape
    np.testing.assert_allclose(region.origin, np.add(SPEC.origin, np.multiply(lo, 0.05)))


def test_bad_snapshots_are_refused_with_their_reason():
    block = np.zeros(SPEC.dims, np.int16)
    with pytest.raises(MessageError, match="3D int8, int16 or int32"):
        snapshot_to_msg(SPEC, block.astype(np.float32), evidence_scale=1.0, header=codec.header(0))
    with pytest.raises(MessageError, match="does not fit"):
        snapshot_to_msg(SPEC, block, evidence_scale=1.0, header=codec.header(0), offset=(1, 0, 0))
    for scale in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(MessageError, match="evidence_scale"):
            snapshot_to_msg(SPEC, block, evidence_scale=scale, header=codec.header(0))
    good = snapshot_to_msg(SPEC, block, evidence_scale=256.0, header=codec.header(0))
    for mutate, match in [
        (lambda m: setattr(m, "offset_k", 1), "does not fit"),
        (lambda m: setattr(m.spec, "nx", 0), "grid spec"),
        (lambda m: setattr(m.spec.origin, "x", float("nan")), "grid spec origin"),
        (lambda m: m.evidence.CopyFrom(codec.array_to_msg(np.zeros((2, 2), np.int16))), "shape"),
        (lambda m: setattr(m, "evidence_scale", float("nan")), "evidence_scale"),
    ]:
        bad = grid_pb2.GridSnapshot()
        bad.CopyFrom(good)
        mutate(bad)
        with pytest.raises(MessageError, match=match):
            msg_to_snapshot(bad)


def test_grid_updates_round_trip_and_refuse_a_bad_time():
    msg = grid_update_to_msg(
        header=codec.header(11), sensings=4, frame_index=2**32 - 1, rays=900, cell_updates=12345,
        insert_ms=1.5, map_id="office", frame_published_ns=99,
    )  # fmt: skip
    u = msg_to_grid_update(_wire(msg, grid_pb2.GridUpdate))
    assert (u.sensings, u.frame_index, u.rays, u.cell_updates) == (4, 2**32 - 1, 900, 12345)
    assert (u.insert_ms, u.map_id, u.frame_published_ns, u.stamp_ns) == (1.5, "office", 99, 11)
    with pytest.raises(MessageError, match="insert_ms"):
        grid_update_to_msg(
            header=codec.header(0), sensings=1, frame_index=0, rays=0, cell_updates=0,
            insert_ms=float("nan"),
        )  # fmt: skip
    msg.insert_ms = -1.0
    with pytest.raises(MessageError, match="insert_ms"):
        msg_to_grid_update(msg)


def test_region_queries_round_trip_and_refuse_bad_boxes():
    whole = msg_to_region_query(_wire(region_query_to_msg(), grid_pb2.GridRegionQuery))
    assert whole.whole and whole.compression == array_pb2.COMPRESSION_ZSTD
    q = msg_to_region_query(
        region_query_to_msg([0, 0, 0.1], [1, 2, 0.5], compression=array_pb2.COMPRESSION_ZLIB)
    )
    assert not q.whole and q.compression == array_pb2.COMPRESSION_ZLIB
    np.testing.assert_array_equal(q.min_corner, [0, 0, 0.1])
    np.testing.assert_array_equal(q.max_corner, [1, 2, 0.5])
    with pytest.raises(MessageError, match="both corners"):
        region_query_to_msg([0, 0, 0])
    with pytest.raises(MessageError, match="finite"):
        region_query_to_msg([0, 0, float("nan")], [1, 1, 1])
    with pytest.raises(MessageError, match="not supported"):
        region_query_to_msg(compression=42)
    backwards = region_query_to_msg([1, 1, 1], [0, 2, 2])
    with pytest.raises(MessageError, match="below min_corner"):
        msg_to_region_query(backwards)
