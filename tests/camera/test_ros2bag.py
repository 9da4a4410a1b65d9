"""ros2bag: sources: bags written here with rosbags and the real ROS 2 (Humble) message
definitions, from frames of ../shared/data/kitti_odom_a, read back equal to the kitti: source;
every bad bag gives its error."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from stereogrid import geometry
from stereogrid.camera import SourceError, open_source
from stereogrid.camera.rig import to_grey

TS = get_typestore(Stores.ROS2_HUMBLE)
T_ = TS.types
FRAMES = 6  # KITTI pairs in the round-trip bags
BASE = 1_700_000_000 * 10**9  # the bag's clock: a driver's wall-clock stamps
RIGHT_DT = 150_000  # the right image's stamp 0.15 ms after the left's, as a synced driver
LEFT, RIGHT = "/stereo/left/image_rect", "/stereo/right/image_rect"
CAM_LINK, LEFT_OPT = "stereo_link", "stereo_left_optical_frame"
# the mount: base_link → stereo_link (forward, left, up; yawed and pitched down), then the
# optical frame's REP 103 rotation (z forward, x right, y down)
T_BASE_LINK = geometry.transform(geometry.rot_z(0.1) @ geometry.rot_y(0.08), (1.4, 0.25, 1.6))
T_LINK_OPT = geometry.transform(geometry.R_RIG_CAM)
MOUNT = T_BASE_LINK @ T_LINK_OPT


@pytest.fixture(scope="module")
def kitti(data_dir):
    path = data_dir / "kitti_odom_a"
    if not path.is_dir():
        pytest.fail(f"the shared data set {path} is missing (see ../shared/data/README.md)")
    src = open_source(f"kitti:{path}")
    return src, [src[i] for i in range(FRAMES)]


# ----------------------------------------------------------------------- writing bags


def _time(ns: int):
    return T_["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int, frame: str):
    return T_["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def _image(img: np.ndarray, ns: int, frame: str, encoding: str):
    Image = T_["sensor_msgs/msg/Image"]
    if encoding == "mono8":
        data = img
    elif encoding == "mono16":
        data = (img.astype(np.uint16) * 257).astype("<u2").view(np.uint8)
    elif encoding in ("rgb8", "bgr8"):
        data = img if img.ndim == 3 else np.dstack([img] * 3)
        if encoding == "bgr8":
            data = data[..., ::-1]
    else:  # an encoding the source does not read: bytes of the right size all the same
        data = np.dstack([img, img])
    data = np.ascontiguousarray(data)
    h, w = img.shape[:2]
    step = data.nbytes // h
    return Image(
        header=_header(ns, frame),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=data.reshape(-1).view(np.uint8),
    )


def _compressed(img: np.ndarray, ns: int, frame: str):
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return T_["sensor_msgs/msg/CompressedImage"](
        header=_header(ns, frame), format="mono8; png", data=buf.reshape(-1)
    )


def _info(
    rig, ns: int, frame: str, *, right: bool, model="plumb_bob", d=None, R=None, w=None, h=None
):
    K = np.array([[rig.fx, 0, rig.cx], [0, rig.fy, rig.cy], [0, 0, 1.0]])
    P = np.zeros((3, 4))
    P[:, :3] = K
    if right:
        P[0, 3] = -rig.fx * rig.baseline_m
    return T_["sensor_msgs/msg/CameraInfo"](
        header=_header(ns, frame),
        height=h or rig.height,
        width=w or rig.width,
        distortion_model=model,
        d=np.zeros(5) if d is None else np.asarray(d, dtype=np.float64),
        k=K.reshape(-1),
        r=(np.eye(3) if R is None else R).reshape(-1),
        p=P.reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=T_["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )


def _pose_parts(T):
    q = geometry.rotation_to_quaternion(T[:3, :3])  # w, x, y, z
    t = T[:3, 3]
    return (
        T_["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
        (float(t[0]), float(t[1]), float(t[2])),
    )


def _tf(parent: str, child: str, T, ns: int):
    rot, t = _pose_parts(T)
    tr = T_["geometry_msgs/msg/Transform"](
        translation=T_["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]), rotation=rot
    )
    return T_["geometry_msgs/msg/TransformStamped"](
        header=_header(ns, parent), child_frame_id=child, transform=tr
    )


def _put_mount(bag) -> None:
    """The camera's mount on /tf_static: base_link -> the camera link -> the left optical frame."""
    transforms = [
        _tf("base_link", CAM_LINK, T_BASE_LINK, BASE),
        _tf(CAM_LINK, LEFT_OPT, T_LINK_OPT, BASE),
    ]
    bag.put("/tf_static", BASE, T_["tf2_msgs/msg/TFMessage"](transforms=transforms))


