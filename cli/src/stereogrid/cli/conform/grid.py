"""The grid contract's kit (proto/contracts/grid.md): StereoEvidence in (the office's exact depth,
placed as our stereo stage places it, each pair in two parts), GridUpdate and GridSnapshot out,
the snapshot procedure."""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from stereogrid.messages.codec import MessageError
from stereogrid.messages.grid import msg_to_grid_update, msg_to_snapshot, region_query_to_msg
from stereogrid.runtime import bus
from stereogrid.v1 import array_pb2, evidence_pb2, grid_pb2

from . import inputs, kit
from .base import Contract
from .stereo import STEREOGRID

OFFICE_GRID = [
    "--set", "origin=[0.0, 0.0, 0.0]", "--set", f"cell_size={inputs.OFFICE_SPEC.cell_size}",
    "--set", f"dims={list(inputs.OFFICE_SPEC.dims)}", "--set", "model.focal_px=554.2562584220408",
]  # fmt: skip


class GridContract(Contract):
    service = "grid"
    implementations: ClassVar[dict[str, list[str]]] = {
        "ours": [
            *STEREOGRID,
            "grid",
            "--rerun",
            "off",
            *OFFICE_GRID,
            "--set",
            "snapshot_period_s=0.5",
        ],
        "octomap": [
            *STEREOGRID,
            "grid-octomap",
            "--rerun",
            "off",
            *OFFICE_GRID,
            "--set",
            "snapshot_period_s=0.5",
        ],
    }
    frames = 3

    def prepare(self) -> None:
        self.office = inputs.office(self.frames)
        self.evidence = [inputs.truth_evidence(self.office, i) for i in range(self.frames)]
        self.pub = bus.Publisher(self.session, self.key("stereo", "evidence"),
                                 evidence_pb2.StereoEvidence, block_when_congested=True)  # fmt: skip
        self.updates = kit.Capture(self.session, self.key("grid", "updates"))
        self.snapshots = kit.Capture(self.session, self.key("grid", "snapshot"))
        ok = self.pub.wait_for_subscribers(timeout=30, settle=0.3)
        self.check("subscribes", ok, f"a subscriber on {self.pub.key}" if ok else
                   f"nobody subscribed to {self.pub.key} within 30 s")  # fmt: skip
        self._seq = 0

    def _send(self, i: int, stamp_offset: int = 0) -> None:
        ev = self.evidence[i]
        half = len(ev.disparity) // 2
        for part, rows in enumerate((slice(0, half), slice(half, None))):
            m = inputs.evidence_message(self.office, i, ev, seq=self._seq, part=part, parts=2,
                                        rows=rows)  # fmt: skip
            m.header.stamp_ns += stamp_offset
            self.pub.put(m)
        self._seq += 1

    def _update_for(self, stamp: int, start: int, timeout: float):
        return self.updates.first_with_stamp(grid_pb2.GridUpdate, stamp, start, timeout)

    def expected_processed(self) -> int:
        return self.frames

    def drive(self) -> None:
        o = self.office
        got, times = [], []
        for i in range(self.frames):
            start = len(self.updates)
            t0 = time.monotonic()
            self._send(i)
            m = self._update_for(
                o.pairs[i].stamp_ns, start, self.startup_s if i == 0 else self.step_s
            )
            if m is None:
                break
            times.append(time.monotonic() - t0)
            got.append(m)
        self.check("update per pair", len(got) == self.frames,
                   f"{len(got)} of {self.frames} pairs (2 parts each) answered by a GridUpdate in "
                   f"{', '.join(f'{t * 1e3:.0f}' for t in times)} ms")  # fmt: skip
        bad = []
        for s in self.updates.since(0):
            m, why = kit.decode_sample(s, grid_pb2.GridUpdate)
            if m is None:
                bad.append(why)
                continue
            try:
                msg_to_grid_update(m)
            except MessageError as exc:
                bad.append(str(exc))
        problems = []
        for i, m in enumerate(got):
            p = o.pairs[i]
            if m.header.frame_id != "world" or not m.header.source:
                problems.append(
                    f"update {i}: frame_id {m.header.frame_id!r} (world) / source {m.header.source!r}"
                )
            if m.frame_index != p.index:
                problems.append(
                    f"update {i}: frame_index {m.frame_index}, the evidence's is {p.index}"
                )
            if i and m.sensings != got[i - 1].sensings + 1:
                problems.append(
                    f"sensings went {got[i - 1].sensings} -> {m.sensings}: a pair in parts is one sensing"
                )
        self.check("updates", not bad and not problems and bool(got),
                   (f"undecodable: {bad[0]}" if bad else problems[0]) if (bad or problems) else
                   f"stamps carried, frame_id world, one sensing a pair (sensings {got[0].sensings} .. {got[-1].sensings})"
                   if got else "no update")  # fmt: skip
        if not got:
            return
        self._check_snapshot(got[-1].sensings)

    def _check_snapshot(self, sensings: int) -> None:
        kind, snap = kit.call_raw(
            self.session,
            self.procedure("snapshot"),
            grid_pb2.GridRegionQuery(),
            grid_pb2.GridSnapshot,
        )
        if kind != "ok":
            self.check(
                "snapshot procedure", False, f"{self.procedure('snapshot')} answered {kind}: {snap}"
            )
            return
        try:
            s = msg_to_snapshot(snap)
        except MessageError as exc:
            self.check("snapshot procedure", False, f"the reply does not validate: {exc}")
            return
        problems = []
        if snap.header.frame_id != "world":
            problems.append(f"frame_id {snap.header.frame_id!r}, expected 'world'")
        if snap.updates != sensings:
            problems.append(f"updates {snap.updates}, the last GridUpdate said {sensings} sensings")
        if tuple(s.offset) != (0, 0, 0) or s.evidence.shape != s.spec.dims:
            problems.append(f"the whole grid is a block {s.evidence.shape} at {tuple(s.offset)}")
        self.check("snapshot procedure", not problems, problems[0] if problems else
                   f"{s.spec.describe()}, scale {s.evidence_scale:g} per nat, {snap.updates} updates")  # fmt: skip
        # where the evidence should be: occupied at the endpoints, free half way along the rays
        spec, grid = s.spec, s.evidence
        occ, free, inside = [], [], 0
        for ev in self.evidence:
            for pts, want in (
                (ev.endpoints, occ),
                (ev.left_origin + 0.5 * (ev.endpoints - ev.left_origin), free),
            ):
                ijk = np.floor((pts - np.asarray(spec.origin)) / spec.cell_size).astype(int)
                ok = ((ijk >= 0) & (ijk < np.asarray(spec.dims))).all(axis=1)
                if want is occ:
                    inside += int(ok.sum())
                want.append(grid[tuple(ijk[ok].T)])
        occ_v, free_v = np.concatenate(occ), np.concatenate(free)
        if inside < 200:
            self.check("units and frames", False, f"only {inside} endpoints fall inside the grid "
                       f"{spec.describe()} at {spec.origin}: it does not cover the office")  # fmt: skip
        else:
            f_occ, f_free = float((occ_v > 0).mean()), float((free_v < 0).mean())
            self.report.figures.update(endpoint_cells_positive=f_occ, midray_cells_negative=f_free)
            self.check(
                "units and frames", f_occ >= 0.5 and f_free >= 0.5,
                f"{f_occ:.0%} of endpoint cells hold positive evidence, {f_free:.0%} of mid-ray "
                "cells negative (each >= 50 %)",
            )  # fmt: skip
        # a region: its block is the whole grid's at its offset
        lo = np.asarray(spec.origin) + np.asarray(spec.dims) * spec.cell_size * 0.25
        hi = np.asarray(spec.origin) + np.asarray(spec.dims) * spec.cell_size * 0.5
        q = region_query_to_msg(lo, hi, compression=array_pb2.COMPRESSION_ZLIB)
        kind, reg = kit.call_raw(self.session, self.procedure("snapshot"), q, grid_pb2.GridSnapshot)
        if kind != "ok":
            self.check("region query", False, f"answered {kind}: {reg}")
        else:
            try:
                r = msg_to_snapshot(reg)
                i, j, k = r.offset
                a, b, c = r.evidence.shape
                same = np.array_equal(r.evidence, grid[i : i + a, j : j + b, k : k + c])
                near = np.allclose(
                    np.asarray(r.offset) * spec.cell_size + spec.origin,
                    lo,
                    atol=spec.cell_size * 1.01,
                )
                self.check("region query", same and near and a > 0,
                           f"block {r.evidence.shape} at {tuple(r.offset)} equals the whole grid's there"
                           if same and near else f"block {r.evidence.shape} at {tuple(r.offset)} does not match "
                           f"the box {np.round(lo, 2)} .. {np.round(hi, 2)} or the whole grid")  # fmt: skip
            except MessageError as exc:
                self.check("region query", False, f"the reply does not validate: {exc}")
        bad = region_query_to_msg(lo, hi)
        bad.min_corner.x = float("nan")
        kind, err = kit.call_raw(
            self.session, self.procedure("snapshot"), bad, grid_pb2.GridSnapshot
        )
        code = getattr(err, "code", "")
        self.check("bad request answered", kind == "err" and code == "bad_request",
                   f"a region with a NaN corner: error reply {code}: {getattr(err, 'message', err)}"[:140]
                   if kind == "err" else f"a region with a NaN corner answered {kind}")  # fmt: skip
        ok = self.snapshots.wait(lambda xs: len(xs) > 0, 5.0)
        decoded = [kit.decode_sample(x, grid_pb2.GridSnapshot) for x in self.snapshots.since(0)]
        bad = [w for m, w in decoded if m is None]
        self.check("snapshot topic", ok and not bad,
                   f"{len(decoded)} GridSnapshot published on {self.key('grid', 'snapshot')}" if ok and not bad
                   else (bad[0] if bad else f"no GridSnapshot on {self.key('grid', 'snapshot')} within 5 s"))  # fmt: skip

    def bad_key(self):
        return self.key("stereo", "evidence"), evidence_pb2.StereoEvidence

    def malformed(self):
        m = inputs.evidence_message(self.office, 0, self.evidence[0], seq=0)
        m.endpoint.data = m.endpoint.data[:-12]
        m.header.stamp_ns += 7
        return "a StereoEvidence whose endpoint array is one row short", m

    def good_again(self):
        start = len(self.updates)
        self._send(1, stamp_offset=99)
        m = self._update_for(self.office.pairs[1].stamp_ns + 99, start, self.step_s)
        return m is not None, ("good evidence after the bad ones still gets its GridUpdate" if m is not None
                               else f"no GridUpdate within {self.step_s:g} s for good evidence after the bad ones")  # fmt: skip

    def close(self) -> None:
        for x in ("updates", "snapshots", "pub"):
            if hasattr(self, x):
                getattr(self, x).close()
