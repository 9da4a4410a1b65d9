"""calibrate node: the `calibrate` procedure (CalibrateRequest → StereoCalibration, or an error
reply that says what was wrong) on sg/@v1/{robot}/calibrate/@rpc/calibrate, and the current
calibration published latched on sg/@v1/{robot}/calibrate/calibration.

Request conventions:
- target_kind "flatfish": one image (a single camera) or two (left, right); aim_points holds an
  (x, y) pair per image in spot spacings from the centre spot; target_distance_m and
  rectified_hfov_deg as measured and wanted; the pattern's spot spacing is the node's config.
- "chessboard", "circle_grid", "asymmetric_circle_grid": images alternate left, right (pairs of
  views); the pattern size and spacing are the node's config; rectified_hfov_deg 0 = automatic.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np

from stereogrid.calibrate import flatfish, standard
from stereogrid.calibrate.calibration import Calibration, load, save
from stereogrid.calibrate.config import CalibrateConfig
from stereogrid.calibrate.errors import CalibrationError, check_same_size
from stereogrid.messages import codec
from stereogrid.messages.calibration import calibration_to_msg
from stereogrid.runtime import bus
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.v1 import calibration_pb2

log = logging.getLogger("stereogrid.calibrate")


def with_mount(cal: Calibration, T_rig_left: list[float]) -> Calibration:
    """cal with the rig's camera mount replaced (CalibrationError for a malformed one)."""
    if not T_rig_left:
        return cal
    T = np.asarray(T_rig_left, dtype=np.float64)
    if T.size != 16 or not np.isfinite(T).all():
        raise CalibrationError(f"T_rig_left needs 16 finite numbers, got {T.size}")
    T = T.reshape(4, 4)
    R = T[:3, :3]
    if not (np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.allclose(T[3], (0, 0, 0, 1))):
        raise CalibrationError("T_rig_left is not a rigid transform")
    return dataclasses.replace(cal, rig=dataclasses.replace(cal.rig, T_rig_left=T))


def calibrate_request(
    req: calibration_pb2.CalibrateRequest, config: CalibrateConfig, rec=None
) -> Calibration:
    """The pure work of the procedure (raises CalibrationError or codec.MessageError)."""
    images = [
        codec.msg_to_image(im, name=f"image {i + 1}") for i, im in enumerate(req.target_images)
    ]
    images = [im if im.ndim == 2 else im[..., :3].mean(axis=2).astype(np.uint8) for im in images]
    if not images:
        raise CalibrationError("the request holds no target images")
    check_same_size(images)
    kind = req.target_kind or "flatfish"
    rig_id = req.rig_id or "rig"
    if kind == "flatfish":
        if len(images) not in (1, 2):
            raise CalibrationError(
                f"flatfish takes one image per camera (1 or 2), got {len(images)}"
            )
        if not math.isfinite(req.target_distance_m) or req.target_distance_m <= 0:
            raise CalibrationError(
                f"target_distance_m must be positive, got {req.target_distance_m}"
            )
        aims = list(req.aim_points)
        if len(aims) != 2 * len(images):
            raise CalibrationError(
                f"aim_points holds {len(aims)} numbers; expected an (x, y) pair per image ({2 * len(images)})"
            )
        hfov = req.rectified_hfov_deg or config.default_hfov_deg
        common = dict(
            distance_m=req.target_distance_m, spacing_m=config.spot_spacing_m, hfov_deg=hfov
        )
        if len(images) == 1:
            ff = flatfish.calibrate_camera(images[0], aim=(aims[0], aims[1]), **common)
            cams = {"left": ff}
            cal = flatfish.camera_calibration(ff, rig_id)
        else:
            cal, L, R = flatfish.calibrate_rig(
                images[0],
                images[1],
                aim_left=(aims[0], aims[1]),
                aim_right=(aims[2], aims[3]),
                rig_id=rig_id,
                **common,
            )
            cams = {"left": L, "right": R}
        if config.trace_dir or rec is not None:
            _trace(cal, cams, images, config.trace_dir, rec)
        return cal
    if kind in standard.KINDS:
        if len(images) % 2 or len(images) < 6:
            raise CalibrationError(
                f"{kind} takes left, right pairs of views (an even count, at least 3 pairs), got {len(images)} images"
            )
        target = standard.Target(
            kind, config.target_cols, config.target_rows, config.target_spacing
        )
        return standard.calibrate_stereo_views(
            images[0::2],
            images[1::2],
            target,
            config.camera_model,
            hfov_deg=req.rectified_hfov_deg or None,
            rig_id=rig_id,
        )
    raise CalibrationError(
        f"target kind {kind!r} is unknown (flatfish, {', '.join(standard.KINDS)})"
    )


