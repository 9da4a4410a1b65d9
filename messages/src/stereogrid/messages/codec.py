"""numpy arrays and images ⇄ protobuf messages, with validation.

Every decoding problem raises MessageError, whose text says exactly what is wrong, so a node can
reject the message with that reason and keep running.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable

import numpy as np
import zstandard
from google.protobuf.message import DecodeError, Message

from stereogrid.geometry.transforms import quaternion_to_rotation, rotation_to_quaternion
from stereogrid.v1 import (
    array_pb2,
    calibration_pb2,
    evidence_pb2,
    geometry_pb2,
    grid_pb2,
    header_pb2,
    image_pb2,
    planner_pb2,
    pose_pb2,
    status_pb2,
    stereo_frame_pb2,
)


class MessageError(ValueError):
    """A message that does not decode, has the wrong schema, shapes, dtypes or values."""


# ---------------------------------------------------------------- message types

_MODULES = (
    header_pb2,
    array_pb2,
    geometry_pb2,
    image_pb2,
    stereo_frame_pb2,
    calibration_pb2,
    evidence_pb2,
    grid_pb2,
    pose_pb2,
    planner_pb2,
    status_pb2,
)

MESSAGE_TYPES: dict[str, type[Message]] = {}
for _module in _MODULES:
    for _name, _descriptor in _module.DESCRIPTOR.message_types_by_name.items():
        _cls = getattr(_module, _name)
        MESSAGE_TYPES[_descriptor.full_name] = _cls


def message_type(full_name: str) -> type[Message]:
    try:
        return MESSAGE_TYPES[full_name]
    except KeyError:
        raise MessageError(f"unknown message type {full_name!r}") from None


def schema_name(message: Message | type[Message]) -> str:
    return message.DESCRIPTOR.full_name


def encode(message: Message) -> bytes:
    return message.SerializeToString()


def decode(message_cls: type[Message], payload: bytes, schema: str | None = None) -> Message:
    """Parse payload as message_cls; when the sender named a schema it must be message_cls's."""
    expected = message_cls.DESCRIPTOR.full_name
    if schema is not None and schema != expected:
        raise MessageError(f"schema is {schema or '(none)'!r}, expected {expected!r}")
    msg = message_cls()
    try:
        msg.ParseFromString(payload)
    except (DecodeError, RuntimeError, ValueError) as exc:
        raise MessageError(
            f"payload of {len(payload)} bytes does not decode as {expected}: {exc}"
        ) from None
    return msg


# ---------------------------------------------------------------- arrays

_DTYPES: dict[int, np.dtype] = {
    array_pb2.D_TYPE_BOOL: np.dtype(np.bool_),
    array_pb2.D_TYPE_UINT8: np.dtype("<u1"),
    array_pb2.D_TYPE_INT8: np.dtype("<i1"),
    array_pb2.D_TYPE_UINT16: np.dtype("<u2"),
    array_pb2.D_TYPE_INT16: np.dtype("<i2"),
    array_pb2.D_TYPE_UINT32: np.dtype("<u4"),
    array_pb2.D_TYPE_INT32: np.dtype("<i4"),
    array_pb2.D_TYPE_UINT64: np.dtype("<u8"),
    array_pb2.D_TYPE_INT64: np.dtype("<i8"),
    array_pb2.D_TYPE_FLOAT32: np.dtype("<f4"),
    array_pb2.D_TYPE_FLOAT64: np.dtype("<f8"),
}
_DTYPE_CODES = {
    dt.newbyteorder("=") if dt.byteorder != "|" else dt: code for code, dt in _DTYPES.items()
}
SUPPORTED_DTYPES: tuple[np.dtype, ...] = tuple(_DTYPES.values())
MAX_ARRAY_BYTES = 1 << 31


def _dtype_code(dtype: np.dtype) -> int:
    native = dtype.newbyteorder("=") if dtype.byteorder not in ("|", "=") else dtype
    for known, code in _DTYPE_CODES.items():
        if native == known:
            return code
    names = ", ".join(str(d) for d in SUPPORTED_DTYPES)
    raise MessageError(f"dtype {dtype} is not supported (supported: {names})")


def array_to_msg(
    array: np.ndarray, compression: int = array_pb2.COMPRESSION_NONE, level: int = 3
) -> array_pb2.NdArray:
    """Pack a numpy array (any supported dtype and shape) into an NdArray message."""
    array = np.asarray(array)
    code = _dtype_code(array.dtype)
    data = np.ascontiguousarray(array, dtype=_DTYPES[code]).tobytes()
    if compression == array_pb2.COMPRESSION_ZLIB:
        data = zlib.compress(data, level)
    elif compression == array_pb2.COMPRESSION_ZSTD:
        data = zstandard.ZstdCompressor(level=level).compress(data)
    elif compression != array_pb2.COMPRESSION_NONE:
        raise MessageError(f"compression {compression} is not supported")
    return array_pb2.NdArray(
        dtype=code, shape=list(array.shape), compression=compression, data=data
    )


