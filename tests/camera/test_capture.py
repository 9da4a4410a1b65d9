"""Live cameras and video files through OpenCV's VideoCapture (stereogrid.camera.capture): real
video files written with cv2.VideoWriter from KITTI frames (resized to 640 × 480 per camera, side
by side and as two files), their calibration from the calibrate service's file; drops counted;
a camera that vanishes reported and opened again (a file read through the camera path, removed
and put back); the camera node, `stereogrid camera`, `stereogrid map` and `bench camera` on it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from stereogrid.calibrate.calibration import Calibration, save
from stereogrid.camera import SourceError, open_source
from stereogrid.camera.capture import resized_pair, resized_rig, write_video
from stereogrid.camera.config import CameraConfig
from stereogrid.camera.node import CameraNode
from stereogrid.messages.frame import msg_to_stereo_frame
from stereogrid.runtime import bus, keys
from stereogrid.runtime.node import NodeConfig
from stereogrid.v1 import stereo_frame_pb2

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))
N = 10  # KITTI frames in the videos
W, H = 640, 480


@pytest.fixture(scope="module")
def videos(tmp_path_factory, data_dir):
    """The files every test reads: lossless (FFV1) side-by-side and two-file videos, an MJPG one,
    and the calibration the calibrate service writes, from the first N KITTI frames at 10 fps."""
    root = tmp_path_factory.mktemp("videos")
    kitti = open_source(f"kitti:{data_dir / 'kitti_odom_a'}")
    pairs = [resized_pair(kitti[i], W, H) for i in range(N)]
    rig = resized_rig(kitti.rig, W, H)
    save(Calibration(rig, "kitti_import"), root / "rig.yaml")
    files = {
        "sbs": write_video(root / "sbs.mkv", pairs, fourcc="FFV1")[0],
        "mjpg": write_video(root / "sbs.avi", pairs, fourcc="MJPG")[0],
    }
    files["left"], files["right"] = write_video(
        root / "cam.mkv", pairs, layout="pair", fourcc="FFV1"
    )
    files["short_right"] = write_video(root / "short.mkv", pairs[:7], layout="pair",
                                       fourcc="FFV1")[1]  # fmt: skip
    return root, pairs, rig, files


def _spec(kind, paths, root, **options):
    query = "&".join([f"calib={root / 'rig.yaml'}", *(f"{k}={v}" for k, v in options.items())])
    return f"{kind}:{','.join(str(p) for p in paths)}?{query}"


def test_a_side_by_side_video_reads_back_its_pairs_stamps_and_calibration(videos):
    root, pairs, rig, files = videos
    src = open_source(_spec("video", [files["sbs"]], root))
    assert src.stream and src.layout == "sbs" and not src.live and src.fps == 10.0
    assert (src.rig.width, src.rig.height) == (W, H) and src.rig.rectified
    assert src.rig.fx == pytest.approx(rig.fx) and src.rig.fy == pytest.approx(rig.fy)
    assert src.rig.baseline_m == pytest.approx(rig.baseline_m)
    assert src.rig.calibration_id == rig.calibration_id
    got = list(src)
    assert len(got) == N and src.ended
    for k, (g, want) in enumerate(zip(got, pairs, strict=True)):
        assert g.index == k and g.stamp_ns == k * 100_000_000  # the container's 10 fps
        assert g.left.dtype == np.uint8 and g.left.shape == (H, W)
        np.testing.assert_array_equal(g.left, want.left)  # FFV1 is lossless
        np.testing.assert_array_equal(g.right, want.right)
        assert g.T_world_rig is None
    assert src.stats.as_dict() == {"pairs": N, "unreadable": 0, "gap_frames": 0, "lost": 0,
                                   "reopens": 0, "dropped": 0}  # fmt: skip
    assert src.poll() is None  # ended: stays ended


def test_two_videos_read_as_a_pair_and_mjpg_within_its_compression(videos):
    root, pairs, _, files = videos
    two = list(open_source(_spec("video", [files["left"], files["right"]], root)))
    assert len(two) == N
    for g, want in zip(two, pairs, strict=True):
        np.testing.assert_array_equal(g.left, want.left)
        np.testing.assert_array_equal(g.right, want.right)
    mjpg = list(open_source(_spec("video", [files["mjpg"]], root)))
    assert len(mjpg) == N
    err = [np.abs(g.right.astype(int) - w.right).mean() for g, w in zip(mjpg, pairs, strict=True)]
    assert 0 < max(err) < 5.0  # lossy, and still the same images
    # frames= stops early
    assert len(list(open_source(_spec("video", [files["sbs"]], root, frames=4)))) == 4


def test_a_frame_that_does_not_decode_is_counted_and_the_stream_goes_on(videos, tmp_path):
    root, _, _, files = videos
    data = bytearray(files["mjpg"].read_bytes())
    soi = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    assert len(soi) >= N
    data[soi[4] : soi[4] + 2000] = bytes(2000)  # frame 4's JPEG header and first scans
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    src = open_source(_spec("video", [bad], root))
    got = list(src)
    assert [g.stamp_ns // 100_000_000 for g in got] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
    # one frame lost, counted once: unreadable, not again as a stamp gap
    assert src.stats.as_dict() == {"pairs": 9, "unreadable": 1, "gap_frames": 0, "lost": 0,
                                   "reopens": 0, "dropped": 1}  # fmt: skip
    # a truncated file: the frames its container lists but never came are drops
    (tmp_path / "cut.avi").write_bytes(files["mjpg"].read_bytes()[: soi[6] + 100])
    src = open_source(_spec("video", [tmp_path / "cut.avi"], root))
    n = len(list(src))
    assert 3 <= n < N and src.stats.unreadable == N - n and src.stats.dropped == N - n


def test_stamp_gaps_beyond_one_and_a_half_periods_are_drops(videos):
    root, _, _, files = videos
    # the 10 fps file read as a 30 fps camera's: each 100 ms step hides two frames
    src = open_source(_spec("video", [files["sbs"]], root, fps=30))
    assert len(list(src)) == N and src.stats.gap_frames == 2 * (N - 1) == src.stats.dropped
    # at 8 fps a 100 ms step is 0.8 periods: no gap
    src = open_source(_spec("video", [files["sbs"]], root, fps=8))
    assert len(list(src)) == N and src.stats.dropped == 0
    # a right file that ends first: the left frames without a partner are drops
    src = open_source(_spec("video", [files["left"], files["short_right"]], root))
    assert len(list(src)) == 7 and src.stats.unreadable == N - 7


def test_a_camera_that_vanishes_is_reported_reopened_and_goes_on(videos, tmp_path, caplog):
    """The camera path (clock stamps, reopen with backoff) over a file (OpenCV's any backend
    opens files and devices alike): its end is a camera that stops delivering; removing it makes
    the reopen fail until it is back."""
    root, pairs, _, files = videos
    cam = tmp_path / "cam.mkv"
    shutil.copy(files["sbs"], cam)
    t_open = time.time_ns()
    src = open_source(_spec("v4l2", [cam], root, api="any", frames=2 * N + 3))
    assert src.live and src.connected
    got = []
    while src.stats.lost == 0:
        pair = src.poll()
        if pair is not None:
            got.append(pair)
    # the frame read at open to check the size is not delivered (stale by the first read)
    assert len(got) == N - 1 and src.stats.unreadable == 5  # the 5 reads that found it gone
    np.testing.assert_array_equal(got[0].left, pairs[1].left)
    assert all(t_open <= p.stamp_ns <= time.time_ns() for p in got)  # the host clock
    assert "the camera is gone" in caplog.text
    cam.unlink()
    t_lost = time.monotonic()
    while time.monotonic() - t_lost < 1.0:
        assert src.poll() is None and not src.ended
        time.sleep(src.wait_s)
    assert not src.connected and src.stats.reopens >= 2  # tries after 0.1, 0.2, 0.4 s ...
    shutil.copy(files["sbs"], cam)
    deadline = time.monotonic() + 5
    while len(got) < 2 * N + 3 and time.monotonic() < deadline:
        pair = src.poll()
        if pair is not None:
            got.append(pair)
        else:
            time.sleep(src.wait_s)
    assert len(got) == 2 * N + 3 and src.stats.lost == 2 and "is back after" in caplog.text
    np.testing.assert_array_equal(got[N - 1].left, pairs[0].left)  # from the start again
    assert [p.index for p in got] == list(range(2 * N + 3))
    assert src.stats.gap_frames == 0  # the time away is not counted as dropped frames
    assert src.poll() is None and src.ended


def test_a_camera_gone_longer_than_retry_s_ends_the_stream_with_a_reason(videos, tmp_path):
    root, _, _, files = videos
    cam = tmp_path / "cam.mkv"
    shutil.copy(files["sbs"], cam)
    src = open_source(_spec("v4l2", [cam], root, api="any", retry_s=0.3))
    n = 0
    while src.stats.lost == 0:
        n += src.poll() is not None
    cam.unlink()
    deadline = time.monotonic() + 5
    while not src.ended and time.monotonic() < deadline:
        assert src.poll() is None
        time.sleep(src.wait_s)
    assert n == N - 1 and src.ended and "gone for" in src.error and "no such device" in src.error


def test_bad_specs_say_what_is_wrong(videos, tmp_path):
    root, _, _, files = videos
    sbs = files["sbs"]
    (tmp_path / "text.mkv").write_text("not a video")
    (tmp_path / "other.yaml").write_text("a: 1\n")
    small = resized_rig(open_source(_spec("video", [sbs], root)).rig, 320, 240)
    save(Calibration(small, "x"), tmp_path / "small.yaml")
    cases = [
        (f"video:{sbs}", "needs its calibration, calib=PATH"),
        (f"video:{sbs}?calib={tmp_path / 'none.yaml'}", "calibration file is missing"),
        (f"video:{sbs}?calib={tmp_path / 'other.yaml'}", "not a calibration file"),
        (f"video:{sbs}?calib={tmp_path / 'small.yaml'}",
         r"1280×480 side-by-side frames, two 640×480 images, but the calibration is for 320×240"),
        (_spec("video", [sbs], root, lyout="sbs"), r"video options \['lyout'\] are unknown"),
        (_spec("video", [sbs], root, layout="pair"), "layout=pair needs two streams"),
        (_spec("video", [sbs, sbs], root, layout="sbs"), "layout=sbs reads one"),
        (_spec("video", [sbs], root, layout="tb"), "layout='tb' is not one of sbs, pair"),
        (_spec("video", [sbs], root, fps=-1), "fps=-1 must be a number ≥ 0"),
        (_spec("video", [sbs], root, frames=1.5), "frames=1.5 must be a whole number"),
        (_spec("video", [sbs], root, fourcc="MJPG"), "fourcc= is for cameras"),
        (_spec("video", [sbs], root, api="qt"), "api='qt' is not one of"),
        (_spec("video", [tmp_path / "gone.mkv"], root), "gone.mkv: no such file"),
        (_spec("video", [tmp_path / "text.mkv"], root), "not a video it decodes"),
        (_spec("video", [files["left"], sbs], root), "the right images are 1280×480, the left 640×480"),
        (_spec("v4l2", ["/dev/video93"], root), r"/dev/video93: no such device \(is the camera"),
        (_spec("v4l2", [sbs], root, fourcc="MJPEG"), "fourcc='MJPEG' must be four characters"),
        ("video:?calib=x", "needs one or two paths"),
    ]  # fmt: skip
    for spec, message in cases:
        with pytest.raises(SourceError, match=message):
            open_source(spec)


def test_the_folder_formats_rig_yaml_is_a_calibration_too(videos, tmp_path):
    import yaml

    from stereogrid.camera.datasets import rig_to_dict

    _, _, rig, files = videos
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig_to_dict(rig)))
    src = open_source(f"video:{files['sbs']}?calib={tmp_path / 'rig.yaml'}")
    assert src.rig.fx == pytest.approx(rig.fx) and src.rig.cy == pytest.approx(rig.cy)


def _run_node(camera: CameraConfig, port: int):
    cfg = NodeConfig(robot="robot1", node_id="cam_video", bus=bus.loopback(port, listen=True),
                     status_period_s=0.2)  # fmt: skip
    node = CameraNode(cfg, camera)
    result = {}
    t = threading.Thread(target=lambda: result.update(rc=node.run(install_signals=False)),
                         daemon=True)  # fmt: skip
    t.start()
    deadline = time.monotonic() + 60  # connect once the node listens (after warm-up)
    while node._frames is None and t.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    return node, t, result


def test_the_camera_node_publishes_a_videos_pairs_and_ends_with_it(videos):
    root, pairs, rig, files = videos
    port = bus.free_port()
    spec = _spec("video", [files["sbs"]], root)
    node, t, result = _run_node(
        CameraConfig(source=spec, rate_hz=0, wait_for_subscriber_s=30, settle_s=1.0), port
    )
    got = []
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = bus.Subscriber(session, keys.topic("robot1", "camera", "frames"),
                                 stereo_frame_pb2.StereoFrame, queue_size=32)  # fmt: skip
            deadline = time.monotonic() + 60
            while len(got) < N and time.monotonic() < deadline:
                item = sub.get(timeout=0.5)
                if item is not None:
                    got.append(msg_to_stereo_frame(item.message))
                elif not t.is_alive():
                    break
            sub.close()
        t.join(30)
    finally:
        node.request_stop()
        t.join(10)
    assert not t.is_alive() and result.get("rc") == 0
    # frames sent while the subscriber's routes came up may be missing at the start, none after
    first = got[0]["frame_index"] if got else N
    assert first <= N - 3 and [g["frame_index"] for g in got] == list(range(first, N))
    assert [g["stamp_ns"] for g in got] == [k * 100_000_000 for k in range(first, N)]
    for g, want in zip(got, pairs[first:], strict=True):
        np.testing.assert_array_equal(g["left"], want.left)
        assert g["calibration_id"] == rig.calibration_id
    assert node.metrics["frames_published"] == N and node.metrics["frames_dropped"] == 0


def test_the_node_publishes_a_cameras_due_frames_and_rides_out_its_loss(videos, tmp_path):
    """A camera (the camera path over a 10-frame file, read far faster than 20 Hz): the frames
    between two due ones are skipped, and the file's end, a camera gone, is reopened while the
    node keeps publishing."""
    root, _, _, files = videos
    shutil.copy(files["mjpg"], tmp_path / "cam.avi")  # MJPG: decoded in a few ms a frame
    spec = _spec("v4l2", [tmp_path / "cam.avi"], root, api="any")
    port = bus.free_port()
    node, t, result = _run_node(
        CameraConfig(
            source=spec,
            rate_hz=20,
            count=12,
            wait_for_subscriber_s=30,
            settle_s=1.0,
            congestion="block",
        ),
        port,
    )
    got = []
    try:
        with bus.open_session(bus.loopback(port, listen=False)) as session:
            sub = bus.Subscriber(session, keys.topic("robot1", "camera", "frames"),
                                 stereo_frame_pb2.StereoFrame, queue_size=32)  # fmt: skip
            deadline = time.monotonic() + 60
            while len(got) < 12 and time.monotonic() < deadline:
                item = sub.get(timeout=0.5)
                if item is not None:
                    got.append((item.message.header.seq, msg_to_stereo_frame(item.message)))
                elif not t.is_alive():
                    break
            sub.close()
        t.join(30)
    finally:
        node.request_stop()
        t.join(10)
    assert not t.is_alive() and result.get("rc") == 0
    # frames sent while the subscriber's routes came up may be missing at the start, none after
    seqs = [seq for seq, _ in got]
    assert len(got) >= 3 and seqs == list(range(seqs[0], 12))
    stamps = [g["stamp_ns"] for _, g in got]
    steps = np.diff(stamps) / 1e9
    # no faster than 20 Hz on average, no catch-up bursts (slower is the shared machine's load)
    assert steps.min() > 0.02 and steps.mean() > 0.045
    m = node.metrics
    assert m["frames_published"] == 12 and m["frames_skipped"] > 0
    assert m["camera_lost"] >= 1 and m["camera_reopens"] >= 1


def test_a_stream_refuses_what_it_cannot_do_before_subscribing(videos):
    root, _, _, files = videos
    spec = _spec("video", [files["sbs"]], root)
    for field, value, message in (("start", 3, "start: source .* is a stream"),
                                  ("loop", True, "loop: source .* is a stream"),
                                  ("preload", True, "preload: source .* is a stream")):  # fmt: skip
        node = CameraNode(NodeConfig(), CameraConfig(source=spec, **{field: value}))
        with pytest.raises(ValueError, match=message):
            node.warm_up()


def test_camera_command_map_and_bench_read_video(videos, tmp_path):
    root, _, _, files = videos
    spec = _spec("video", [files["sbs"]], root, frames=2)
    port = bus.free_port()
    r = subprocess.run(
        [STEREOGRID, "camera", "--source", spec, "--rate", "0", "--listen",
         f"tcp/127.0.0.1:{port}", "--connect", "tcp/127.0.0.1:1", "--set",
         "wait_for_subscriber_s=0", "--resolved-config", str(tmp_path / "camera.json")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert json.loads((tmp_path / "camera.json").read_text())["service"]["source"] == spec
    r = subprocess.run(
        [STEREOGRID, "map", spec, "--out", str(tmp_path / "map"), "--no-rerun", "--quiet"],
        capture_output=True, text=True, timeout=500,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    summary = json.loads((tmp_path / "map" / "summary.json").read_text())
    assert summary["pairs"] == 2 and summary["poses"] == "none"
    assert summary["source_stats"]["dropped"] == 0 and summary["cells"]["occupied"] > 100
    r = subprocess.run([STEREOGRID, "map", f"video:{files['sbs']}", "--no-rerun"],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and r.stderr.startswith("map: ") and "calib=PATH" in r.stderr
    assert "Traceback" not in r.stderr
    r = subprocess.run(
        [STEREOGRID, "bench", "camera", "--json", "--frames", "8", "--repeat", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["pairs"] == 8 and out["dropped"] == 0 and out["pairs_per_s"] > 0
    assert (out["width"], out["height"], out["layout"]) == (640, 480, "sbs")
    r = subprocess.run([STEREOGRID, "bench", "camera", "--source", "kitti:nowhere"],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert (
        r.returncode == 2 and r.stderr.startswith("bench camera: ") and "Traceback" not in r.stderr
    )