def _odometry(T, ns: int):
    rot, t = _pose_parts(T)
    pose = T_["geometry_msgs/msg/Pose"](
        position=T_["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]), orientation=rot
    )
    v0 = T_["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T_["nav_msgs/msg/Odometry"](
        header=_header(ns, "odom"),
        child_frame_id="base_link",
        pose=T_["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T_["geometry_msgs/msg/TwistWithCovariance"](
            twist=T_["geometry_msgs/msg/Twist"](linear=v0, angular=v0), covariance=np.zeros(36)
        ),
    )


class Bag:
    """A rosbag2 Writer that takes (topic, stamp, message) and makes each topic's connection."""

    def __init__(self, path: Path, storage: str):
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.w = Writer(path, version=9, storage_plugin=plugin)
        self.conns = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def put(self, topic: str, ns: int, msg) -> None:
        kind = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, kind, typestore=TS)
        self.w.write(self.conns[topic], ns + 2_000_000, TS.serialize_cdr(msg, kind))


def write_bag(
    path: Path,
    rig,
    pairs,
    *,
    storage="mcap",
    odom="odom",
    left=LEFT,
    right=RIGHT,
    encodings=("mono8", "mono8"),
    infos=True,
    right_dt=RIGHT_DT,
    mount=True,
    crop=None,
    info_kw=None,
) -> Path:
    """A bag of the pairs as a ROS 2 stereo driver and robot record them: images, camera_info
    beside each, the mount on /tf_static and odometry (an Odometry topic or /tf) at the left
    images' stamps, with T_odom_base = the KITTI camera pose × the mount's inverse."""
    info_kw = info_kw or {}
    with Bag(path, storage) as bag:
        if mount:
            _put_mount(bag)
        for pair in pairs:
            ns = BASE + pair.stamp_ns
            imgs = [pair.left, pair.right]
            if crop is not None:
                imgs = [im[: crop[1], : crop[0]] for im in imgs]
            for topic, img, enc, t, frame in (
                (left, imgs[0], encodings[0], ns, LEFT_OPT),
                (right, imgs[1], encodings[1], ns + right_dt, "stereo_right_optical_frame"),
            ):
                msg = _compressed(img, t, frame) if enc == "png" else _image(img, t, frame, enc)
                bag.put(topic, t, msg)
            if infos:
                w, h = crop if crop is not None else (None, None)
                bag.put(
                    "/stereo/left/camera_info",
                    ns,
                    _info(rig, ns, LEFT_OPT, right=False, w=w, h=h, **info_kw),
                )
                bag.put(
                    "/stereo/right/camera_info",
                    ns + right_dt,
                    _info(
                        rig,
                        ns + right_dt,
                        "stereo_right_optical_frame",
                        right=True,
                        w=w,
                        h=h,
                        **info_kw,
                    ),
                )
            T_odom_base = pair.T_world_rig @ rig.T_rig_left @ geometry.invert(MOUNT)
            if odom == "odom":
                bag.put("/odom", ns, _odometry(T_odom_base, ns))
            elif odom == "tf":
                bag.put(
                    "/tf",
                    ns,
                    T_["tf2_msgs/msg/TFMessage"](
                        transforms=[_tf("odom", "base_link", T_odom_base, ns)]
                    ),
                )
    return path


def _spec(path: Path, left=LEFT, right=RIGHT, **opts) -> str:
    q = "&".join([f"left={left}", f"right={right}", *(f"{k}={v}" for k, v in opts.items())])
    return f"ros2bag:{path}?{q}"


def _pose_error(A, B) -> tuple[float, float]:
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    return dt, geometry.rotation_angle(A[:3, :3].T @ B[:3, :3])