def _allowed(dtype) -> list[np.dtype]:
    if isinstance(dtype, (np.dtype, type, str)):
        return [np.dtype(dtype)]
    return [np.dtype(d) for d in dtype]


def fixed_point_to_msg(
    array: np.ndarray, scale: float, dtype=np.uint16
) -> array_pb2.NdArray | None:
    """`array` as integers of `dtype` in steps of `scale` (NdArray.scale), rounded to the nearest
    step; None where a value is not finite or does not fit the dtype (the caller sends it as it
    is)."""
    if not (math.isfinite(scale) and scale > 0):
        raise MessageError(f"fixed-point scale {scale} must be positive and finite")
    a = np.asarray(array, dtype=np.float64)
    info = np.iinfo(dtype)
    q = np.rint(a / scale)
    if q.size and not (np.isfinite(q).all() and q.min() >= info.min and q.max() <= info.max):
        return None
    msg = array_to_msg(q.astype(dtype))
    msg.scale = float(scale)
    return msg


def msg_to_array(
    msg: array_pb2.NdArray,
    *,
    name: str = "array",
    dtype: np.dtype | Iterable[np.dtype] | None = None,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = False,
) -> np.ndarray:
    """Unpack an NdArray, checking dtype, shape (None = any length on that axis), size and finiteness."""
    if msg.dtype not in _DTYPES:
        raise MessageError(f"{name}: dtype code {msg.dtype} is unspecified or unknown")
    dt = _DTYPES[msg.dtype]
    scale = float(msg.scale)
    if scale != 0.0:
        if not (math.isfinite(scale) and scale > 0 and dt.kind in "ui"):
            raise MessageError(
                f"{name}: fixed point needs an integer dtype and a positive finite scale "
                f"(got {dt}, scale {scale})"
            )
        fixed = msg_to_array(
            array_pb2.NdArray(dtype=msg.dtype, shape=msg.shape, compression=msg.compression,
                              data=msg.data), name=name, shape=shape,
        )  # fmt: skip
        values = fixed.astype(np.float64) * scale
        want = _allowed(dtype) if dtype is not None else [np.dtype(np.float64)]
        floats = [a for a in want if a.kind == "f"]
        if not floats:
            raise MessageError(f"{name}: fixed point (scale {scale}) where {want[0]} is expected")
        return values.astype(floats[0], copy=False)
    if dtype is not None:
        allowed = _allowed(dtype)
        if not any(dt == a for a in allowed):
            raise MessageError(
                f"{name}: dtype is {dt}, expected {' or '.join(str(a) for a in allowed)}"
            )
    dims = tuple(int(s) for s in msg.shape)
    if shape is not None and (
        len(dims) != len(shape)
        or any(w is not None and w != d for w, d in zip(shape, dims, strict=False))
    ):
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ")"
        raise MessageError(f"{name}: shape is {dims}, expected {want}")
    if any(d > MAX_ARRAY_BYTES for d in dims):  # numpy refuses such a shape even with a 0 in it
        raise MessageError(f"{name}: shape {dims} has an axis over {MAX_ARRAY_BYTES} values")
    count = math.prod(dims)
    nbytes = count * dt.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise MessageError(f"{name}: {nbytes} bytes is over the {MAX_ARRAY_BYTES}-byte limit")
    data = msg.data
    try:
        if msg.compression == array_pb2.COMPRESSION_ZLIB:
            data = zlib.decompress(data)
        elif msg.compression == array_pb2.COMPRESSION_ZSTD:
            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=max(nbytes, 1))
        elif msg.compression != array_pb2.COMPRESSION_NONE:
            raise MessageError(
                f"{name}: compression code {msg.compression} is unspecified or unknown"
            )
    except (zlib.error, zstandard.ZstdError) as exc:
        raise MessageError(f"{name}: compressed data is corrupt: {exc}") from None
    if len(data) != nbytes:
        raise MessageError(
            f"{name}: {len(data)} data bytes for shape {dims} of {dt}, expected {nbytes}"
        )
    array = np.frombuffer(data, dtype=dt).reshape(dims)
    if finite and dt.kind == "f" and not np.isfinite(array).all():
        bad = int((~np.isfinite(array)).sum())
        raise MessageError(f"{name}: {bad} of {count} values are NaN or infinite")
    return array


# ---------------------------------------------------------------- images

_PIXEL_FORMATS = {
    image_pb2.PIXEL_FORMAT_MONO8: (np.dtype(np.uint8), 1),
    image_pb2.PIXEL_FORMAT_MONO16: (np.dtype("<u2"), 1),
    image_pb2.PIXEL_FORMAT_RGB8: (np.dtype(np.uint8), 3),
    image_pb2.PIXEL_FORMAT_BGR8: (np.dtype(np.uint8), 3),
    image_pb2.PIXEL_FORMAT_MONO32F: (np.dtype("<f4"), 1),
}


