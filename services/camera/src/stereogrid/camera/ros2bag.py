"""ROS 2 bags as a camera source (MCAP or sqlite3 storage, read with `rosbags`).

    ros2bag:PATH?left=/stereo/left/image_rect&right=/stereo/right/image_rect[&odom=/odom]

Options (query or keyword):

- ``left``, ``right`` (required): the image topics, ``sensor_msgs/msg/Image`` (mono8, rgb8,
  bgr8, rgba8, bgra8, mono16) or ``sensor_msgs/msg/CompressedImage`` (whatever OpenCV decodes).
- ``left_info``, ``right_info``: the ``sensor_msgs/msg/CameraInfo`` topics; by default the one
  beside each image topic (image_transport's convention: ``/ns/image_raw`` and
  ``/ns/image_raw/compressed`` have theirs on ``/ns/camera_info``).
- ``rectified``: ``auto`` (default), ``true`` or ``false``. Rectified images are described by
  the P matrices (a rectified rig); raw ones by K, D and the distortion model (plumb_bob,
  rational_polynomial, equidistant) with the R and P matrices as their rectification (a raw
  rig that the stereo service remaps). ``auto`` reads an image topic whose name starts with
  ``image_rect`` as rectified, any other as raw.
- ``sync_ms`` (default 0.5): how far apart (header stamps) a left and a right image may be and
  still make a pair; drivers stamp a synced pair a fraction of a millisecond apart.
- ``odom``: where the odometry is: a ``nav_msgs/msg/Odometry`` topic (its header frame → its
  child frame) or a ``tf2_msgs/msg/TFMessage`` topic such as ``/tf`` (odom → base_link). It is
  composed with the camera's mount from ``/tf_static`` (base_link → the left optical frame,
  however many links) and interpolated to each pair's stamp. Without it the pairs carry no pose.
- ``world``: the odometry's fixed frame (default: the Odometry messages' frame_id, or ``odom``
  for a TF topic).

Frames: ROS's body and odometry frames (REP 103/105: x forward, y left, z up) are already ours
(world z up); the optical frame (x right, y down, z forward) is our camera frame. As for the
other datasets without a body frame in the rig, the pair's rig frame is the rectified-left camera
with its axes renamed (T_rig_left = R_RIG_CAM), so ``T_world_rig @ T_rig_left`` is the camera's
pose in the odometry's world. A bag's poses are odometry: ``T_world_rig_truth`` is None.

Pairs whose stamp lies outside the odometry's span are left out (``source.skipped`` says which);
every other problem is a SourceError that names the topic, frame or encoding.
"""

from __future__ import annotations

import bisect
import math
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from stereogrid import geometry
from stereogrid.camera.datasets import C_INV, FileSource, _rectified_rig
from stereogrid.camera.rig import SourceError, StereoPair, to_grey
from stereogrid.geometry import CameraModel, StereoRig

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
TF_STATIC = "/tf_static"

OPTIONS = ("left", "right", "left_info", "right_info", "rectified", "sync_ms", "odom", "world")
DEFAULT_SYNC_MS = 0.5

# encoding -> (channels, bytes per channel)
ENCODINGS = {
    "mono8": (1, 1),
    "8uc1": (1, 1),
    "rgb8": (3, 1),
    "bgr8": (3, 1),
    "rgba8": (4, 1),
    "bgra8": (4, 1),
    "mono16": (1, 2),
    "16uc1": (1, 2),
}
# image_transport's transports: the last topic name component they add to the image topic
TRANSPORTS = ("compressed", "theora", "zstd", "ffmpeg", "compressedDepth")
# ROS distortion models -> ours
DISTORTION = {"plumb_bob": "radtan", "rational_polynomial": "radtan", "equidistant": "equidistant"}


# ----------------------------------------------------------------------- calibration


def info_topic(image_topic: str) -> str:
    """The camera_info topic beside an image topic (image_transport's convention)."""
    parts = image_topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in TRANSPORTS:
        parts = parts[:-1]
    return "/".join([*parts[:-1], "camera_info"]) or "/camera_info"


