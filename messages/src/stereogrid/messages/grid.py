"""GridSpec, GridSnapshot, GridUpdate and GridRegionQuery ⇄ protobuf, validated.

A GridSnapshot holds the whole grid's spec and a block of its evidence: the whole grid (offset 0,
shape = spec.dims) or a region whose first cell lies at `offset` in the whole grid. Evidence is
integer log-odds, log_odds = value / evidence_scale, 0 = no evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereogrid.geometry import GridSpec
from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import array_pb2, grid_pb2, header_pb2

# Integer log-odds a snapshot may carry (the grid service sends int16).
EVIDENCE_DTYPES = (np.dtype("<i1"), np.dtype("<i2"), np.dtype("<i4"))
COMPRESSIONS = (
    array_pb2.COMPRESSION_NONE,
    array_pb2.COMPRESSION_ZLIB,
    array_pb2.COMPRESSION_ZSTD,
)


# ---------------------------------------------------------------- GridSpec


def spec_to_msg(spec: GridSpec) -> grid_pb2.GridSpec:
    nx, ny, nz = spec.dims
    return grid_pb2.GridSpec(
        origin=codec.vector_to_msg(np.asarray(spec.origin)),
        cell_size_m=spec.cell_size,
        nx=nx,
        ny=ny,
        nz=nz,
    )


def msg_to_spec(msg: grid_pb2.GridSpec, *, name: str = "grid spec") -> GridSpec:
    origin = codec.msg_to_vector(msg.origin, name=f"{name} origin")
    try:
        return GridSpec(tuple(origin), msg.cell_size_m, (msg.nx, msg.ny, msg.nz))
    except ValueError as exc:
        raise MessageError(f"{name}: {exc}") from None


# ---------------------------------------------------------------- GridSnapshot


@dataclass(frozen=True)
class GridSnapshot:
    """A decoded GridSnapshot: the whole grid's spec and a block of its evidence at offset."""

    spec: GridSpec
    evidence: np.ndarray  # integer log-odds of the block, read-only
    evidence_scale: float  # units per nat
    offset: tuple[int, int, int] = (0, 0, 0)
    updates: int = 0
    map_id: str = ""
    stamp_ns: int = 0

    @property
    def whole(self) -> bool:
        """Whether the block is the whole grid."""
        return self.offset == (0, 0, 0) and self.evidence.shape == self.spec.dims

    @property
    def region_spec(self) -> GridSpec:
        """The spec of the block's own cells."""
        s = self.spec
        origin = np.asarray(s.origin) + np.asarray(self.offset) * s.cell_size
        return GridSpec(tuple(origin), s.cell_size, self.evidence.shape)


def _check_block(spec: GridSpec, shape: tuple, offset: tuple, where: str) -> None:
    if any(o < 0 or o + n > d for o, n, d in zip(offset, shape, spec.dims, strict=True)):
        raise MessageError(
            f"{where}: evidence region {tuple(shape)} at offset {tuple(offset)} does not fit the "
            f"grid {spec.dims}"
        )


def _check_scale(scale: float, where: str) -> float:
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise MessageError(f"{where}: evidence_scale must be a positive number, got {scale!r}")
    return scale


def snapshot_to_msg(
    spec: GridSpec,
    evidence: np.ndarray,
    *,
    evidence_scale: float,
    header: header_pb2.Header,
    updates: int = 0,
    map_id: str = "",
    offset: tuple[int, int, int] = (0, 0, 0),
    compression: int = array_pb2.COMPRESSION_ZSTD,
) -> grid_pb2.GridSnapshot:
    """A GridSnapshot of the whole grid `spec`, or of the block `evidence` at `offset` in it."""
    evidence = np.asarray(evidence)
    if evidence.ndim != 3 or evidence.dtype not in EVIDENCE_DTYPES:
        raise MessageError(
            f"snapshot: evidence must be a 3D int8, int16 or int32 array, got shape "
            f"{evidence.shape} of {evidence.dtype}"
        )
    offset = tuple(int(o) for o in offset)
    _check_block(spec, evidence.shape, offset, "snapshot")
    msg = grid_pb2.GridSnapshot(
        header=header,
        spec=spec_to_msg(spec),
        evidence=codec.array_to_msg(evidence, compression=compression),
        evidence_scale=_check_scale(evidence_scale, "snapshot"),
        updates=int(updates),
        map_id=map_id,
        offset_i=offset[0],
        offset_j=offset[1],
        offset_k=offset[2],
    )
    return msg


