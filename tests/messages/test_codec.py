"""Codec property tests: arrays of every supported dtype and shape round-trip exactly."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from stereogrid.messages import codec
from stereogrid.messages.codec import MessageError
from stereogrid.v1 import array_pb2, image_pb2, stereo_frame_pb2

COMPRESSIONS = [array_pb2.COMPRESSION_NONE, array_pb2.COMPRESSION_ZLIB, array_pb2.COMPRESSION_ZSTD]
dtypes = st.sampled_from(codec.SUPPORTED_DTYPES)
shapes = hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6)


@settings(max_examples=150, deadline=None)
@given(data=st.data(), dtype=dtypes, shape=shapes, compression=st.sampled_from(COMPRESSIONS))
def test_arrays_round_trip_exactly(data, dtype, shape, compression):
    array = data.draw(hnp.arrays(dtype, shape))
    msg = codec.array_to_msg(array, compression=compression)
    wire = msg.SerializeToString()
    back = codec.msg_to_array(codec.decode(array_pb2.NdArray, wire))
    assert back.dtype == array.dtype.newbyteorder("=") or back.dtype == array.dtype
    assert back.shape == array.shape
    # Byte equality also covers NaN payloads and signed zeros.
    assert back.tobytes() == np.ascontiguousarray(array).tobytes()


@settings(max_examples=40, deadline=None)
@given(array=hnp.arrays(np.float32, hnp.array_shapes(max_dims=2)))
def test_big_endian_and_strided_inputs_round_trip(array):
    flipped = array.astype(">f4")[..., ::-1]
    back = codec.msg_to_array(codec.array_to_msg(flipped))
    np.testing.assert_array_equal(back, flipped.astype("<f4"))


def test_unsupported_dtype_is_named():
    with pytest.raises(MessageError, match="complex128 is not supported"):
        codec.array_to_msg(np.zeros(3, dtype=np.complex128))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda m: setattr(m, "dtype", 0), "dtype code 0 is unspecified"),
        (lambda m: m.shape.append(2), "data bytes for shape"),
        (lambda m: setattr(m, "data", m.data[:-1]), "data bytes for shape"),
        (lambda m: setattr(m, "compression", 0), "compression code 0"),
        (
            lambda m: setattr(m, "compression", array_pb2.COMPRESSION_ZLIB),
            "compressed data is corrupt",
        ),
        # no data, but an axis numpy cannot hold (found by tests/properties: a ValueError, not
        # a MessageError, came out of numpy)
        (
            lambda m: (
                m.shape.__setitem__(slice(None), [0, 2**40, 2**40]),
                setattr(m, "data", b""),
            ),
            "has an axis over",
        ),
    ],
)
def test_malformed_arrays_say_what_is_wrong(mutate, message):
    msg = codec.array_to_msg(np.arange(6, dtype=np.float32).reshape(2, 3))
    mutate(msg)
    with pytest.raises(MessageError, match=message):
        codec.msg_to_array(msg, name="endpoint")


def test_expected_dtype_shape_and_finiteness_are_checked():
    msg = codec.array_to_msg(np.array([[1.0, np.nan, 2.0]], dtype=np.float32))
    with pytest.raises(MessageError, match=r"endpoint: shape is \(1, 3\), expected \(N, 2\)"):
        codec.msg_to_array(msg, name="endpoint", shape=(None, 2))
    with pytest.raises(MessageError, match="dtype is float32, expected float64"):
        codec.msg_to_array(msg, name="endpoint", dtype=np.float64)
    with pytest.raises(MessageError, match="1 of 3 values are NaN"):
        codec.msg_to_array(msg, name="endpoint", shape=(None, 3), finite=True)
    assert codec.msg_to_array(msg, shape=(None, 3)).shape == (1, 3)


def test_undecodable_payload_and_wrong_schema():
    with pytest.raises(MessageError, match=r"does not decode as stereogrid\.v1\.StereoFrame"):
        codec.decode(stereo_frame_pb2.StereoFrame, b"\xff\xff\xff\xff")
    with pytest.raises(MessageError, match=r"expected 'stereogrid\.v1\.StereoFrame'"):
        codec.decode(stereo_frame_pb2.StereoFrame, b"", "stereogrid.v1.Image")


@settings(max_examples=30, deadline=None)
@given(
    image=st.one_of(
        hnp.arrays(np.uint8, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=9)),
        hnp.arrays(np.uint16, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=9)),
        hnp.arrays(np.uint8, st.tuples(st.integers(1, 7), st.integers(1, 7), st.just(3))),
    )
)
def test_images_round_trip(image):
    back = codec.msg_to_image(
        codec.decode(image_pb2.Image, codec.image_to_msg(image).SerializeToString())
    )
    np.testing.assert_array_equal(back, image)


def test_bad_images_are_rejected():
    msg = codec.image_to_msg(np.zeros((4, 5), np.uint8))
    msg.width = 6
    with pytest.raises(
        MessageError, match="20 data bytes for 6 × 4 PIXEL_FORMAT_MONO8, expected 24"
    ):
        codec.msg_to_image(msg, name="left image")
    nan = codec.image_to_msg(np.full((2, 2), np.nan, np.float32))
    with pytest.raises(MessageError, match="NaN"):
        codec.msg_to_image(nan)


@settings(max_examples=100, deadline=None)
@given(
    angles=st.tuples(*[st.floats(-np.pi, np.pi)] * 3),
    t=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
)
def test_transforms_round_trip(angles, t):
    a, b, c = angles
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rx = np.array([[1, 0, 0], [0, np.cos(c), -np.sin(c)], [0, np.sin(c), np.cos(c)]])
    T = np.eye(4)
    T[:3, :3] = rz @ ry @ rx
    T[:3, 3] = t
    back = codec.transform_to_matrix(codec.matrix_to_transform(T))
    np.testing.assert_allclose(back, T, atol=1e-9)


def test_bad_transform_is_rejected():
    msg = codec.matrix_to_transform(np.eye(4))
    msg.rotation.w = 2.0
    with pytest.raises(MessageError, match=r"norm 2\.000000"):
        codec.transform_to_matrix(msg, name="t_world_rig")
    msg.rotation.w = float("nan")
    with pytest.raises(MessageError, match="NaN"):
        codec.transform_to_matrix(msg, name="t_world_rig")
