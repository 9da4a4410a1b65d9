"""Live stereo cameras and video files as a source, read through OpenCV's VideoCapture.

    v4l2:/dev/video0?calib=rig.yaml[&fps=30&fourcc=MJPG]        one side-by-side UVC camera (sbs)
    v4l2:/dev/video0,/dev/video2?calib=rig.yaml[&fps=30]        two cameras, left first (pair)
    video:FILE?calib=rig.yaml                                   a side-by-side recording (sbs)
    video:LEFT,RIGHT?calib=rig.yaml                             two recordings (pair)

Options (query or keyword):

- ``calib`` (required): the rig, from a calibration file: the calibrate service's (``stereogrid
  calibrate ... --out rig.yaml``) or a folder format rig.yaml. A camera's stream carries no
  calibration. Its size is the size of one camera's image (a side-by-side frame is twice as wide).
- ``layout``: ``sbs`` (one device or file whose frames hold the left image beside the right) or
  ``pair`` (two devices or files); by default ``sbs`` for one path and ``pair`` for two.
- ``fps``: the frame rate. A camera is asked for it; a file's own rate (its container's) is
  used without it. Either way it sets the drop rule below.
- ``frames``: stop after this many pairs (0, the default: to the file's end, or never).
- ``fourcc`` (cameras): the pixel format to ask for, e.g. ``MJPG`` (UVC cameras need it for
  full-size side-by-side frames at full rate).
- ``api``: OpenCV's capture backend: ``v4l2`` (default for ``v4l2:``), ``ffmpeg`` (default for
  ``video:``), ``gstreamer`` or ``any``.
- ``retry_s`` (cameras): give up on a vanished device after this many seconds (0, the default:
  keep trying).

Stamps: a file's frames carry the container's presentation time (CAP_PROP_POS_MSEC); a camera's
the host clock (time.time_ns) when its frame is grabbed. A camera's first frame, read at open to
check its size, is not delivered (it would be stale by the first read).

Drops (``source.stats``): ``unreadable`` counts frames that did not read or decode (on either
side of a pair; for a file also the frames its container lists but never delivered), and
``gap_frames`` the frames missing between two stamps more than 1.5 frame periods apart, beyond
those already counted unreadable; ``dropped`` is their sum. A camera that stops delivering (five
failed reads in a row, or a closed device) is reported, counted in ``lost``, and opened again
with backoff (0.1 s doubling to 5 s; each try counted in ``reopens``); the stream goes on when
it is back. The time it was away is not counted as gap frames.

A source reads in order: it has no length and no random access (``source.stream`` is True); the
camera node and ``stereogrid map`` read it with ``poll()`` or by iterating.
"""

from __future__ import annotations

import logging
import math
import time
import weakref
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from stereogrid.camera.rig import SourceError, StereoPair, to_grey

log = logging.getLogger("stereogrid.camera")

OPTIONS = ("calib", "layout", "fps", "frames", "fourcc", "api", "retry_s")
LAYOUTS = ("sbs", "pair")
APIS = {
    "v4l2": cv2.CAP_V4L2,
    "ffmpeg": cv2.CAP_FFMPEG,
    "gstreamer": cv2.CAP_GSTREAMER,
    "any": cv2.CAP_ANY,
}
GAP_PERIODS = 1.5  # a stamp gap beyond this many frame periods means frames were dropped
LOST_AFTER = 5  # failed reads in a row after which a camera counts as gone
END_AFTER = 12  # failed reads in a row after which a file counts as ended
BACKOFF_S = (0.1, 5.0)  # first and longest wait before opening a vanished camera again
READ_TIMEOUT_MS = 2000  # a camera read that waits longer fails (V4L2's own default is 10 s)


@dataclass
class CaptureStats:
    pairs: int = 0
    unreadable: int = 0
    gap_frames: int = 0
    lost: int = 0
    reopens: int = 0

    @property
    def dropped(self) -> int:
        return self.unreadable + self.gap_frames

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "dropped": self.dropped}


