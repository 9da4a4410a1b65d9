"""Rerun setup: one application id, one recording id per run shared by every process.

Sinks: "off", "file" (an .rrd per process, merged afterwards) or "grpc" (a viewer). Entity paths
follow coordinate frames (world/rig/left/image ...); per-service figures go to stats/{service}/{metric}.
Timelines: capture_time (from the header's stamp_ns) and frame.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import subprocess
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # rerun takes about a second to import; only processes that log pay for it
    import rerun as rr

log = logging.getLogger("stereogrid.recording")

APPLICATION_ID = "stereogrid"
RECORDING_ID_ENV = "SG_RECORDING_ID"
RERUN_ENV = "SG_RERUN"  # "off", "file:PATH" or "grpc:URL"
RERUN_PERIOD_ENV = "SG_RERUN_PERIOD_S"  # a graph's rerun.period_s (ThrottledRecording)
RERUN_ROTATE_ENV = "SG_RERUN_ROTATE_S"  # a graph's rerun.rotate_s (RotatingRecording)


@dataclass
class RecordingConfig:
    sink: str = "off"  # "off", "file" or "grpc"
    path: str = ""  # .rrd path for the file sink
    url: str = "rerun+http://127.0.0.1:9876/proxy"
    recording_id: str = ""  # empty: from SG_RECORDING_ID, else a new one
    # one frame's views per this many seconds (0: every frame; ThrottledRecording)
    period_s: float = 0.0
    # a new file part per this many seconds (0: one file; RotatingRecording)
    rotate_s: float = 0.0


def new_recording_id() -> str:
    return str(uuid.uuid4())


def from_env(default: RecordingConfig | None = None) -> RecordingConfig:
    """The recording a graph runner handed down through the environment, if any."""
    config = default or RecordingConfig()
    spec = os.environ.get(RERUN_ENV, "")
    if spec.startswith("file:"):
        config = RecordingConfig("file", spec[5:], config.url, config.recording_id)
    elif spec.startswith("grpc:"):
        config = RecordingConfig("grpc", config.path, spec[5:], config.recording_id)
    elif spec == "off":
        config = RecordingConfig("off", config.path, config.url, config.recording_id)
    for env, field_name, zero in (
        (RERUN_PERIOD_ENV, "period_s", "every frame is logged"),
        (RERUN_ROTATE_ENV, "rotate_s", "one file is written"),
    ):
        value = os.environ.get(env, "")
        if value:
            try:
                config = dataclasses.replace(config, **{field_name: max(0.0, float(value))})
            except ValueError:
                log.warning("%s=%r is not a number of seconds; %s", env, value, zero)
    return config


class ThrottledRecording:
    """A recording stream that keeps one frame's views in every `period_s` seconds.

    A node logs a frame's views after setting the "capture_time" timeline; what it logs until it
    next sets it is kept when this process's clock has moved on by period_s since the last kept
    frame, else dropped: the bytes a long run writes are bounded by the period, not by the
    camera's rate (capture stamps are not the measure: a simulated route's are a second apart
    whatever the rate). Static logs always go through; every other call is the stream's own."""

    def __init__(self, rec: rr.RecordingStream, period_s: float, clock=time.monotonic):
        self._rec = rec
        self._period_s = float(period_s)
        self._clock = clock
        self._kept_at: float | None = None
        self.keep = True
        self.dropped_frames = 0

    def set_time(self, timeline: str, **kwargs) -> None:
        if timeline == "capture_time":
            now = self._clock()
            self.keep = self._kept_at is None or now - self._kept_at >= self._period_s
            if self.keep:
                self._kept_at = now
            else:
                self.dropped_frames += 1
        self._rec.set_time(timeline, **kwargs)

    def log(self, path, *args, static: bool = False, **kwargs) -> None:
        if static or self.keep:
            self._rec.log(path, *args, static=static, **kwargs)

    def __getattr__(self, name):
        return getattr(self._rec, name)