def msg_to_snapshot(msg: grid_pb2.GridSnapshot) -> GridSnapshot:
    """The validated content of a GridSnapshot; MessageError says what is wrong."""
    spec = msg_to_spec(msg.spec)
    scale = _check_scale(msg.evidence_scale, "snapshot")
    ev = codec.msg_to_array(
        msg.evidence, name="snapshot evidence", dtype=EVIDENCE_DTYPES, shape=(None, None, None)
    )
    offset = (int(msg.offset_i), int(msg.offset_j), int(msg.offset_k))
    _check_block(spec, ev.shape, offset, "snapshot")
    return GridSnapshot(
        spec, ev, scale, offset, int(msg.updates), msg.map_id, int(msg.header.stamp_ns)
    )


# ---------------------------------------------------------------- GridUpdate


@dataclass(frozen=True)
class GridUpdate:
    """A decoded GridUpdate: one sensing folded into the grid."""

    sensings: int
    frame_index: int
    rays: int
    cell_updates: int
    insert_ms: float
    map_id: str = ""
    frame_published_ns: int = 0  # when the camera published the frame (0 unknown)
    stamp_ns: int = 0  # the evidence's capture time


def grid_update_to_msg(
    *,
    header: header_pb2.Header,
    sensings: int,
    frame_index: int,
    rays: int,
    cell_updates: int,
    insert_ms: float,
    map_id: str = "",
    frame_published_ns: int = 0,
) -> grid_pb2.GridUpdate:
    if not (math.isfinite(insert_ms) and insert_ms >= 0):
        raise MessageError(f"grid update: insert_ms must be finite and >= 0, got {insert_ms!r}")
    return grid_pb2.GridUpdate(
        header=header,
        sensings=int(sensings),
        frame_index=int(frame_index),
        rays=int(rays),
        cell_updates=int(cell_updates),
        insert_ms=float(insert_ms),
        map_id=map_id,
        frame_published_ns=int(frame_published_ns),
    )


def msg_to_grid_update(msg: grid_pb2.GridUpdate) -> GridUpdate:
    if not (math.isfinite(msg.insert_ms) and msg.insert_ms >= 0):
        raise MessageError(f"grid update: insert_ms is {msg.insert_ms!r}, expected finite >= 0")
    return GridUpdate(
        int(msg.sensings), int(msg.frame_index), int(msg.rays), int(msg.cell_updates),
        float(msg.insert_ms), msg.map_id, int(msg.frame_published_ns), int(msg.header.stamp_ns),
    )  # fmt: skip


# ---------------------------------------------------------------- GridRegionQuery


@dataclass(frozen=True)
class GridRegionQuery:
    """A decoded GridRegionQuery: a box of world metres, or the whole grid (corners None)."""

    min_corner: np.ndarray | None
    max_corner: np.ndarray | None
    compression: int = array_pb2.COMPRESSION_ZSTD

    @property
    def whole(self) -> bool:
        return self.min_corner is None


def region_query_to_msg(
    min_corner=None,
    max_corner=None,
    *,
    compression: int = array_pb2.COMPRESSION_ZSTD,
    header: header_pb2.Header | None = None,
) -> grid_pb2.GridRegionQuery:
    """A query for the box min_corner .. max_corner (world metres), or for the whole grid."""
    if (min_corner is None) != (max_corner is None):
        raise MessageError("region query: give both corners or neither")
    if compression not in COMPRESSIONS:
        raise MessageError(f"region query: compression {compression} is not supported")
    msg = grid_pb2.GridRegionQuery(compression=compression)
    if header is not None:
        msg.header.CopyFrom(header)
    if min_corner is not None:
        lo, hi = np.asarray(min_corner, np.float64), np.asarray(max_corner, np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.isfinite([lo, hi]).all():
            raise MessageError("region query: corners must be three finite numbers each")
        msg.min_corner.CopyFrom(codec.vector_to_msg(lo))
        msg.max_corner.CopyFrom(codec.vector_to_msg(hi))
    return msg


def msg_to_region_query(msg: grid_pb2.GridRegionQuery) -> GridRegionQuery:
    """The box of a GridRegionQuery (an empty box, or none, asks for the whole grid)."""
    compression = msg.compression or array_pb2.COMPRESSION_ZSTD
    if compression not in COMPRESSIONS:
        raise MessageError(f"region query: compression {compression} is not supported")
    lo = codec.msg_to_vector(msg.min_corner, name="min_corner")
    hi = codec.msg_to_vector(msg.max_corner, name="max_corner")
    if not (msg.HasField("min_corner") or msg.HasField("max_corner")) or (
        not lo.any() and not hi.any()
    ):
        return GridRegionQuery(None, None, compression)
    if (hi < lo).any():
        raise MessageError(f"max_corner {hi.tolist()} is below min_corner {lo.tolist()}")
    return GridRegionQuery(lo, hi, compression)