def _release(caps: list) -> None:
    for cap in caps:
        cap.release()


class CaptureSource:
    """Stereo pairs from one side-by-side or two VideoCaptures (see the module's doc)."""

    stream = True
    scene = None
    kind = "camera"

    def __init__(
        self,
        name: str,
        paths: list[str],
        rig,
        *,
        live: bool,
        layout: str,
        api: int,
        fps: float = 0.0,
        frames: int = 0,
        fourcc: str = "",
        retry_s: float = 0.0,
    ):
        self.name = name
        self.rig = rig
        self.truth = False
        self.live = live
        self.layout = layout
        self.paths = paths
        self.stats = CaptureStats()
        self._api = api
        self._fps_asked = float(fps)
        self._frames = int(frames)
        self._fourcc = fourcc
        self._retry_s = float(retry_s)
        self._caps: list = []
        self._ended = False
        self.error = ""  # why the stream ended early (a camera given up on)
        self._failures = 0  # failed reads in a row
        self._pending_failures = 0  # failed reads since the last good pair
        self._last_stamp: int | None = None
        self._frame_no = 0  # frames consumed (read or failed) since the device was opened
        self._lost_since = 0.0
        self._retry_at = 0.0
        self._backoff = BACKOFF_S[0]
        self._caps = self._open()
        if not self._caps:
            raise SourceError(f"{name}: {self._why_not_open()}")
        self._finalizer = weakref.finalize(self, _release, self._caps)
        self.fps = self._fps_asked or self._caps[0].get(cv2.CAP_PROP_FPS) or 0.0
        if not math.isfinite(self.fps) or self.fps <= 0:
            self.fps = 0.0  # unknown: no gap rule
        counts = [int(c.get(cv2.CAP_PROP_FRAME_COUNT) or 0) for c in self._caps]
        self.frame_count = 0 if live or min(counts) <= 0 else max(counts)
        # the first pair now: a wrong size or an empty file fails at open, not mid-run. A file
        # delivers it first; a camera's is stale by the time anyone reads, and is not delivered
        self._first = self._next_pair(check=True)
        if self._first is None:
            self.close()
            raise SourceError(f"{name}: no frame could be read ({self._what()})")
        if live:
            self._first = None

    # ------------------------------------------------------------------ opening

    def _what(self) -> str:
        return "camera" if self.live else "video file"

    def _why_not_open(self) -> str:
        missing = [p for p in self.paths if not p.isdigit() and not Path(p).exists()]
        if missing:
            what = "no such device" if self.live else "no such file"
            return f"{', '.join(missing)}: {what}" + (
                " (is the camera plugged in? ls /dev/video*)" if self.live else ""
            )
        return (
            f"OpenCV's VideoCapture does not open {', '.join(self.paths)} (the "
            f"{'device is busy or not a video capture device' if self.live else 'file is not a video it decodes'})"
        )

    def _open(self) -> list:
        caps = []
        for p in self.paths:
            cap = cv2.VideoCapture(int(p) if p.isdigit() else p, self._api)
            if not cap.isOpened():
                cap.release()
                _release(caps)
                return []
            if self.live:
                self._configure(cap)
            caps.append(cap)
        return caps

    def _configure(self, cap) -> None:
        if self._fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self._fourcc))
        width = self.rig.width * (2 if self.layout == "sbs" else 1)
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.rig.height)
        if self._fps_asked:
            cap.set(cv2.CAP_PROP_FPS, self._fps_asked)
        cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, READ_TIMEOUT_MS)

    # ------------------------------------------------------------------ reading

    def _grab(self) -> tuple[np.ndarray, np.ndarray, int] | None:
        """(left, right, stamp_ns) of the next frame(s), None when one did not read."""
        caps = self._caps
        ok = caps[0].grab()
        stamp = time.time_ns()
        if ok and len(caps) > 1:
            ok = caps[1].grab()
        if not ok:
            return None
        images = []
        for cap in caps:
            ok, img = cap.retrieve()
            if not ok or img is None:
                return None
            images.append(img)
        if not self.live:
            stamp = round(caps[0].get(cv2.CAP_PROP_POS_MSEC) * 1e6)
        if self.layout == "sbs":
            img = images[0]
            if img.shape[1] % 2:
                raise SourceError(
                    f"{self.name}: a side-by-side frame {img.shape[1]}×{img.shape[0]} has an odd "
                    "width; it does not split into two images"
                )
            half = img.shape[1] // 2
            images = [img[:, :half], img[:, half:]]
        left, right = (self._grey(im) for im in images)
        return left, right, stamp

    def _grey(self, img: np.ndarray) -> np.ndarray:
        if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3:
            return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if img.ndim == 3 and img.shape[2] == 3:
            img = img[..., ::-1]  # OpenCV's BGR
        return to_grey(img, self.name)

    def _size_error(self, left: np.ndarray, right: np.ndarray) -> str | None:
        if left.shape != right.shape:
            return (
                f"{self.name}: the right images are {right.shape[1]}×{right.shape[0]}, the "
                f"left {left.shape[1]}×{left.shape[0]}; a pair's images must match"
            )
        h, w = left.shape
        if (w, h) == (self.rig.width, self.rig.height):
            return None
        frame = f"{w * 2}×{h} side-by-side frames, two" if self.layout == "sbs" else "two"
        return (
            f"{self.name}: {frame} {w}×{h} images, but the calibration is for "
            f"{self.rig.width}×{self.rig.height} images (calib= is the wrong file, or the "
            f"{'camera' if self.live else 'video'} is in another mode)"
        )

    def _next_pair(self, check: bool = False) -> StereoPair | None:
        """One read: a pair, or None (a failed read, counted; the end of a file; a lost camera)."""
        got = self._grab()
        self._frame_no += 1
        if got is None:
            self._failed()
            return None
        left, right, stamp = got
        wrong = self._size_error(left, right)
        if wrong:
            if check:
                raise SourceError(wrong)
            log.warning("%s", wrong)
            self._failed()
            return None
        self._failures = 0
        self.stats.unreadable += self._pending_failures
        if self.fps and self._last_stamp is not None:
            period = 1e9 / self.fps
            gap = stamp - self._last_stamp
            if gap > GAP_PERIODS * period:
                missed = round(gap / period) - 1
                self.stats.gap_frames += max(0, missed - self._pending_failures)
        self._pending_failures = 0
        self._last_stamp = stamp
        index = self.stats.pairs
        return StereoPair(index, stamp, left, right, None, None, None, f"{self._frame_no - 1:06d}")

    def _failed(self) -> None:
        self._failures += 1
        if self.live:
            self.stats.unreadable += 1
            if self._failures >= LOST_AFTER or not all(c.isOpened() for c in self._caps):
                self._lose()
            return
        self._pending_failures += 1
        if self._failures >= END_AFTER:
            # the end of the file: the failed reads were its end, unless the container lists
            # frames that never came
            if self.frame_count:
                self.stats.unreadable += max(
                    0, self.frame_count - self.stats.pairs - self.stats.unreadable
                )
            self._pending_failures = 0
            self._ended = True

    def _lose(self) -> None:
        self.stats.lost += 1
        _release(self._caps)
        self._caps.clear()
        now = time.monotonic()
        self._lost_since = now
        self._backoff = BACKOFF_S[0]
        self._retry_at = now + self._backoff
        self._last_stamp = None
        self._failures = 0
        log.warning("%s: the camera is gone (%d failed reads); opening it again in %.1f s",
                    self.name, LOST_AFTER, self._backoff)  # fmt: skip

    def _reopen(self) -> None:
        now = time.monotonic()
        self.stats.reopens += 1
        caps = self._open()
        if caps:
            self._caps.extend(caps)
            self._frame_no = 0
            log.warning("%s: the camera is back after %.1f s (%d tries)",
                        self.name, now - self._lost_since, self.stats.reopens)  # fmt: skip
            return
        if self._retry_s > 0 and now - self._lost_since >= self._retry_s:
            self.error = (
                f"{self.name}: the camera has been gone for {now - self._lost_since:.1f} s "
                f"(retry_s={self._retry_s:g}); {self._why_not_open()}"
            )
            log.error("%s", self.error)
            self._ended = True
            return
        self._backoff = min(self._backoff * 2, BACKOFF_S[1])
        self._retry_at = now + self._backoff

    # ------------------------------------------------------------------ the stream

    @property
    def ended(self) -> bool:
        return self._ended

    @property
    def connected(self) -> bool:
        return bool(self._caps)

    @property
    def wait_s(self) -> float:
        """How long a reader may sleep before the next poll() can do anything (a vanished
        camera's next try); 0 while frames come."""
        if self._ended or self._caps:
            return 0.0
        return max(0.0, min(self._retry_at - time.monotonic(), 0.5))

    def poll(self) -> StereoPair | None:
        """The next pair, or None: the stream ended (``ended``), a frame did not read (counted),
        or the camera is away and not due another try yet (``wait_s``)."""
        if self._ended:
            return None
        if self._frames and self.stats.pairs >= self._frames:
            self._ended = True
            return None
        if self._first is not None:
            pair, self._first = self._first, None
        elif not self._caps:
            if time.monotonic() < self._retry_at:
                return None
            self._reopen()
            return None
        else:
            pair = self._next_pair()
        if pair is not None:
            self.stats.pairs += 1
        return pair

    def __iter__(self):
        while True:
            pair = self.poll()
            if pair is not None:
                yield pair
            elif self._ended:
                return
            elif not self._caps:
                time.sleep(self.wait_s)

    def close(self) -> None:
        _release(self._caps)
        self._caps.clear()
        self._ended = True


