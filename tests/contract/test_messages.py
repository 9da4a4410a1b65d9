"""Every message type round-trips publish → subscribe with its schema in the encoding."""

from __future__ import annotations

import time

import pytest
from google.protobuf.descriptor import FieldDescriptor

from stereogrid.messages import codec
from stereogrid.runtime import bus, keys

ALL_TYPES = sorted(codec.MESSAGE_TYPES)


def populate(msg, depth: int = 0) -> None:
    """Set every field of msg (first member of each oneof) to a non-default value."""
    seen_oneofs = set()
    for field in msg.DESCRIPTOR.fields:
        if field.containing_oneof is not None:
            if field.containing_oneof.name in seen_oneofs:
                continue
            seen_oneofs.add(field.containing_oneof.name)
        repeated = field.is_repeated
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if field.message_type.GetOptions().map_entry:
                getattr(msg, field.name)["k"] = 1.5
            elif depth < 4:
                sub = getattr(msg, field.name).add() if repeated else getattr(msg, field.name)
                populate(sub, depth + 1)
                if not repeated and not sub.ListFields():
                    sub.SetInParent()
            continue
        value = {
            FieldDescriptor.TYPE_DOUBLE: 1.25,
            FieldDescriptor.TYPE_FLOAT: 1.5,
            FieldDescriptor.TYPE_INT64: -7,
            FieldDescriptor.TYPE_UINT64: 7,
            FieldDescriptor.TYPE_INT32: -3,
            FieldDescriptor.TYPE_UINT32: 3,
            FieldDescriptor.TYPE_BOOL: True,
            FieldDescriptor.TYPE_STRING: "x",
            FieldDescriptor.TYPE_BYTES: b"\x00\x01\x02",
            FieldDescriptor.TYPE_ENUM: 1,
        }[field.type]
        if repeated:
            getattr(msg, field.name).extend([value, value])
        else:
            setattr(msg, field.name, value)


def put_until_received(pub, msg, received: list, timeout: float = 10.0) -> None:
    """Publish until something arrives: a new subscription's route can take a moment on a loaded
    machine, and what this test checks is the content and encoding, not the first put."""
    deadline = time.monotonic() + timeout
    while not received:
        assert time.monotonic() < deadline, "nothing arrived over the bus"
        pub.put(msg)
        time.sleep(0.2)


@pytest.mark.parametrize("full_name", ALL_TYPES)
def test_every_message_type_round_trips(session_pair, full_name):
    a, b = session_pair
    cls = codec.MESSAGE_TYPES[full_name]
    msg = cls()
    populate(msg)
    key = keys.topic("robot1", "contract", full_name.split(".")[-1].lower())
    got = []
    sub = bus.Subscriber(b, key, cls, callback=got.append)
    pub = bus.Publisher(a, key, cls)
    assert pub.wait_for_subscribers()
    put_until_received(pub, msg, got)
    assert got[0].message == msg
    assert got[0].key == key
    assert sub.counters.rejected == 0
    raw = []
    raw_sub = bus.RawSubscriber(b, key, raw.append)
    put_until_received(pub, msg, raw)
    assert bus.split_encoding(raw[0].encoding) == ("application/protobuf", full_name)
    raw_sub.close()
    sub.close()
    pub.close()


def test_message_names_follow_the_style_guide():
    for full_name, cls in codec.MESSAGE_TYPES.items():
        package, _, name = full_name.rpartition(".")
        assert package == "stereogrid.v1"
        assert name[0].isupper() and "_" not in name, name
        for field in cls.DESCRIPTOR.fields:
            assert field.name == field.name.lower(), (
                f"{full_name}.{field.name} is not lower_snake_case"
            )
        for enum in cls.DESCRIPTOR.file.enum_types_by_name.values():
            prefix = "".join("_" + c if c.isupper() else c for c in enum.name).lstrip("_").upper()
            assert enum.values[0].name == f"{prefix}_UNSPECIFIED", enum.name
            for value in enum.values:
                assert value.name.startswith(prefix + "_"), value.name


def test_generated_code_is_current():
    import subprocess
    import sys

    from tests.conftest import REPO

    result = subprocess.run(
        [sys.executable, str(REPO / "proto" / "generate.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