def image_to_msg(
    image: np.ndarray, header: header_pb2.Header | None = None, pixel_format: int | None = None
) -> image_pb2.Image:
    """A H×W (mono) or H×W×3 (RGB unless told BGR) array as an Image message."""
    image = np.asarray(image)
    if pixel_format is None:
        if image.ndim == 2 and image.dtype == np.uint8:
            pixel_format = image_pb2.PIXEL_FORMAT_MONO8
        elif image.ndim == 2 and image.dtype == np.uint16:
            pixel_format = image_pb2.PIXEL_FORMAT_MONO16
        elif image.ndim == 2 and image.dtype == np.float32:
            pixel_format = image_pb2.PIXEL_FORMAT_MONO32F
        elif image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
            pixel_format = image_pb2.PIXEL_FORMAT_RGB8
        else:
            raise MessageError(
                f"image of shape {image.shape} and dtype {image.dtype} has no pixel format"
            )
    dt, channels = _PIXEL_FORMATS[pixel_format]
    if image.dtype != dt or (image.ndim == 3) != (channels == 3):
        raise MessageError(
            f"image of shape {image.shape}, dtype {image.dtype} does not fit its pixel format"
        )
    msg = image_pb2.Image(
        width=image.shape[1],
        height=image.shape[0],
        pixel_format=pixel_format,
        data=np.ascontiguousarray(image, dtype=dt).tobytes(),
    )
    if header is not None:
        msg.header.CopyFrom(header)
    return msg


def msg_to_image(msg: image_pb2.Image, *, name: str = "image") -> np.ndarray:
    if msg.pixel_format not in _PIXEL_FORMATS:
        raise MessageError(f"{name}: pixel format {msg.pixel_format} is unspecified or unknown")
    if msg.width == 0 or msg.height == 0:
        raise MessageError(f"{name}: size {msg.width} × {msg.height} is empty")
    dt, channels = _PIXEL_FORMATS[msg.pixel_format]
    expected = msg.width * msg.height * channels * dt.itemsize
    if len(msg.data) != expected:
        raise MessageError(
            f"{name}: {len(msg.data)} data bytes for {msg.width} × {msg.height} "
            f"{image_pb2.PixelFormat.Name(msg.pixel_format)}, expected {expected}"
        )
    shape = (msg.height, msg.width, channels) if channels > 1 else (msg.height, msg.width)
    image = np.frombuffer(msg.data, dtype=dt).reshape(shape)
    if dt.kind == "f" and not np.isfinite(image).all():
        raise MessageError(f"{name}: float image holds NaN or infinite pixels")
    return image


# ---------------------------------------------------------------- transforms


def matrix_to_transform(T: np.ndarray) -> geometry_pb2.Transform:
    """A 4×4 homogeneous (or 3×4) rigid transform as a Transform message."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape not in ((4, 4), (3, 4)) or not np.isfinite(T).all():
        raise MessageError(f"transform must be a finite 4×4 or 3×4 matrix, got shape {T.shape}")
    q = rotation_to_quaternion(T[:3, :3])
    return geometry_pb2.Transform(
        translation=geometry_pb2.Vector3(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
        rotation=geometry_pb2.Quaternion(w=q[0], x=q[1], y=q[2], z=q[3]),
    )


def transform_to_matrix(msg: geometry_pb2.Transform, *, name: str = "transform") -> np.ndarray:
    t = msg.translation
    q = np.array([msg.rotation.w, msg.rotation.x, msg.rotation.y, msg.rotation.z])
    values = np.array([t.x, t.y, t.z, *q])
    if not np.isfinite(values).all():
        raise MessageError(f"{name}: translation or rotation holds NaN or infinite values")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise MessageError(f"{name}: rotation quaternion has norm {norm:.6f}, expected 1")
    T = np.eye(4)
    T[:3, :3] = quaternion_to_rotation(q / norm)
    T[:3, 3] = (t.x, t.y, t.z)
    return T


def vector_to_msg(v: np.ndarray) -> geometry_pb2.Vector3:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    return geometry_pb2.Vector3(x=v[0], y=v[1], z=v[2])


def msg_to_vector(msg: geometry_pb2.Vector3, *, name: str = "vector") -> np.ndarray:
    v = np.array([msg.x, msg.y, msg.z])
    if not np.isfinite(v).all():
        raise MessageError(f"{name}: holds NaN or infinite values")
    return v


# ---------------------------------------------------------------- whole messages


def header(stamp_ns: int, seq: int = 0, frame_id: str = "", source: str = "") -> header_pb2.Header:
    return header_pb2.Header(stamp_ns=int(stamp_ns), seq=int(seq), frame_id=frame_id, source=source)
