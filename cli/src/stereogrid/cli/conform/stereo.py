"""The stereo contract's kit (proto/contracts/stereo.md): office frames and their calibration in,
StereoEvidence out, checked against the office's exact depth."""

from __future__ import annotations

import itertools
import sys
import time
from typing import ClassVar

import numpy as np

from stereogrid.messages.codec import MessageError
from stereogrid.messages.evidence import msg_to_evidence
from stereogrid.runtime import bus
from stereogrid.v1 import calibration_pb2, evidence_pb2, stereo_frame_pb2

from . import inputs, kit
from .base import Contract

STEREOGRID = [sys.executable, "-m", "stereogrid.cli.main"]


class StereoContract(Contract):
    service = "stereo"
    implementations: ClassVar[dict[str, list[str]]] = {
        "ours": [*STEREOGRID, "stereo", "--rerun", "off"],
        "sgbm": [*STEREOGRID, "stereo-sgbm", "--rerun", "off"],
        "example": [sys.executable, "examples/stereo_service.py"],
    }
    frames = 3

    def prepare(self) -> None:
        self.office = inputs.office(self.frames)
        self.calib = bus.Latched(
            self.session, self.key("camera", "calibration"), calibration_pb2.StereoCalibration
        )
        self.calib.put(self.office.calibration())
        self.pub = bus.Publisher(self.session, self.key("camera", "frames"),
                                 stereo_frame_pb2.StereoFrame, block_when_congested=True)  # fmt: skip
        self.cap = kit.Capture(self.session, self.key("stereo", "evidence"))
        self._decoded: list = []
        ok = self.pub.wait_for_subscribers(timeout=30, settle=0.3)
        self.check("subscribes", ok, f"a subscriber on {self.pub.key}" if ok else
                   f"nobody subscribed to {self.pub.key} within 30 s")  # fmt: skip
        self.calib.put(self.office.calibration())  # again: its subscription is up by now
        time.sleep(0.3)

    def _decode_new(self) -> list:
        for s in self.cap.since(len(self._decoded)):
            msg, why = kit.decode_sample(s, evidence_pb2.StereoEvidence)
            if msg is not None:
                try:
                    msg_to_evidence(msg)
                except MessageError as exc:
                    msg, why = None, f"decodes but does not validate: {exc}"
            self._decoded.append((s, msg, why))
        return self._decoded

    def _wait_frame(self, frame_index: int, start: int, timeout: float):
        """The messages of frame_index's evidence from decoded row `start` on, once all its
        parts are in (None at the timeout)."""
        deadline = time.monotonic() + timeout
        while True:
            rows = [(s, m) for s, m, _ in self._decode_new()[start:]
                    if m is not None and m.frame_index == frame_index]  # fmt: skip
            if rows:
                parts = max(1, rows[0][1].parts)
                if {m.part for _, m in rows} >= set(range(parts)):
                    return rows
            if time.monotonic() > deadline:
                return None
            n = len(self._decoded)
            self.cap.wait(lambda xs, n=n: len(xs) > n, 0.2)

    def expected_processed(self) -> int:
        return self.frames

    def drive(self) -> None:
        o = self.office
        got, times = {}, []
        for i in range(self.frames):
            start = len(self._decode_new())
            t0 = time.monotonic()
            self.pub.put(o.frame(i))
            rows = self._wait_frame(
                o.pairs[i].index, start, self.startup_s if i == 0 else self.step_s
            )
            if rows is None:
                break
            times.append(max(s.t for s, _ in rows) - t0)
            got[i] = rows
        n_msgs = len(self._decode_new())
        self.check(
            "evidence per frame", len(got) == self.frames,
            f"{len(got)} of {self.frames} frames answered, in {n_msgs} messages; frame -> last "
            f"part {', '.join(f'{t * 1e3:.0f}' for t in times)} ms",
        )  # fmt: skip
        bad = [why for _, m, why in self._decoded if m is None]
        self.check("schema", n_msgs > 0 and not bad,
                   f"{n_msgs} StereoEvidence decode and validate" if not bad else
                   f"{len(bad)} of {n_msgs} messages rejected: {bad[0]}")  # fmt: skip
        if not got:
            return
        self._check_headers(got)
        self._check_geometry(got)

    def _check_headers(self, got) -> None:
        o = self.office
        problems, seqs = [], []
        for i, rows in got.items():
            p = o.pairs[i]
            for _, m in rows:
                h = m.header
                seqs.append(h.seq)
                if h.stamp_ns != p.stamp_ns:
                    problems.append(
                        f"frame {p.index}: stamp_ns {h.stamp_ns}, the frame's is {p.stamp_ns}"
                    )
                if h.frame_id != "world":
                    problems.append(f"frame {p.index}: frame_id {h.frame_id!r}, expected 'world'")
                if not h.source:
                    problems.append(f"frame {p.index}: header.source is empty")
            parts = [m.part for _, m in rows]
            if parts != sorted(parts) or len(set(parts)) != len(parts):
                problems.append(f"frame {p.index}: parts arrived as {parts}")
            if len({max(1, m.parts) for _, m in rows}) != 1:
                problems.append(f"frame {p.index}: its parts disagree on parts")
        if any(b < a for a, b in itertools.pairwise(seqs)):
            problems.append(f"header.seq goes back: {seqs}")
        order = [m.frame_index for _, m, _ in self._decoded if m is not None]
        if order != sorted(order):
            problems.append(f"evidence came out of frame order: {order}")
        self.check("header and order", not problems, problems[0] if problems else
                   "stamps carried unchanged, frame_id world, source set, parts and seq in order")  # fmt: skip

    def _check_geometry(self, got) -> None:
        o, rig = self.office, self.office.rig
        fb = rig.fx * rig.baseline_m
        frames, units, scene = [], [], []
        agree, counts = [], []
        for i, rows in got.items():
            p = o.pairs[i]
            evs = [msg_to_evidence(m) for _, m in rows]
            T = o.T_world_left(i)
            left = evs[0].left_origin
            if evs[0].T_world_rig is not None and not np.allclose(
                evs[0].T_world_rig, p.T_world_rig, atol=1e-6
            ):
                frames.append(f"frame {p.index}: t_world_rig is not the frame's odometry")
            if np.linalg.norm(left - T[:3, 3]) > 1e-3:
                frames.append(f"frame {p.index}: left_origin {np.round(left, 3)} is not the left "
                              f"camera's centre {np.round(T[:3, 3], 3)} (odometry pose x T_rig_left)")  # fmt: skip
            b = np.linalg.norm(evs[0].right_origin - left)
            if abs(b - rig.baseline_m) > 0.01 * rig.baseline_m:
                frames.append(
                    f"frame {p.index}: camera centres {b:.4f} m apart, baseline {rig.baseline_m:.4f} m"
                )
            end = np.concatenate([e.endpoints for e in evs]).astype(np.float64)
            d = np.concatenate([e.disparities for e in evs]).astype(np.float64)
            w = np.concatenate([e.weights for e in evs]).astype(np.float64)
            counts.append(len(d))
            if len(d) == 0:
                units.append(f"frame {p.index}: no hypotheses")
                continue
            cam = (end - T[:3, 3]) @ T[:3, :3]  # world -> left camera
            z = cam[:, 2]
            if not ((d > 0).all() and (d < rig.width).all()):
                units.append(
                    f"frame {p.index}: disparities {d.min():.2f} .. {d.max():.2f} px outside (0, width)"
                )
            rel = np.abs(z - fb / np.maximum(d, 1e-9)) / np.maximum(fb / np.maximum(d, 1e-9), 1e-9)
            if np.median(rel) > 0.01:
                units.append(f"frame {p.index}: endpoint depth along the left axis is not f b / d "
                             f"(median relative error {np.median(rel):.3g}; median depth {np.median(z):.3g} m, "
                             f"f b / d {np.median(fb / d):.3g} m): not metres in the world frame?")  # fmt: skip
            if not ((w > 0).all() and (w <= 1).all()):
                units.append(
                    f"frame {p.index}: weights {w.min():.3g} .. {w.max():.3g} outside (0, 1]"
                )
            ids = (
                np.concatenate([e.feature_id for e in evs])
                if all(e.feature_id is not None for e in evs)
                else None
            )
            px = (
                np.concatenate([e.feature_px for e in evs])
                if all(e.feature_px is not None for e in evs)
                else None
            )
            if ids is not None:
                sums = np.bincount(ids.astype(np.int64), weights=w)
                if sums.max() > 1.0 + 1e-4:
                    units.append(
                        f"frame {p.index}: a feature's weights sum to {sums.max():.3f} > 1"
                    )
            if px is None:
                scene.append(
                    f"frame {p.index}: no feature_px, so nothing to check against the scene"
                )
                continue
            proj = np.stack([rig.fx * cam[:, 0] / z + rig.cx, rig.fy * cam[:, 1] / z + rig.cy], 1)
            off = np.linalg.norm(proj - px, axis=1)
            if np.median(off) > 1.0:
                units.append(
                    f"frame {p.index}: endpoints reproject {np.median(off):.1f} px (median) from feature_px"
                )
            # the best hypothesis of each feature against the exact depth at its pixel
            key = ids if ids is not None else np.arange(len(d))
            order = np.lexsort((-w, key))
            first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
            uu = np.clip(np.rint(px[first, 0]).astype(int), 0, rig.width - 1)
            vv = np.clip(np.rint(px[first, 1]).astype(int), 0, rig.height - 1)
            truth = p.gt.depth_left[vv, uu]
            ok = np.isfinite(truth)
            err = np.abs(z[first][ok] - truth[ok]) / truth[ok]
            agree.append(float((err < 0.05).mean()) if ok.any() else 0.0)
        self.check("frames", not frames, frames[0] if frames else
                   "t_world_rig is the frame's odometry; camera centres at the rig's left and right cameras")  # fmt: skip
        self.check("units", not units, units[0] if units else
                   "endpoints in world metres at f b / d, reproject onto feature_px; weights in (0, 1]")  # fmt: skip
        self.report.figures["hypotheses_per_frame"] = float(np.mean(counts)) if counts else 0.0
        self.report.figures["best_within_5pct"] = float(np.mean(agree)) if agree else 0.0
        ok = not scene and agree and min(agree) >= 0.5 and min(counts) >= 200
        self.check(
            "agrees with the scene", ok,
            scene[0] if scene else f"best hypothesis within 5 % of the exact depth for "
            f"{', '.join(f'{a:.0%}' for a in agree)} of features (>= 50 %); "
            f"{', '.join(str(c) for c in counts)} hypotheses a frame (>= 200)",
        )  # fmt: skip

    def bad_key(self):
        return self.key("camera", "frames"), stereo_frame_pb2.StereoFrame

    def malformed(self):
        m = self.office.frame(0)
        m.left.data = m.left.data[:1000]
        return "a StereoFrame whose left image is 1000 bytes short of 640 x 480", m

    def good_again(self):
        m = self.office.frame(0)
        m.frame_index = 99
        m.header.stamp_ns += 99
        start = len(self._decode_new())
        self.pub.put(m)
        rows = self._wait_frame(99, start, self.step_s)
        return rows is not None, (
            "a good frame after the bad ones still gets its evidence"
            if rows is not None
            else f"no evidence for a good frame within {self.step_s:g} s after the bad ones"
        )

    def close(self) -> None:
        for x in ("cap", "pub", "calib"):
            if hasattr(self, x):
                getattr(self, x).close()