# ----------------------------------------------------------------------- round trips


@pytest.mark.parametrize(
    ("storage", "odom", "encodings"),
    [("mcap", "odom", ("mono8", "mono8")), ("sqlite3", "tf", ("rgb8", "png"))],
)
def test_bag_reads_back_the_kitti_pairs_rig_and_poses(tmp_path, kitti, storage, odom, encodings):
    src, pairs = kitti
    right = RIGHT + "/compressed" if encodings[1] == "png" else RIGHT
    bag = write_bag(
        tmp_path / "bag",
        src.rig,
        pairs,
        storage=storage,
        odom=odom,
        encodings=encodings,
        right=right,
    )
    # the storage written is the one asked for
    suffix = ".mcap" if storage == "mcap" else ".db3"
    assert [p.suffix for p in bag.iterdir() if p.name != "metadata.yaml"] == [suffix]
    odom_topic = "/odom" if odom == "odom" else "/tf"
    got = open_source(_spec(bag, right=right, odom=odom_topic))
    rig = got.rig
    assert len(got) == FRAMES and rig.rectified
    assert (rig.width, rig.height) == (src.rig.width, src.rig.height)
    assert rig.fx == pytest.approx(src.rig.fx, abs=1e-9)
    assert rig.fy == pytest.approx(src.rig.fy, abs=1e-9)
    assert (rig.cx, rig.cy) == pytest.approx((src.rig.cx, src.rig.cy), abs=1e-9)
    assert rig.baseline_m == pytest.approx(src.rig.baseline_m, abs=1e-9)
    np.testing.assert_allclose(rig.T_rig_left, src.rig.T_rig_left, atol=1e-12)
    assert got.camera_frame == LEFT_OPT and got.world_frame == "odom"
    assert got.skipped == [] and got.unpaired == (0, 0)
    for k, want in enumerate(pairs):
        pair = got[k]
        assert pair.stamp_ns == BASE + want.stamp_ns
        # lossless encodings: the very pixels
        np.testing.assert_array_equal(pair.left, want.left)
        np.testing.assert_array_equal(pair.right, want.right)
        # the camera's pose, through the odometry and the non-identity mount: KITTI's, to 1 µm
        # and 1 µrad (quaternions and float64 products)
        dt, dr = _pose_error(pair.T_world_rig, want.T_world_rig)
        assert dt < 1e-6 and dr < 1e-6, (k, dt, dr)
        assert pair.T_world_rig_truth is None  # a bag's poses are odometry
    # the mount is not the identity: the body's poses are far from the camera's
    assert np.linalg.norm(MOUNT[:3, 3]) > 1.0


