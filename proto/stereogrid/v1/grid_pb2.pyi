from stereogrid.v1 import array_pb2 as _array_pb2
from stereogrid.v1 import geometry_pb2 as _geometry_pb2
from stereogrid.v1 import header_pb2 as _header_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class GridSpec(_message.Message):
    __slots__ = ("origin", "cell_size_m", "nx", "ny", "nz")
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    CELL_SIZE_M_FIELD_NUMBER: _ClassVar[int]
    NX_FIELD_NUMBER: _ClassVar[int]
    NY_FIELD_NUMBER: _ClassVar[int]
    NZ_FIELD_NUMBER: _ClassVar[int]
    origin: _geometry_pb2.Vector3
    cell_size_m: float
    nx: int
    ny: int
    nz: int
    def __init__(self, origin: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., cell_size_m: _Optional[float] = ..., nx: _Optional[int] = ..., ny: _Optional[int] = ..., nz: _Optional[int] = ...) -> None: ...

class GridSnapshot(_message.Message):
    __slots__ = ("header", "spec", "evidence", "evidence_scale", "updates", "map_id", "offset_i", "offset_j", "offset_k")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    EVIDENCE_FIELD_NUMBER: _ClassVar[int]
    EVIDENCE_SCALE_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    OFFSET_I_FIELD_NUMBER: _ClassVar[int]
    OFFSET_J_FIELD_NUMBER: _ClassVar[int]
    OFFSET_K_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    spec: GridSpec
    evidence: _array_pb2.NdArray
    evidence_scale: float
    updates: int
    map_id: str
    offset_i: int
    offset_j: int
    offset_k: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., spec: _Optional[_Union[GridSpec, _Mapping]] = ..., evidence: _Optional[_Union[_array_pb2.NdArray, _Mapping]] = ..., evidence_scale: _Optional[float] = ..., updates: _Optional[int] = ..., map_id: _Optional[str] = ..., offset_i: _Optional[int] = ..., offset_j: _Optional[int] = ..., offset_k: _Optional[int] = ...) -> None: ...

class GridRegionQuery(_message.Message):
    __slots__ = ("header", "min_corner", "max_corner", "compression")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    MIN_CORNER_FIELD_NUMBER: _ClassVar[int]
    MAX_CORNER_FIELD_NUMBER: _ClassVar[int]
    COMPRESSION_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    min_corner: _geometry_pb2.Vector3
    max_corner: _geometry_pb2.Vector3
    compression: _array_pb2.Compression
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., min_corner: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., max_corner: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., compression: _Optional[_Union[_array_pb2.Compression, str]] = ...) -> None: ...

class GridUpdate(_message.Message):
    __slots__ = ("header", "sensings", "frame_index", "rays", "cell_updates", "insert_ms", "map_id", "frame_published_ns")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SENSINGS_FIELD_NUMBER: _ClassVar[int]
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    RAYS_FIELD_NUMBER: _ClassVar[int]
    CELL_UPDATES_FIELD_NUMBER: _ClassVar[int]
    INSERT_MS_FIELD_NUMBER: _ClassVar[int]
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_PUBLISHED_NS_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    sensings: int
    frame_index: int
    rays: int
    cell_updates: int
    insert_ms: float
    map_id: str
    frame_published_ns: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., sensings: _Optional[int] = ..., frame_index: _Optional[int] = ..., rays: _Optional[int] = ..., cell_updates: _Optional[int] = ..., insert_ms: _Optional[float] = ..., map_id: _Optional[str] = ..., frame_published_ns: _Optional[int] = ...) -> None: ...
