"""Checkpoints: exact round trips, atomic writes, damage detected and named."""

from __future__ import annotations

import numpy as np
import pytest

from stereogrid.grid import CheckpointError, EvidenceGrid, GridSpec
from stereogrid.grid.persist import MAGIC, write_atomic

SPEC = GridSpec((0.0, -1.0, 0.0), 0.05, (40, 40, 20))


def filled():
    g = EvidenceGrid(SPEC, clamp=(-20000, 30000))
    rng = np.random.default_rng(0)
    g.insert_points((0.1, 0.0, 0.5), rng.uniform((0.5, -1, 0), (2, 1, 1), (500, 3)))
    g.insert_points((0.1, 0.0, 0.5), rng.uniform((0.5, -1, 0), (2, 1, 1), (500, 3)))
    return g


def test_round_trip_is_exact(tmp_path):
    g = filled()
    path = tmp_path / "map.sggrid"
    g.save(path)
    back = EvidenceGrid.load(path)
    assert back.spec == g.spec and back.updates == 2 and back.clamp == (-20000, 30000)
    np.testing.assert_array_equal(back.data, g.data)
    assert back.data.dtype == np.int16 and back.data.flags.writeable
    assert [p.name for p in tmp_path.iterdir()] == ["map.sggrid"]  # no temporary left behind


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda b: b[: len(b) // 2], "truncated|payload is"),
        (lambda b: b[:-1] + bytes([b[-1] ^ 0xFF]), "checksum"),
        (lambda b: b"NOTAGRID" + b[8:], "magic"),
        (lambda b: b + b"tail", "appended|payload is"),
        (lambda b: b[:12], "truncated"),
        (lambda b: b"", "magic"),
    ],
)
def test_damaged_checkpoints_are_refused(tmp_path, damage, message):
    path = tmp_path / "map.sggrid"
    filled().save(path)
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(CheckpointError, match=message):
        EvidenceGrid.load(path)


def test_header_tampering_is_refused(tmp_path):
    path = tmp_path / "map.sggrid"
    filled().save(path)
    blob = path.read_bytes()
    assert blob.startswith(MAGIC)
    # Change the spec in the header (same length): the evidence no longer fits / checks.
    tampered = blob.replace(b'"dims": [40, 40, 20]', b'"dims": [40, 20, 40]')
    assert tampered != blob
    path.write_bytes(tampered)
    with pytest.raises(CheckpointError):
        EvidenceGrid.load(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        EvidenceGrid.load(tmp_path / "missing.sggrid")


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "map.sggrid"
    filled().save(path)
    before = path.read_bytes()

    class Unwritable:  # f.write() raises part way: nothing may replace the old file
        def __buffer__(self, flags):
            raise OSError("device went away")

    with pytest.raises((OSError, TypeError)):
        write_atomic(path, Unwritable())
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["map.sggrid"]
    EvidenceGrid.load(path)


def test_a_checkpoint_write_keeps_the_one_before(tmp_path):
    from stereogrid.grid.persist import previous_path

    path = tmp_path / "map.sggrid"
    first, second = filled(), filled()
    second.data[1, 2, 3] = 4321
    first.save(path, keep_previous=True)
    assert not previous_path(path).exists()  # nothing came before the first
    second.save(path, keep_previous=True)
    np.testing.assert_array_equal(EvidenceGrid.load(path).data, second.data)
    np.testing.assert_array_equal(EvidenceGrid.load(previous_path(path)).data, first.data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.sggrid", "map.sggrid.prev"]


def test_a_damaged_checkpoint_never_pushes_out_a_good_previous_one(tmp_path):
    from stereogrid.grid.persist import previous_path

    path = tmp_path / "map.sggrid"
    first = filled()
    first.save(path, keep_previous=True)
    filled().save(path, keep_previous=True)
    path.write_bytes(path.read_bytes()[:-1] + b"\x00")  # rots on disk
    third = filled()
    third.data[0, 0, 0] = 7
    third.save(path, keep_previous=True)
    np.testing.assert_array_equal(EvidenceGrid.load(path).data, third.data)
    np.testing.assert_array_equal(EvidenceGrid.load(previous_path(path)).data, first.data)