def test_raw_camera_info_gives_a_raw_rig_with_its_lens_and_rectification(tmp_path, kitti):
    """Topics named image_raw are raw: plumb_bob D and the stereo R become the lens and the
    rectification of a raw rig, and the pose carries the rectifying rotation."""
    src, pairs = kitti
    R1 = geometry.rot_y(0.01) @ geometry.rot_x(-0.004)
    d = (-0.28, 0.07, 1e-4, -2e-4, 0.0)
    left, right = "/stereo/left/image_raw", "/stereo/right/image_raw"
    bag = write_bag(
        tmp_path / "raw", src.rig, pairs[:2], left=left, right=right, info_kw={"d": d, "R": R1}
    )
    got = open_source(_spec(bag, left=left, right=right, odom="/odom"))
    rig = got.rig
    assert not rig.rectified and not rig.images_rectified
    assert rig.left_model.model == "radtan" and rig.left_model.params == pytest.approx(d)
    assert rig.left_model.fx == pytest.approx(src.rig.fx)
    np.testing.assert_allclose(rig.R_rect_left, R1, atol=1e-12)
    assert rig.fx == pytest.approx(src.rig.fx) and rig.baseline_m == pytest.approx(
        src.rig.baseline_m
    )
    # rectified-left camera = optical frame turned by R1^T: camera pose × R1^T
    cam = pairs[1].T_world_rig @ src.rig.T_rig_left
    want = cam @ geometry.transform(R1.T)
    dt, dr = _pose_error(got[1].T_world_rig @ rig.T_rig_left, want)
    assert dt < 1e-6 and dr < 1e-6
    # the same bag read as rectified (rectified=true): the P matrices, no lens
    flat = open_source(_spec(bag, left=left, right=right, rectified="true"))
    assert flat.rig.rectified and flat.rig.left_model is None and flat[0].T_world_rig is None
    # an equidistant (Kannala-Brandt) fisheye calibration
    bag2 = write_bag(
        tmp_path / "fish",
        src.rig,
        pairs[:1],
        left=left,
        right=right,
        odom=None,
        info_kw={"model": "equidistant", "d": (0.01, -0.02, 0.003, -0.001), "R": R1},
    )
    fish = open_source(_spec(bag2, left=left, right=right))
    assert fish.rig.left_model.model == "equidistant"
    assert fish.rig.left_model.params == pytest.approx((0.01, -0.02, 0.003, -0.001))


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "rgb8", "bgr8", "png"])
def test_each_encoding_reads_to_the_same_grey(tmp_path, kitti, encoding):
    src, pairs = kitti
    rng = np.random.default_rng(3)
    colour = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    grey = pairs[0].left[:24, :40]
    img = colour if encoding in ("rgb8", "bgr8") else grey
    pair = type(pairs[0])(0, 0, img, grey)
    pair.T_world_rig = pairs[0].T_world_rig
    bag = write_bag(
        tmp_path / "enc", src.rig, [pair], encodings=(encoding, "mono8"), crop=(40, 24), odom=None
    )
    got = open_source(_spec(bag))[0]
    want = to_grey(colour) if encoding in ("rgb8", "bgr8") else grey
    np.testing.assert_array_equal(got.left, want)
    np.testing.assert_array_equal(got.right, grey)


def test_odometry_is_interpolated_to_the_pair_stamp(tmp_path, kitti):
    """Odometry at 0 and 100 ms, a pair at 25 ms: a quarter of the way, on the rotation's
    geodesic."""
    src, pairs = kitti
    bag2 = tmp_path / "interp"
    with Bag(bag2, "mcap") as b:
        _put_mount(b)
        A = np.eye(4)
        B = geometry.transform(geometry.rot_z(math.radians(40)), (2.0, -1.0, 0.2))
        b.put("/odom", BASE, _odometry(A, BASE))
        b.put("/odom", BASE + 100_000_000, _odometry(B, BASE + 100_000_000))
        ns = BASE + 25_000_000
        img = pairs[0].left[:16, :32]
        b.put(LEFT, ns, _image(img, ns, LEFT_OPT, "mono8"))
        b.put(RIGHT, ns + RIGHT_DT, _image(img, ns + RIGHT_DT, "r", "mono8"))
        b.put("/stereo/left/camera_info", ns, _info(src.rig, ns, LEFT_OPT, right=False, w=32, h=16))
        b.put("/stereo/right/camera_info", ns, _info(src.rig, ns, "r", right=True, w=32, h=16))
        b.put(LEFT, BASE + 200_000_000, _image(img, BASE + 200_000_000, LEFT_OPT, "mono8"))
        b.put(RIGHT, BASE + 200_000_000, _image(img, BASE + 200_000_000, "r", "mono8"))
    got = open_source(_spec(bag2, odom="/odom"))
    want_body = geometry.transform(geometry.rot_z(math.radians(10)), (0.5, -0.25, 0.05))
    cam = got[0].T_world_rig @ got.rig.T_rig_left
    dt, dr = _pose_error(cam, want_body @ MOUNT)
    assert dt < 1e-9 and dr < 1e-9
    # the pair at 200 ms lies past the odometry: left out, and said so
    assert len(got) == 1 and len(got.skipped) == 1 and "outside the odometry" in got.skipped[0]


# ----------------------------------------------------------------------- bad bags


@pytest.fixture
def small(tmp_path, kitti):
    src, pairs = kitti

    def make(name="bad", **kw):
        kw.setdefault("crop", (48, 24))
        return write_bag(tmp_path / name, src.rig, pairs[:2], **kw)

    return make


