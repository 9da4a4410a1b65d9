"""Structured mutations of a real StereoEvidence (the office's, as the conform kit builds it):
one field at a time at its extremes, shapes that disagree with their data, dtypes the field
never carries. Shared by the grid's and the localizer's campaigns."""

from __future__ import annotations

import math

import numpy as np

from stereogrid.messages import codec
from stereogrid.v1 import array_pb2

NAN, INF = float("nan"), float("inf")


def _arr(m, name):
    return codec.msg_to_array(getattr(m, name))


def _set(m, name, a):
    getattr(m, name).CopyFrom(codec.array_to_msg(np.asarray(a)))


def _poke(name, value):
    def f(m, rng):
        a = _arr(m, name).copy()
        a.reshape(-1)[rng.randrange(a.size)] = value
        _set(m, name, a)

    return f


def _fill(name, value):
    def f(m, rng):
        a = _arr(m, name).copy()
        a[...] = value
        _set(m, name, a)

    return f


def _short(name):
    def f(m, rng):
        getattr(m, name).data = getattr(m, name).data[:-4]

    return f


def _rows(name, delta):
    def f(m, rng):
        a = _arr(m, name)
        _set(m, name, a[: len(a) + delta] if delta < 0 else np.concatenate([a, a[:delta]]))

    return f


def _field(path, value):
    def f(m, rng):
        obj = m
        *head, last = path.split(".")
        for p in head:
            obj = getattr(obj, p)
        setattr(obj, last, value)

    return f


def _dtype(name, code, itemsize):
    def f(m, rng):
        a = getattr(m, name)
        n = math.prod(a.shape)
        a.dtype = code
        a.data = bytes(n * itemsize)

    return f


def _compression(name, code, data=None):
    def f(m, rng):
        a = getattr(m, name)
        a.compression = code
        if data is not None:
            a.data = data(rng)

    return f


def _shape(name, shape):
    def f(m, rng):
        getattr(m, name).shape[:] = shape

    return f


def _clear(name):
    return lambda m, rng: m.ClearField(name)


def _baseline(factor):
    def f(m, rng):
        lo = codec.msg_to_vector(m.left_origin)
        ro = codec.msg_to_vector(m.right_origin)
        m.right_origin.CopyFrom(codec.vector_to_msg(lo + factor * (ro - lo)))

    return f


def _fixed_negative(m, rng):
    a = m.weight
    n = math.prod(a.shape)
    a.dtype, a.data, a.scale = array_pb2.D_TYPE_UINT16, bytes(2 * n), -1.0


# (kind, mutation(message, rng)): each makes a message the service must reject
MUTATIONS = [
    ("weight data 4 bytes short of its shape", _short("weight")),
    ("endpoint shape one row over its data", lambda m, rng: m.endpoint.shape.__setitem__(0, m.endpoint.shape[0] + 1)),
    ("weight one row fewer than endpoint", _rows("weight", -1)),
    ("disparity one row more than endpoint", _rows("disparity", 1)),
    ("a NaN endpoint", _poke("endpoint", NAN)),
    ("an infinite endpoint", _poke("endpoint", INF)),
    ("an infinite disparity", _poke("disparity", INF)),
    ("a zero disparity", _poke("disparity", 0.0)),
    ("a negative disparity", _poke("disparity", -3.0)),
    ("a weight above 1", _poke("weight", 1.5)),
    ("a negative weight", _poke("weight", -0.25)),
    ("a NaN weight", _poke("weight", NAN)),
    ("endpoint as bool", _dtype("endpoint", array_pb2.D_TYPE_BOOL, 1)),
    ("disparity as int64", _dtype("disparity", array_pb2.D_TYPE_INT64, 8)),
    ("feature_id as float32", _dtype("feature_id", array_pb2.D_TYPE_FLOAT32, 4)),
    ("dtype code unknown (99)", _field("weight.dtype", 99)),
    ("endpoint shape 2^40 x 3", _shape("endpoint", [2**40, 3])),
    ("weight count 2^62", _shape("weight", [2**62])),
    ("endpoint with 4 columns", _shape("endpoint", [0, 4])),
    ("compression code unknown (77)", _compression("weight", 77)),
    ("corrupt zstd data", _compression("endpoint", array_pb2.COMPRESSION_ZSTD, lambda rng: rng.randbytes(300))),
    ("corrupt zlib data", _compression("disparity", array_pb2.COMPRESSION_ZLIB, lambda rng: rng.randbytes(300))),
    ("fixed point with a negative scale", _fixed_negative),
    ("part beyond its parts", lambda m, rng: (_field("part", 3)(m, rng), _field("parts", 2)(m, rng))),
    ("parts at uint32 max", _field("parts", 2**32 - 1)),
    ("a NaN left_origin", _field("left_origin.x", NAN)),
    ("an infinite right_origin", _field("right_origin.y", -INF)),
    ("camera centres coincide", _baseline(0.0)),
    ("baseline 10x the rig's", _baseline(10.0)),
    ("t_world_rig quaternion of norm 2", _field("t_world_rig.rotation.w", 2.0)),
    ("t_world_rig translation NaN", _field("t_world_rig.translation.z", NAN)),
    ("frame_index at uint64 max", _field("frame_index", 2**64 - 1)),
    ("header frame_id not world", _field("header.frame_id", "rig")),
    ("endpoint array missing", _clear("endpoint")),
    ("weight array missing", _clear("weight")),
    ("depth_bounds with 3 columns", lambda m, rng: _set(m, "depth_bounds", np.ones((m.weight.shape[0], 3), np.float32))),
]  # fmt: skip