def _image_name(image_topic: str) -> str:
    parts = image_topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in TRANSPORTS:
        parts = parts[:-1]
    return parts[-1]


def _matrix(values, shape, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    n = shape[0] * shape[1]
    if a.size != n or not np.isfinite(a).all():
        raise SourceError(f"{what}: expected {n} finite numbers, got {a.size}")
    return a.reshape(shape)


def camera_info_model(info, where: str = "camera_info") -> CameraModel:
    """The raw lens of a sensor_msgs/CameraInfo: K, D and its distortion model as our
    CameraModel (plumb_bob and rational_polynomial are radtan, equidistant is Kannala-Brandt)."""
    _check_binning(info, where)
    K = _matrix(info.k, (3, 3), f"{where}: K")
    if not K[0, 0] > 0 or not K[1, 1] > 0:
        raise SourceError(
            f"{where}: K has no focal length (fx={K[0, 0]}, fy={K[1, 1]}); "
            "the camera is not calibrated"
        )
    d = np.asarray(info.d, dtype=np.float64).reshape(-1)
    name = str(info.distortion_model or "").strip().lower()
    extra = {}
    if not d.size or not np.any(d):
        model, params = "pinhole", ()
    elif name in DISTORTION:
        model = DISTORTION[name]
        params = tuple(d)
        if model == "equidistant":
            params = tuple(d[:4]) if d.size >= 4 and not np.any(d[4:]) else tuple(d)
            extra = {"max_angle_rad": math.radians(100)}
        elif d.size > 5 and name == "plumb_bob" and not np.any(d[5:]):
            params = tuple(d[:5])
    else:
        known = ", ".join(DISTORTION)
        raise SourceError(
            f"{where}: distortion model {info.distortion_model!r} is not read (reads {known})"
        )
    try:
        return CameraModel(
            int(info.width),
            int(info.height),
            K[0, 0],
            K[1, 1],
            K[0, 2],
            K[1, 2],
            model,
            params,
            skew=K[0, 1],
            **extra,
        )
    except ValueError as exc:
        raise SourceError(f"{where}: {name or 'pinhole'} camera: {exc}") from None


def _check_binning(info, where: str) -> None:
    bx, by = int(info.binning_x), int(info.binning_y)
    if bx > 1 or by > 1:
        raise SourceError(f"{where}: binning {bx}×{by} is not read (only full-resolution images)")
    roi = info.roi
    w, h = int(roi.width), int(roi.height)
    if (w or h) and (int(roi.x_offset), int(roi.y_offset), w, h) != (
        0,
        0,
        int(info.width),
        int(info.height),
    ):
        raise SourceError(
            f"{where}: a region of interest ({w}×{h} at {roi.x_offset}, "
            f"{roi.y_offset}) is not read (only full images)"
        )


def _rotation(info, where: str, *, zero_is_identity: bool) -> np.ndarray:
    R = _matrix(info.r, (3, 3), f"{where}: R")
    if not np.any(R):
        if zero_is_identity:
            return np.eye(3)
        raise SourceError(f"{where}: R is all zeros; a raw stereo pair needs its rectification")
    if not geometry.is_rigid(geometry.transform(R), 1e-4):
        raise SourceError(f"{where}: R is not a rotation")
    return geometry.orthonormalize(R)


def camera_info_rig(
    left, right, *, rectified: bool, rig_id: str = "ros2bag", where=("left", "right")
) -> tuple[StereoRig, np.ndarray]:
    """(rig, R_rect_left) from two sensor_msgs/CameraInfo: rectified images by their P matrices,
    raw ones by their lenses and R/P rectification (a raw rig). R_rect_left turns the left
    camera's optical frame into the rectified-left frame (p_rect = R p_optical)."""
    wl, wr = where
    if (int(left.width), int(left.height)) != (int(right.width), int(right.height)):
        raise SourceError(
            f"{wr} is {right.width}×{right.height}, {wl} is {left.width}×"
            f"{left.height}; a stereo pair's cameras must match"
        )
    Pl = _matrix(left.p, (3, 4), f"{wl}: P")
    Pr = _matrix(right.p, (3, 4), f"{wr}: P")
    for P, w in ((Pl, wl), (Pr, wr)):
        if not P[0, 0] > 0 or not P[1, 1] > 0:
            raise SourceError(f"{w}: P has no focal length; the camera is not calibrated")
    baseline = -(Pr[0, 3] - Pl[0, 3]) / Pr[0, 0]
    if not baseline > 0:
        raise SourceError(
            f"{wr}: P puts the right camera {baseline:.4f} m along the left one's x; expected "
            "> 0 (are left and right swapped, or is it not a stereo calibration?)"
        )
    if not np.allclose(Pr[:2, :3], Pl[:2, :3], rtol=1e-6, atol=1e-6):
        raise SourceError(
            f"{wl} and {wr}: the P matrices differ in more than the baseline "
            "(focal length or principal point); not a rectified pair"
        )
    w, h = int(left.width), int(left.height)
    fx, fy, cx, cy = Pl[0, 0], Pl[1, 1], Pl[0, 2], Pl[1, 2]
    if rectified:
        _check_binning(left, wl)
        _check_binning(right, wr)
        R1 = _rotation(left, wl, zero_is_identity=True)
        rig = _rectified_rig(w, h, fx, fy, cx, cy, baseline, rig_id, "camera_info")
        return rig, R1
    ml, mr = camera_info_model(left, wl), camera_info_model(right, wr)
    R1 = _rotation(left, wl, zero_is_identity=False)
    R2 = _rotation(right, wr, zero_is_identity=False)
    rect = CameraModel(w, h, fx, fy, cx, cy)
    rig = geometry.rig_from_rectification(
        ml, mr, R1, R2, rect, baseline, rig_id=rig_id, method="camera_info"
    )
    return rig, R1


# ----------------------------------------------------------------------- images


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """uint8 H×W grey from a sensor_msgs Image or CompressedImage."""
    if msgtype == COMPRESSED:
        fmt = str(msg.format)
        if "compresseddepth" in fmt.lower().replace(" ", ""):
            raise SourceError(f"{where}: a compressedDepth image ({fmt!r}) is not read")
        data = np.asarray(msg.data, dtype=np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if img is None:
            raise SourceError(
                f"{where}: compressed image ({fmt!r}, {data.size} bytes) does not decode"
            )
        if img.ndim == 3 and img.shape[2] >= 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        return to_grey(img, where)
    enc = str(msg.encoding).strip().lower()
    if enc not in ENCODINGS:
        raise SourceError(
            f"{where}: encoding {msg.encoding!r} is not read (reads "
            f"{', '.join(e for e in ENCODINGS if not e[0].isdigit())})"
        )
    ch, nb = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if w <= 0 or h <= 0 or step < w * ch * nb or data.size < step * h:
        raise SourceError(
            f"{where}: {data.size} bytes, step {step}, do not hold a {w}×{h} {enc} image"
        )
    rows = data[: step * h].reshape(h, step)[:, : w * ch * nb]
    if nb == 2:
        img = rows.copy().view(">u2" if msg.is_bigendian else "<u2").astype(np.uint16)
    else:
        img = rows
    img = img.reshape(h, w, ch) if ch > 1 else img.reshape(h, w)
    if enc in ("bgr8", "bgra8"):
        img = img[..., [2, 1, 0]]
    elif enc == "rgba8":
        img = img[..., :3]
    return to_grey(img, where)


def _cdr_stamp(raw: bytes) -> int:
    """The header stamp (ns) of a CDR-serialised message that starts with a std_msgs/Header
    (read without decoding the rest: an image is megabytes)."""
    order = "little" if raw[1] == 1 else "big"
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nsec = int.from_bytes(raw[8:12], order, signed=False)
    return sec * 1_000_000_000 + nsec


def _stamp(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


# ----------------------------------------------------------------------- transforms


def _frame(name: str) -> str:
    return str(name).strip().lstrip("/")


def _T(translation, rotation) -> np.ndarray:
    q = (rotation.w, rotation.x, rotation.y, rotation.z)
    if not all(math.isfinite(v) for v in q) or not any(q):
        raise ValueError("the rotation quaternion is zero or not finite")
    t = (translation.x, translation.y, translation.z)
    return geometry.transform(geometry.quaternion_to_rotation(q), t)


@dataclass
class _Edge:
    parent: str
    stamps: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    source: str = ""

    def at(self, t: int) -> np.ndarray | None:
        """The transform at t, interpolated (translation linearly, rotation along the geodesic);
        None outside the recorded span."""
        if not self.stamps:
            return None
        if t < self.stamps[0] or t > self.stamps[-1]:
            return None
        k = bisect.bisect_right(self.stamps, t) - 1
        if self.stamps[k] == t or k + 1 >= len(self.stamps):
            return self.poses[k]
        t0, t1 = self.stamps[k], self.stamps[k + 1]
        a = (t - t0) / (t1 - t0)
        A, B = self.poses[k], self.poses[k + 1]
        R = A[:3, :3] @ geometry.rotation_from_vector(
            a * geometry.rotation_vector(A[:3, :3].T @ B[:3, :3])
        )
        return geometry.transform(R, (1 - a) * A[:3, 3] + a * B[:3, 3])


class Frames:
    """A small tf buffer: static links (one transform each) and timed links, looked up along the
    tree by composing parent ← child transforms."""

    def __init__(self):
        self.static: dict[str, tuple[str, np.ndarray, str]] = {}  # child -> (parent, T, topic)
        self.timed: dict[str, _Edge] = {}

    def add(self, parent: str, child: str, T: np.ndarray, stamp: int | None, topic: str):
        parent, child = _frame(parent), _frame(child)
        if stamp is None:
            self.static[child] = (parent, T, topic)
            return
        edge = self.timed.setdefault(child, _Edge(parent, source=topic))
        if edge.parent != parent:
            raise SourceError(
                f"{topic}: frame {child!r} has two parents, {edge.parent!r} and "
                f"{parent!r}; a tf tree gives each frame one"
            )
        edge.stamps.append(stamp)
        edge.poses.append(T)

    def finish(self) -> None:
        for edge in self.timed.values():
            order = np.argsort(edge.stamps, kind="stable")
            edge.stamps = [edge.stamps[k] for k in order]
            edge.poses = [edge.poses[k] for k in order]

    def frames(self) -> list[str]:
        names = set(self.static) | set(self.timed)
        names |= {p for p, _, _ in self.static.values()} | {e.parent for e in self.timed.values()}
        return sorted(names)

    def _chain(self, frame: str) -> list[str]:
        out = [frame]
        while out[-1] in self.static or out[-1] in self.timed:
            parent = (self.static.get(out[-1]) or (self.timed[out[-1]].parent,))[0]
            if parent in out:
                raise SourceError(f"the tf tree has a loop through {parent!r}")
            out.append(parent)
        return out

    def span(self, target: str, source: str) -> tuple[int, int] | None:
        """The stamps over which every timed link between the two frames is recorded."""
        lo, hi = None, None
        for f in set(self._chain(source)) ^ set(self._chain(target)):
            if f in self.timed and f not in self.static:
                e = self.timed[f]
                lo = e.stamps[0] if lo is None else max(lo, e.stamps[0])
                hi = e.stamps[-1] if hi is None else min(hi, e.stamps[-1])
        return None if lo is None else (lo, hi)

    def joined(self, target: str, source: str) -> str | None:
        """None when a chain joins the two frames, else a sentence saying where it breaks."""
        a, b = self._chain(source), self._chain(target)
        if set(a) & set(b):
            return None
        return (
            f"no transform joins {source!r} to {target!r}: {source!r} goes up to "
            f"{' → '.join(reversed(a))!r} and {target!r} to {' → '.join(reversed(b))!r}; "
            f"the frames the bag has: {', '.join(self.frames()) or 'none'}"
        )

    def lookup(self, target: str, source: str, t: int) -> np.ndarray | None:
        """T_target_source at t, or None when a timed link has no data at t."""
        up_source, up_target = self._chain(source), self._chain(target)
        common = next(f for f in up_source if f in up_target)

        def to_common(chain):
            T = np.eye(4)
            for child in chain[: chain.index(common)]:
                if child in self.static:
                    step = self.static[child][1]
                else:
                    step = self.timed[child].at(t)
                    if step is None:
                        return None
                T = step @ T
            return T

        Ts, Tt = to_common(up_source), to_common(up_target)
        if Ts is None or Tt is None:
            return None
        return geometry.invert(Tt) @ Ts


# ----------------------------------------------------------------------- the source


def _topics_text(topics: dict) -> str:
    rows = [f"{name} ({info.msgtype}, {info.msgcount})" for name, info in sorted(topics.items())]
    return "; ".join(rows) if rows else "none"


def _open_reader(root: Path):
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2 import ReaderError
    from rosbags.typesys import Stores, get_typestore

    if not root.exists():
        raise SourceError(f"{root}: ROS 2 bag is missing")
    if root.suffix == ".bag":
        raise SourceError(f"{root}: a ROS 1 bag; ros2bag: reads ROS 2 bags (MCAP or sqlite3)")
    try:
        reader = AnyReader([root], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, ReaderError, FileNotFoundError, OSError, ValueError) as exc:
        raise SourceError(f"{root}: not a readable ROS 2 bag ({exc})") from None
    return reader


def _flag(value, name: str):
    if isinstance(value, bool) or value is None:
        return value
    text = str(value).strip().lower()
    if text == "auto":
        return None
    if text in ("true", "1", "yes"):
        return True
    if text in ("false", "0", "no"):
        return False
    raise SourceError(f"ros2bag option {name}={value!r}: expected auto, true or false")


def match_stamps(left: list[int], right: list[int], tol_ns: int) -> list[tuple[int, int]]:
    """(left index, right index) of the images that pair: each the other's nearest, at most
    tol_ns apart. Both lists sorted."""
    out = []
    if not left or not right:
        return out

    def nearest(xs, t):
        k = bisect.bisect_left(xs, t)
        cands = [j for j in (k - 1, k) if 0 <= j < len(xs)]
        return min(cands, key=lambda j: abs(xs[j] - t))

    for i, t in enumerate(left):
        j = nearest(right, t)
        if abs(right[j] - t) <= tol_ns and nearest(left, right[j]) == i:
            out.append((i, j))
    return out


def ros2bag(
    path: str | Path,
    *,
    left: str | None = None,
    right: str | None = None,
    left_info: str | None = None,
    right_info: str | None = None,
    rectified="auto",
    sync_ms: float = DEFAULT_SYNC_MS,
    odom: str | None = None,
    world: str | None = None,
) -> FileSource:
    """Stereo pairs from a ROS 2 bag (see the module's doc for the options)."""
    root = Path(path)
    name = f"ros2bag:{root}"
    if not left or not right:
        raise SourceError(
            f"{name}: needs the two image topics, ros2bag:PATH?left=/topic&right=/topic"
        )
    try:
        sync_ms = float(sync_ms)
    except (TypeError, ValueError):
        raise SourceError(f"{name}: sync_ms={sync_ms!r} is not a number of milliseconds") from None
    if not (math.isfinite(sync_ms) and sync_ms >= 0):
        raise SourceError(f"{name}: sync_ms={sync_ms} must be a finite number ≥ 0")
    rect_flag = _flag(rectified, "rectified")
    reader = _open_reader(root)
    try:
        source = _build(
            reader,
            root,
            name,
            str(left),
            str(right),
            left_info,
            right_info,
            rect_flag,
            sync_ms,
            odom,
            world,
        )
    except BaseException:
        reader.close()
        raise
    weakref.finalize(source, reader.close)
    return source


def _build(
    reader, root, name, left, right, left_info, right_info, rect_flag, sync_ms, odom, world
) -> FileSource:
    topics = reader.topics

    def topic(t: str, role: str, types: tuple[str, ...]):
        if t not in topics:
            raise SourceError(
                f"{root}: no topic {t!r} ({role}); the bag has: {_topics_text(topics)}"
            )
        info = topics[t]
        if info.msgtype not in types:
            raise SourceError(
                f"{root}: topic {t!r} ({role}) carries {info.msgtype}, expected "
                f"{' or '.join(types)}"
            )
        if not info.msgcount:
            raise SourceError(f"{root}: topic {t!r} ({role}) holds no messages")
        return info

    img_l = topic(left, "left images", (IMAGE, COMPRESSED))
    img_r = topic(right, "right images", (IMAGE, COMPRESSED))

    def camera_info(image_topic: str, given: str | None, side: str):
        t = str(given) if given else info_topic(image_topic)
        if t not in topics:
            raise SourceError(
                f"{root}: no camera_info for the {side} images {image_topic!r}: expected "
                f"{CAMERA_INFO} on {t!r} (image_transport's convention), or name it with "
                f"{side}_info=/topic; the bag has: {_topics_text(topics)}"
            )
        info = topic(t, f"{side} camera_info", (CAMERA_INFO,))
        for conn, _, raw in reader.messages(connections=info.connections):
            return reader.deserialize(raw, conn.msgtype), t
        raise SourceError(f"{root}: topic {t!r} holds no messages")  # pragma: no cover

    info_l, info_l_topic = camera_info(left, left_info, "left")
    info_r, info_r_topic = camera_info(right, right_info, "right")
    if rect_flag is None:
        rect_flag = _image_name(left).startswith("image_rect")
    rig, R_rect = camera_info_rig(
        info_l,
        info_r,
        rectified=rect_flag,
        where=(f"{root}: {info_l_topic}", f"{root}: {info_r_topic}"),
    )

    # the images' header stamps and the bag times to fetch them by
    def scan(info) -> tuple[list[int], list[int]]:
        rows = sorted(
            {
                _cdr_stamp(raw): t for _, t, raw in reader.messages(connections=info.connections)
            }.items()
        )
        return [s for s, _ in rows], [t for _, t in rows]

    stamps_l, bag_l = scan(img_l)
    stamps_r, bag_r = scan(img_r)
    tol = round(sync_ms * 1e6)
    pairs = match_stamps(stamps_l, stamps_r, tol)
    if not pairs:
        gaps = [
            abs(stamps_r[min(range(len(stamps_r)), key=lambda j: abs(stamps_r[j] - s))] - s)
            for s in stamps_l
        ]
        med = float(np.median(gaps)) / 1e6
        raise SourceError(
            f"{root}: no image on {left!r} has one on {right!r} within sync_ms={sync_ms} ms of "
            f"its stamp ({len(stamps_l)} left, {len(stamps_r)} right images; the nearest are "
            f"{med:.3f} ms apart, the median): the two cameras are not synchronised, or "
            f"give a wider sync_ms= (above {med:.3f})"
        )

    cam_frame = _frame(info_l.header.frame_id)
    poses = None
    skipped: list[str] = []
    if odom:
        frames, world = _frames(reader, topics, root, str(odom), world, topic)
        if not cam_frame:
            raise SourceError(
                f"{root}: {info_l_topic} names no frame_id; the camera's mount cannot be looked up"
            )
        broken = frames.joined(world, cam_frame)
        if broken:
            raise SourceError(
                f"{root}: a missing transform: {broken} (the camera's mount, base_link → the "
                f"optical frame, belongs on {TF_STATIC}; odometry on {odom!r})"
            )
        T_opt_rect = geometry.transform(R_rect.T)
        poses, kept = [], []
        for i, j in pairs:
            T = frames.lookup(world, cam_frame, stamps_l[i])
            if T is None:
                span = frames.span(world, cam_frame)
                where = "" if span is None else f" (odometry from {span[0]} to {span[1]} ns)"
                skipped.append(f"pair at {stamps_l[i]} ns: outside the odometry{where}")
                continue
            poses.append(T @ T_opt_rect @ C_INV)
            kept.append((i, j))
        if not kept:
            raise SourceError(
                f"{root}: no pair's stamp lies within the odometry on {odom!r}; {skipped[0]}"
            )
        pairs = kept

    conns_l, conns_r = img_l.connections, img_r.connections

    def fetch(conns, bag_t: int, stamp: int, where: str) -> np.ndarray:
        for conn, _, raw in reader.messages(connections=conns, start=bag_t, stop=bag_t + 1):
            if _cdr_stamp(raw) == stamp:
                return decode_image(reader.deserialize(raw, conn.msgtype), conn.msgtype, where)
        raise SourceError(f"{where}: the image is gone from the bag")  # pragma: no cover

    def read(k: int, truth: bool) -> StereoPair:
        i, j = pairs[k]
        s = stamps_l[i]
        return StereoPair(
            k,
            s,
            fetch(conns_l, bag_l[i], s, f"{root}: {left} at {s} ns"),
            fetch(conns_r, bag_r[j], stamps_r[j], f"{root}: {right} at {stamps_r[j]} ns"),
            None if poses is None else poses[k].copy(),
            None,
            None,
            str(s),
        )

    source = FileSource(name, rig, len(pairs), read)
    source.topics = {
        "left": left,
        "right": right,
        "left_info": info_l_topic,
        "right_info": info_r_topic,
        "odom": odom,
    }
    source.camera_frame = cam_frame
    source.world_frame = world if odom else None
    source.skipped = skipped
    source.unpaired = (
        len(stamps_l) - len(pairs) - len(skipped),
        len(stamps_r) - len(pairs) - len(skipped),
    )
    return source


def _frames(reader, topics, root, odom: str, world, topic) -> tuple[Frames, str]:
    """The tf buffer from /tf_static and the odometry topic, and the odometry's world frame."""
    frames = Frames()
    odo = topic(odom, "odometry", (ODOMETRY, TF))
    wanted = [odo]
    if TF_STATIC in topics and odom != TF_STATIC:
        wanted.append(topic(TF_STATIC, "static transforms", (TF,)))
    odo_frame = None
    for info in wanted:
        static = info is not odo
        t_name = TF_STATIC if static else odom
        for conn, _, raw in reader.messages(connections=info.connections):
            msg = reader.deserialize(raw, conn.msgtype)
            try:
                if conn.msgtype == ODOMETRY:
                    odo_frame = odo_frame or _frame(msg.header.frame_id)
                    T = _T(msg.pose.pose.position, msg.pose.pose.orientation)
                    frames.add(
                        msg.header.frame_id, msg.child_frame_id, T, _stamp(msg.header), t_name
                    )
                    continue
                for tr in msg.transforms:
                    T = _T(tr.transform.translation, tr.transform.rotation)
                    frames.add(
                        tr.header.frame_id,
                        tr.child_frame_id,
                        T,
                        None if static else _stamp(tr.header),
                        t_name,
                    )
            except ValueError as exc:
                raise SourceError(f"{root}: a transform on {t_name!r}: {exc}") from None
    frames.finish()
    world = _frame(world) if world else (odo_frame or "odom")
    if world not in frames.frames():
        raise SourceError(
            f"{root}: a missing transform: the odometry's frame {world!r} is not on "
            f"{odom!r} (its frames: {', '.join(frames.frames()) or 'none'}); "
            "name it with world=FRAME"
        )
    return frames, world