def test_a_missing_topic_names_the_topics_the_bag_has(small):
    bag = small()
    with pytest.raises(SourceError) as e:
        open_source(_spec(bag, left="/camera/left/image_raw"))
    msg = str(e.value)
    assert "no topic '/camera/left/image_raw' (left images)" in msg
    assert f"{LEFT} (sensor_msgs/msg/Image, 2)" in msg and "/odom (nav_msgs/msg/Odometry" in msg
    with pytest.raises(SourceError, match=r"topic ./odom. .* carries nav_msgs/msg/Odometry"):
        open_source(_spec(bag, left="/odom"))


def test_no_camera_info_is_refused(small):
    bag = small(infos=False)
    with pytest.raises(SourceError) as e:
        open_source(_spec(bag))
    msg = str(e.value)
    assert f"no camera_info for the left images '{LEFT}'" in msg
    assert "'/stereo/left/camera_info'" in msg and "left_info=/topic" in msg


def test_unsynchronised_pairs_are_refused_and_sync_ms_widens(small):
    bag = small(right_dt=20_000_000)  # the right image 20 ms late
    with pytest.raises(SourceError) as e:
        open_source(_spec(bag))
    msg = str(e.value)
    assert "not synchronised" in msg and "20.000 ms apart" in msg and "sync_ms=0.5" in msg
    assert len(open_source(_spec(bag, sync_ms=25))) == 2
    # the default tolerance holds a fraction of a millisecond
    assert len(open_source(_spec(small("ok", right_dt=400_000)))) == 2


def test_an_encoding_it_does_not_read_is_named(small):
    bag = small(encodings=("yuv422", "mono8"))
    with pytest.raises(SourceError, match=r"encoding .yuv422. is not read .*mono8, rgb8, bgr8"):
        open_source(_spec(bag))


def test_a_missing_transform_is_named(small):
    bag = small(mount=False)
    with pytest.raises(SourceError) as e:
        open_source(_spec(bag, odom="/odom"))
    msg = str(e.value)
    assert "missing transform" in msg and f"'{LEFT_OPT}'" in msg and "base_link" in msg
    assert "/tf_static" in msg
    # without odometry the same bag opens, its pairs without poses
    assert open_source(_spec(bag))[0].T_world_rig is None
    # a world frame that the odometry does not have
    with pytest.raises(SourceError, match="the odometry's frame 'map' is not on '/odom'"):
        open_source(_spec(small("w"), odom="/odom", world="map"))


def test_bad_specs_and_calibrations_are_refused(small, tmp_path):
    bag = small()
    with pytest.raises(SourceError, match=r"ros2bag options \['lft'\] are unknown"):
        open_source(f"ros2bag:{bag}?lft={LEFT}&right={RIGHT}")
    with pytest.raises(SourceError, match="needs the two image topics"):
        open_source(f"ros2bag:{bag}?left={LEFT}")
    with pytest.raises(SourceError, match="ROS 2 bag is missing"):
        open_source(_spec(tmp_path / "nowhere"))
    odd = small(
        "odd",
        info_kw={"model": "pinhole_plus", "d": (0.1, 0, 0, 0, 0)},
        left="/a/image_raw",
        right="/b/image_raw",
    )
    with pytest.raises(SourceError, match="no camera_info"):
        open_source(_spec(odd, left="/a/image_raw", right="/b/image_raw"))
    with pytest.raises(SourceError, match="distortion model 'pinhole_plus' is not read"):
        open_source(
            _spec(
                odd,
                left="/a/image_raw",
                right="/b/image_raw",
                left_info="/stereo/left/camera_info",
                right_info="/stereo/right/camera_info",
            )
        )


def test_the_calibrate_service_imports_a_bags_camera_info(small, kitti):
    from stereogrid.calibrate.errors import CalibrationError
    from stereogrid.calibrate.imports import import_ros2bag

    src, _ = kitti
    cal = import_ros2bag(small(), LEFT, RIGHT)
    assert cal.method == "camera_info_import" and cal.rig.rectified
    assert cal.rig.fx == pytest.approx(src.rig.fx) and cal.rig.baseline_m == pytest.approx(
        src.rig.baseline_m
    )
    assert cal.details["left_info"] == "/stereo/left/camera_info"
    with pytest.raises(CalibrationError, match="no camera_info for the left images"):
        import_ros2bag(small("none", infos=False), LEFT, RIGHT)