# ----------------------------------------------------------------------- opening a spec


def _number(value, name: str, spec: str, *, integer: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0 or (integer and v != int(v)):
        what = "a whole number ≥ 0" if integer else "a number ≥ 0"
        raise SourceError(f"{spec}: {name}={value!r} must be {what}")
    return int(v) if integer else v


def open_capture(kind: str, arg: str, options: dict, calibration_reader) -> CaptureSource:
    """A CaptureSource for ``v4l2:`` or ``video:`` (arg: the paths before the query; options:
    the query's); calibration_reader(path) gives the rig of the calib= file."""
    spec = f"{kind}:{arg}"
    bad = [k for k in options if k not in OPTIONS]
    if bad:
        raise SourceError(f"{kind} options {bad} are unknown (known: {', '.join(OPTIONS)})")
    paths = [p.strip() for p in arg.split(",")] if arg else []
    if not paths or not all(paths) or len(paths) > 2:
        example = "v4l2:/dev/videoN[,/dev/videoM]" if kind == "v4l2" else "video:FILE[,RIGHT]"
        raise SourceError(f"source {spec!r} needs one or two paths: {example}?calib=rig.yaml")
    layout = str(options.get("layout", "sbs" if len(paths) == 1 else "pair")).lower()
    if layout not in LAYOUTS:
        raise SourceError(f"{spec}: layout={layout!r} is not one of {', '.join(LAYOUTS)}")
    if layout == "sbs" and len(paths) != 1:
        raise SourceError(f"{spec}: layout=sbs reads one side-by-side stream; two are given")
    if layout == "pair" and len(paths) != 2:
        raise SourceError(f"{spec}: layout=pair needs two streams, LEFT,RIGHT; one is given")
    live = kind == "v4l2"
    for name in ("fourcc", "retry_s"):
        if name in options and not live:
            raise SourceError(f"{spec}: {name}= is for cameras (v4l2:), not video files")
    fourcc = str(options.get("fourcc", ""))
    if fourcc and len(fourcc) != 4:
        raise SourceError(f"{spec}: fourcc={fourcc!r} must be four characters, e.g. MJPG")
    api_name = str(options.get("api", "v4l2" if live else "ffmpeg")).lower()
    if api_name not in APIS:
        raise SourceError(f"{spec}: api={api_name!r} is not one of {', '.join(APIS)}")
    fps = _number(options.get("fps", 0), "fps", spec)
    frames = _number(options.get("frames", 0), "frames", spec, integer=True)
    retry_s = _number(options.get("retry_s", 0), "retry_s", spec)
    calib = options.get("calib")
    if not calib:
        raise SourceError(
            f"{spec}: needs its calibration, calib=PATH (a file from `stereogrid calibrate ... "
            "--out rig.yaml`, or a folder format rig.yaml): a "
            f"{'camera' if live else 'video'} stream carries none"
        )
    rig = calibration_reader(str(calib))
    return CaptureSource(
        spec,
        paths,
        rig,
        live=live,
        layout=layout,
        api=APIS[api_name],
        fps=fps,
        frames=frames,
        fourcc=fourcc,
        retry_s=retry_s,
    )


# ----------------------------------------------------------------------- writing videos


def write_video(
    path: str | Path, pairs, *, fps: float = 10.0, layout: str = "sbs", fourcc: str = "MJPG"
) -> list[Path]:
    """Grey stereo pairs as a video that ``video:`` reads: one side-by-side file (layout sbs) or
    two, PATH's stem with _left and _right (layout pair). FFV1 is lossless, MJPG what UVC
    cameras send. Returns the file(s)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r} is not one of {', '.join(LAYOUTS)}")
    files = (
        [path]
        if layout == "sbs"
        else [path.with_name(f"{path.stem}_{side}{path.suffix}") for side in ("left", "right")]
    )
    writers = []
    try:
        for pair in pairs:
            images = [np.hstack([pair.left, pair.right])] if layout == "sbs" else [
                pair.left, pair.right
            ]  # fmt: skip
            if not writers:
                for f, img in zip(files, images, strict=True):
                    h, w = img.shape[:2]
                    wr = cv2.VideoWriter(str(f), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
                    if not wr.isOpened():
                        raise ValueError(f"{f}: OpenCV cannot write {fourcc} video here")
                    writers.append(wr)
            for wr, img in zip(writers, images, strict=True):
                wr.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img)
    finally:
        for wr in writers:
            wr.release()
    if not writers:
        raise ValueError("no pairs to write")
    return files


def resized_pair(pair: StereoPair, width: int, height: int) -> StereoPair:
    """A pair's two images resized (area averaging) to width × height."""
    size = (int(width), int(height))
    return StereoPair(
        pair.index,
        pair.stamp_ns,
        cv2.resize(pair.left, size, interpolation=cv2.INTER_AREA),
        cv2.resize(pair.right, size, interpolation=cv2.INTER_AREA),
        name=pair.name,
    )


def resized_rig(rig, width: int, height: int):
    """A rectified rig for its images resized to width × height (x and y scaled apart; pixel
    centres at integer coordinates)."""
    from stereogrid.camera.datasets import _rectified_rig

    if not rig.rectified:
        raise ValueError("only a rectified rig resizes this way")
    sx, sy = width / rig.width, height / rig.height
    return _rectified_rig(
        width, height, rig.fx * sx, rig.fy * sy, (rig.cx + 0.5) * sx - 0.5,
        (rig.cy + 0.5) * sy - 0.5, rig.baseline_m, rig.rig_id, f"resized_{width}x{height}",
        T_rig_left=rig.T_rig_left,
    )  # fmt: skip