class RotatingRecording:
    """A file recording that starts a new part every `rotate_s` seconds, at a frame's start.

    Long runs get files of a bounded size. rerun's SDK (0.41) holds memory for what a stream has
    written until the stream is closed (about 56 KB per logged pair of images and depth maps in
    a one-process test, given back at each rotation); in an hour of the robot + base graph it did
    not stop the services' growth, and each service's threads rose once, from ~20 to ~80, so the
    shipped graph does not rotate. Part 0 is PATH, part k PATH.k.rrd, all one recording id, so
    merge_rrd joins them; each part gets the static logs again and so opens on its own."""

    def __init__(self, open_part, rotate_s: float, clock=time.monotonic):
        self._open_part = open_part  # part number -> a stream saving to that part's file
        self._rotate_s = float(rotate_s)
        self._clock = clock
        self.part = 0
        self._rec = open_part(0)
        self._opened_at = clock()
        self._static: dict[str, tuple[tuple, dict]] = {}  # path -> its latest static log

    @staticmethod
    def part_path(path: Path, part: int) -> Path:
        return path if part == 0 else path.with_name(f"{path.stem}.{part}{path.suffix}")

    def set_time(self, timeline: str, **kwargs) -> None:
        if timeline == "capture_time" and self._clock() - self._opened_at >= self._rotate_s:
            self._rotate()
        self._rec.set_time(timeline, **kwargs)

    def _rotate(self) -> None:
        old = self._rec
        self.part += 1
        self._rec = self._open_part(self.part)
        self._opened_at = self._clock()
        for path, (args, kwargs) in self._static.items():
            self._rec.log(path, *args, static=True, **kwargs)
        old.flush()
        old.disconnect()

    def log(self, path, *args, static: bool = False, **kwargs) -> None:
        if static:
            self._static[str(path)] = (args, kwargs)
        self._rec.log(path, *args, static=static, **kwargs)

    def __getattr__(self, name):
        return getattr(self._rec, name)


def open_recording(config: RecordingConfig) -> rr.RecordingStream | None:
    """A recording stream for this process, or None when logging is off."""
    if config.sink == "off":
        return None
    import rerun as rr

    recording_id = config.recording_id or os.environ.get(RECORDING_ID_ENV) or new_recording_id()
    if config.sink == "file":
        if not config.path:
            raise ValueError("rerun file sink needs a path")
        path = Path(config.path)
        path.parent.mkdir(parents=True, exist_ok=True)

        def open_part(part: int) -> rr.RecordingStream:
            stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
            stream.save(RotatingRecording.part_path(path, part))
            return stream

        rec = RotatingRecording(open_part, config.rotate_s) if config.rotate_s > 0 else open_part(0)
    elif config.sink == "grpc":
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        rec.connect_grpc(config.url)
    else:
        raise ValueError(f"rerun sink {config.sink!r}: expected off, file or grpc")
    if config.period_s > 0:
        return ThrottledRecording(rec, config.period_s)
    return rec


def set_time(rec: rr.RecordingStream | None, stamp_ns: int, frame: int | None = None) -> None:
    if rec is None:
        return
    rec.set_time("capture_time", timestamp=np.datetime64(int(stamp_ns), "ns"))
    if frame is not None:
        rec.set_time("frame", sequence=int(frame))


def log_stat(rec: rr.RecordingStream | None, service: str, metric: str, value: float) -> None:
    if rec is not None:
        import rerun as rr

        rec.log(f"stats/{service}/{metric}", rr.Scalars(float(value)))


def log_image(rec: rr.RecordingStream | None, path: str, image: np.ndarray) -> None:
    if rec is not None:
        import rerun as rr

        rec.log(path, rr.Image(image))


def log_pose(rec: rr.RecordingStream | None, path: str, T_parent_child: np.ndarray) -> None:
    if rec is not None:
        import rerun as rr

        T = np.asarray(T_parent_child, dtype=np.float64)
        rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))


def merge_rrd(inputs: list[Path], output: Path) -> Path:
    """Merge per-process .rrd files (same recording id) into one with `rerun rrd merge`."""
    inputs = [p for p in inputs if p.exists() and p.stat().st_size > 0]
    if not inputs:
        raise FileNotFoundError("no .rrd files to merge")
    subprocess.run(
        [rerun_cli(), "rrd", "merge", *map(str, inputs), "-o", str(output)],
        check=True,
        capture_output=True,
    )
    return output


def verify_rrd(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)


def rerun_cli() -> str:
    """The `rerun` executable that came with the rerun-sdk in this environment."""
    import shutil
    import sys

    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the rerun command (from rerun-sdk) is not installed")
    return found


def rrd_contents(path: Path) -> tuple[set[str], set[str]]:
    """(recording ids, entity paths) held by an .rrd file, read with `rerun rrd print`."""
    import re

    out = subprocess.run(
        [rerun_cli(), "rrd", "print", str(path)], capture_output=True, text=True, check=True
    )
    ids = set(re.findall(r'Recording,\s*"([^"]+)"', out.stdout))
    paths = set(re.findall(r" - (/\S+) - ", out.stdout))
    return ids, paths
