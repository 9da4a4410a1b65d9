"""The grid node with `kind = "sparse"` on a real bus: its snapshots hold the evidence of an
in-process dense twin fed the same messages, its checkpoint is the sparse format, and a restart
restores it exactly."""

from __future__ import annotations

import time

import numpy as np

from stereogrid.grid.sparse import SPARSE_FORMAT, SparseEvidenceGrid
from stereogrid.runtime import bus, keys
from stereogrid.v1 import evidence_pb2

from .test_node import loop, region_and_evidence, snapshot, start_node, stop, twin_grid, wait_ready

__all__ = ["loop"]  # the fixture, used by name


def test_sparse_node_matches_the_dense_twin_and_restores_its_checkpoint(loop, tmp_path):
    from .test_node import evidence

    session = loop.session
    ckpt = tmp_path / "grid.sggrid"
    rng = np.random.default_rng(3)
    pub = bus.Publisher(
        session, keys.topic("robot1", "stereo", "evidence"), evidence_pb2.StereoEvidence,
        block_when_congested=True,
    )  # fmt: skip
    msgs = [evidence(rng, seq) for seq in range(1, 5)]
    proc = start_node(loop.port, tmp_path, ckpt, "--set", "kind=sparse")
    try:
        wait_ready(session, proc)
        for m in msgs:
            pub.put(m)
        deadline = time.monotonic() + 30
        while (snap := snapshot(session)).updates < len(msgs):
            assert time.monotonic() < deadline, f"{snap.updates} sensings"
            time.sleep(0.2)
        _, got = region_and_evidence(snap)
    finally:
        stop(proc)
    want, throw = twin_grid()
    for m in msgs:
        throw(m)
    assert (want.data != 0).sum() > 1000
    np.testing.assert_array_equal(got, want.data)
    # the checkpoint written at shutdown is sparse, and holds the same evidence
    assert SPARSE_FORMAT.encode() in ckpt.read_bytes()[:4096]
    saved = SparseEvidenceGrid.load(ckpt)
    np.testing.assert_array_equal(saved.to_dense(), want.data)
    proc = start_node(loop.port, tmp_path, ckpt, "--set", "kind=sparse", name="restarted")
    try:
        first = wait_ready(session, proc)
        _, back = region_and_evidence(first)
    finally:
        stop(proc)
    assert first.updates == len(msgs)
    np.testing.assert_array_equal(back, want.data)