def _trace(cal, cams, images, folder, rec):
    from stereogrid.calibrate import trace
    from stereogrid.calibrate.maps import rectification_maps

    maps = rectification_maps(cal)
    rl, rr = maps.remap(images[0], images[-1])
    for which, ff in cams.items():
        figs = trace.figures(
            ff, images[0] if which == "left" else images[1], rl if which == "left" else rr
        )
        if folder:
            trace.write_pngs(figs, folder, prefix=f"{which}_")
        trace.log_rerun(rec, figs, ff, which)


class CalibrateNode(Node):
    service = "calibrate"

    def __init__(self, config: NodeConfig, calibrate: CalibrateConfig | None = None):
        calibrate = calibrate or CalibrateConfig()
        super().__init__(config, calibrate)
        self.cfg = calibrate
        self._procedure: bus.Procedure | None = None
        self._latched: bus.Latched | None = None
        self._lock = threading.Lock()
        self._seq = 0
        self.current: Calibration | None = None

    def warm_up(self) -> None:
        # compile (or load) the numba kernels before anything is declared
        from stereogrid.calibrate import spots

        spots.catalogue(np.full((32, 32), 200, np.uint8))
        if self.cfg.initial_calibration:
            self.current = load(self.cfg.initial_calibration)

    def start(self) -> None:
        self._latched = bus.Latched(
            self.session, self.topic("calibration"), calibration_pb2.StereoCalibration
        )
        if self.current is not None:
            self._publish(self.current)
        self._procedure = bus.Procedure(
            self.session,
            self.procedure("calibrate"),
            calibration_pb2.CalibrateRequest,
            calibration_pb2.StereoCalibration,
            self._handle,
            counters=self.counters,
        )

    def _publish(self, cal: Calibration) -> calibration_pb2.StereoCalibration:
        with self._lock:
            header = codec.header(time.time_ns(), self._seq, "rig", self.source)
            self._seq += 1
            msg = calibration_to_msg(cal.rig, header=header, method=cal.method)
            self._latched.put(msg)
            self.current = cal
        return msg

    def _handle(self, req: calibration_pb2.CalibrateRequest) -> calibration_pb2.StereoCalibration:
        t0 = time.perf_counter()
        try:
            cal = with_mount(calibrate_request(req, self.cfg, self.rec), self.cfg.T_rig_left)
        except (CalibrationError, codec.MessageError) as exc:
            raise bus.BadRequest(str(exc)) from None
        if self.cfg.save_dir:
            save(cal, Path(self.cfg.save_dir) / f"{cal.rig.calibration_id}.yaml")
        msg = self._publish(cal)
        self.counters.latency((time.perf_counter() - t0) * 1e3)
        self.metrics["calibrations"] = float(self._seq)
        for k, v in cal.quality.items():
            self.metrics[k] = float(v)
        log.info(
            "calibrate: %s %s from %d images",
            cal.method,
            cal.rig.calibration_id,
            len(req.target_images),
        )
        return msg

    def stop(self) -> None:
        if self._procedure is not None:
            self._procedure.close()
            self._procedure = None
        if self._latched is not None:
            self._latched.close()
            self._latched = None
