"""Real data loaders: KITTI odometry and KITTI 2015, EuRoC, Middlebury, scikit-image's motorcycle,
the MYNT EYE fisheye pair, and the generic folder format. All return the same types as the sim.

Files are read lazily (frame by frame); what can be checked at open (folders, calibration, file
counts, pose counts, the first frame's images) is checked at open, with a SourceError that names
the file and what is wrong.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import yaml

from stereogrid import geometry
from stereogrid.camera.rig import GroundTruth, SourceError, StereoPair, to_grey
from stereogrid.geometry import CameraModel, StereoRig, model_name, raw_rig

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")

# rig frame of a dataset whose world is its first left camera (x right, y down, z forward):
# rename axes so the world is z up with x forward.
C = geometry.transform(geometry.R_RIG_CAM)
C_INV = geometry.invert(C)


# ----------------------------------------------------------------------- reading helpers


def read_image(path: Path, *, flags=cv2.IMREAD_UNCHANGED) -> np.ndarray:
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: image file is missing")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise SourceError(f"{path}: not a readable image ({data.size} bytes)")
    if img.ndim == 3 and img.shape[2] >= 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def read_grey(path: Path) -> np.ndarray:
    return to_grey(read_image(path), str(path))


def read_pfm(path: Path) -> np.ndarray:
    """A PFM image (Middlebury Eval3 disparity), top row first, float32."""
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: PFM file is missing")
    with open(path, "rb") as f:
        kind = f.readline().strip()
        if kind not in (b"Pf", b"PF"):
            raise SourceError(f"{path}: not a PFM file (header {kind[:8]!r})")
        try:
            w, h = (int(v) for v in f.readline().split())
            scale = float(f.readline().strip())
        except ValueError:
            raise SourceError(f"{path}: PFM header is malformed") from None
        channels = 3 if kind == b"PF" else 1
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    if data.size != w * h * channels:
        raise SourceError(f"{path}: {data.size} values for a {w}×{h}×{channels} PFM")
    img = data.reshape(h, w, channels) if channels == 3 else data.reshape(h, w)
    return np.ascontiguousarray(np.flipud(img).astype(np.float32))


def write_pfm(path: Path, image: np.ndarray) -> None:
    image = np.asarray(image, dtype=np.float32)
    with open(path, "wb") as f:
        f.write(b"Pf\n" if image.ndim == 2 else b"PF\n")
        f.write(f"{image.shape[1]} {image.shape[0]}\n-1\n".encode())
        f.write(np.flipud(image).astype("<f4").tobytes())


def _numbers(path: Path, line: str, where: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in line.split()], dtype=np.float64)
    except ValueError:
        raise SourceError(f"{path}: {where} holds something that is not a number") from None


def _images_in(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise SourceError(f"{folder}: image folder is missing")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise SourceError(f"{folder}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _pair_files(left_dir: Path, right_dir: Path) -> tuple[list[Path], list[Path]]:
    left, right = _images_in(left_dir), _images_in(right_dir)
    if len(left) != len(right):
        raise SourceError(f"{left_dir} has {len(left)} images but {right_dir} has {len(right)}")
    for a, b in zip(left, right, strict=True):
        if a.stem != b.stem:
            raise SourceError(
                f"left image {a.name} has no right partner of the same name (found {b.name})"
            )
    return left, right


def _pose_lines(path: Path, expect: int, *, stamped: bool) -> tuple[list[np.ndarray], list[int]]:
    """3×4 row-major poses, one per non-comment line (with a leading stamp when `stamped`)."""
    lines = [
        ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")
    ]
    poses, stamps = [], []
    for k, ln in enumerate(lines):
        vals = ln.split()
        if stamped:
            try:
                stamps.append(int(vals[0]))
            except (ValueError, IndexError):
                raise SourceError(
                    f"{path}: line {k + 1} does not start with an integer stamp"
                ) from None
            vals = vals[1:]
        v = _numbers(path, " ".join(vals), f"line {k + 1}")
        if v.size != 12:
            raise SourceError(
                f"{path}: line {k + 1} holds {v.size} numbers, expected 12 (a 3×4 pose)"
            )
        T = np.eye(4)
        T[:3, :] = v.reshape(3, 4)
        if not geometry.is_rigid(T, 1e-3):
            raise SourceError(f"{path}: line {k + 1} is not a rigid transform")
        T[:3, :3] = geometry.orthonormalize(T[:3, :3])
        poses.append(T)
    if expect >= 0 and len(poses) != expect:
        raise SourceError(f"{path}: {len(poses)} poses for {expect} frames; the counts must match")
    return poses, stamps


class FileSource:
    """A sequence of stereo pairs read from files: rig, len(), [i], iteration.

    truth = False skips the ground-truth files (pair.gt is None): a compressed disparity and
    depth file can take ten times as long to read as the images, so a reader that has no use
    for it (a camera node that records nothing) turns it off."""

    kind = "dataset"

    def __init__(
        self, name: str, rig: StereoRig, count: int, read: Callable[[int, bool], StereoPair]
    ):
        self.name = name
        self.rig = rig
        self.scene = None
        self.truth = True
        self._count = count
        self._read = read
        # check the first frame (its ground truth too) now so a bad folder fails at open, not
        # mid-run
        if count:
            self._check(self._read(0, True))

    def _check(self, pair: StereoPair) -> StereoPair:
        if pair.left.shape != pair.right.shape:
            raise SourceError(
                f"{self.name} frame {pair.index} ({pair.name}): left is {pair.left.shape[1]}×{pair.left.shape[0]}, "
                f"right is {pair.right.shape[1]}×{pair.right.shape[0]}; they must match"
            )
        if pair.left.shape != (self.rig.height, self.rig.width):
            raise SourceError(
                f"{self.name} frame {pair.index} ({pair.name}): image is {pair.left.shape[1]}×{pair.left.shape[0]}, "
                f"the calibration says {self.rig.width}×{self.rig.height}"
            )
        return pair

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, i: int) -> StereoPair:
        if not -self._count <= i < self._count:
            raise IndexError(f"frame {i} is outside 0..{self._count - 1}")
        return self._check(self._read(i % self._count, self.truth))

    def __iter__(self):
        for i in range(self._count):
            yield self[i]


def _rectified_rig(w, h, fx, fy, cx, cy, baseline, rig_id, method, T_rig_left=None) -> StereoRig:
    return StereoRig(
        width=int(w),
        height=int(h),
        fx=float(fx),
        fy=float(fy),
        cx=float(cx),
        cy=float(cy),
        baseline_m=float(baseline),
        T_rig_left=geometry.transform(geometry.R_RIG_CAM) if T_rig_left is None else T_rig_left,
        rectified=True,
        rig_id=rig_id,
        calibration_id=f"{rig_id}_{method}",
        method=method,
    )


# ----------------------------------------------------------------------- KITTI odometry


def _kitti_calib(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.exists():
        raise SourceError(f"{path}: KITTI calibration file is missing")
    mats = {}
    rows = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    for k, ln in enumerate(rows):
        m = re.match(r"^([A-Za-z_0-9]+):\s*(.*)$", ln)
        key, body = (m.group(1), m.group(2)) if m else (f"P{k}", ln)
        v = _numbers(path, body, f"line {k + 1}")
        if key.startswith("P") and v.size == 12:
            mats[key.replace("P_rect_0", "P").replace("P_rect_", "P")] = v.reshape(3, 4)
    if "P0" not in mats or "P1" not in mats:
        raise SourceError(f"{path}: needs two 3×4 projection matrices P0 and P1 (12 numbers each)")
    return mats["P0"], mats["P1"]


def kitti(path: str | Path) -> FileSource:
    """KITTI odometry: calib.txt (P0/P1 with or without prefixes), image_0/, image_1/, optional
    poses.txt (3×4 T_world_cam0 per frame) and times.txt (seconds)."""
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"{root}: KITTI folder is missing")
    P0, P1 = _kitti_calib(root / "calib.txt")
    fx, fy, cx, cy = P0[0, 0], P0[1, 1], P0[0, 2], P0[1, 2]
    if fx <= 0:
        raise SourceError(f"{root / 'calib.txt'}: P0 has a non-positive focal length")
    baseline = -(P1[0, 3] - P0[0, 3]) / P1[0, 0]
    left, right = _pair_files(root / "image_0", root / "image_1")
    poses = None
    if (root / "poses.txt").exists():
        poses, _ = _pose_lines(root / "poses.txt", len(left), stamped=False)
    stamps = [k * 100_000_000 for k in range(len(left))]  # 10 Hz
    if (root / "times.txt").exists():
        t = [ln for ln in (root / "times.txt").read_text().split() if ln]
        if len(t) != len(left):
            raise SourceError(
                f"{root / 'times.txt'}: {len(t)} times for {len(left)} frames; the counts must match"
            )
        stamps = [round(float(v) * 1e9) for v in t]
    first = read_grey(left[0])
    rig = _rectified_rig(
        first.shape[1], first.shape[0], fx, fy, cx, cy, baseline, "kitti", "kitti_import"
    )

    def read(i: int, truth: bool) -> StereoPair:
        T = None if poses is None else C @ poses[i] @ C_INV
        return StereoPair(
            i,
            stamps[i],
            read_grey(left[i]),
            read_grey(right[i]),
            T,
            None if T is None else T.copy(),
            None,
            left[i].stem,
        )

    return FileSource(f"kitti:{root}", rig, len(left), read)


# ----------------------------------------------------------------------- KITTI 2015


def kitti2015(path: str | Path, occluded: bool = True) -> FileSource:
    """KITTI 2015 stereo: image_2/ image_3/ (frames *_10), disp_occ_0/ (or disp_noc_0/) uint16
    disparity / 256 with 0 = none, optional calib_cam_to_cam/*.txt (P_rect_02, P_rect_03)."""
    root = Path(path)
    if (root / "training").is_dir() and not (root / "image_2").is_dir():
        root = root / "training"
    if not root.is_dir():
        raise SourceError(f"{root}: KITTI 2015 folder is missing")
    left_all, right_all = _pair_files(root / "image_2", root / "image_3")
    pairs = [(a, b) for a, b in zip(left_all, right_all, strict=True) if a.stem.endswith("_10")]
    if not pairs:
        raise SourceError(f"{root / 'image_2'}: no *_10 frames")
    disp_dir = root / ("disp_occ_0" if occluded else "disp_noc_0")
    if not disp_dir.is_dir():
        alt = root / ("disp_noc_0" if occluded else "disp_occ_0")
        disp_dir = alt if alt.is_dir() else None
    calib_dir = root / "calib_cam_to_cam"
    first = read_grey(pairs[0][0])
    h, w = first.shape

    def calib(stem: str):
        f = calib_dir / f"{stem.split('_')[0]}.txt"
        if not f.exists():
            return None
        mats = {}
        for ln in f.read_text().splitlines():
            key, _, body = ln.partition(":")
            if key.strip() in ("P_rect_02", "P_rect_03"):
                v = _numbers(f, body, key)
                if v.size != 12:
                    raise SourceError(f"{f}: {key} holds {v.size} numbers, expected 12")
                mats[key.strip()] = v.reshape(3, 4)
        if len(mats) != 2:
            raise SourceError(f"{f}: needs P_rect_02 and P_rect_03")
        P2, P3 = mats["P_rect_02"], mats["P_rect_03"]
        return P2, -(P3[0, 3] - P2[0, 3]) / P3[0, 0]

    c0 = calib(pairs[0][0].stem)
    if c0 is None:
        rig = StereoRig(
            w,
            h,
            math.nan,
            math.nan,
            (w - 1) / 2,
            (h - 1) / 2,
            math.nan,
            rig_id="kitti2015",
            calibration_id="kitti2015_none",
        )
    else:
        P2, b = c0
        rig = _rectified_rig(
            w, h, P2[0, 0], P2[1, 1], P2[0, 2], P2[1, 2], b, "kitti2015", "kitti_import"
        )

    def read(i: int, truth: bool) -> StereoPair:
        lf, rf = pairs[i]
        gt = None
        if truth and disp_dir is not None:
            df = disp_dir / f"{lf.stem}.png"
            raw = read_image(df)
            if raw.dtype != np.uint16 or raw.ndim != 2:
                raise SourceError(
                    f"{df}: KITTI disparity must be a 16-bit grey PNG, got {raw.dtype} {raw.shape}"
                )
            disp = raw.astype(np.float32) / 256.0
            disp[raw == 0] = np.nan
            depth = None
            c = calib(lf.stem)
            if c is not None:
                with np.errstate(divide="ignore"):
                    depth = (c[0][0, 0] * c[1] / disp).astype(np.float32)
            gt = GroundTruth(disparity_left=disp, depth_left=depth)
            if disp.shape != (h, w):
                raise SourceError(
                    f"{df}: disparity is {disp.shape[1]}×{disp.shape[0]}, images are {w}×{h}"
                )
        return StereoPair(i, i * 100_000_000, read_grey(lf), read_grey(rf), None, None, gt, lf.stem)

    return FileSource(f"kitti2015:{root}", rig, len(pairs), read)


# ----------------------------------------------------------------------- EuRoC / ASL yaml


def read_asl_yaml(path: Path) -> tuple[CameraModel, np.ndarray]:
    """An ASL sensor.yaml (EuRoC, Kimera): the camera model and T_BS (sensor → body)."""
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: sensor yaml is missing")
    text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("%YAML"))
    try:
        y = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SourceError(f"{path}: not valid yaml: {exc}") from None
    if not isinstance(y, dict):
        raise SourceError(f"{path}: expected a table of fields")
    try:
        w, h = (int(v) for v in y["resolution"])
        fu, fv, cu, cv = (float(v) for v in y["intrinsics"])
        dist = [float(v) for v in y.get("distortion_coefficients", [])]
        T = np.array(y["T_BS"]["data"], dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise SourceError(
            f"{path}: missing or malformed field ({type(exc).__name__}: {exc})"
        ) from None
    try:
        kind = model_name(y.get("distortion_model", "none"))
        if kind == "flatfish":
            raise ValueError("flatfish is not an ASL distortion model")
        extra = {"max_angle_rad": math.radians(100)} if kind == "equidistant" else {}
        params = () if kind == "pinhole" else tuple(dist)
        model = CameraModel(w, h, fu, fv, cu, cv, kind, params, **extra)
    except ValueError as exc:
        raise SourceError(f"{path}: distortion model: {exc}") from None
    if not geometry.is_rigid(T, 1e-4):
        raise SourceError(f"{path}: T_BS is not a rigid transform")
    T[:3, :3] = geometry.orthonormalize(T[:3, :3])
    return model, T


def euroc(path: str | Path) -> FileSource:
    """EuRoC (ASL) raw stereo: cam0/ cam1/ (or cam0/data, or mav0/cam0/data), the two sensor yamls,
    optional poses_T_W_cam0.txt (stamp + 3×4 T_world_cam0)."""
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"{root}: EuRoC folder is missing")
    if (root / "mav0").is_dir():
        root = root / "mav0"

    def cam_dir(k):
        for d in (root / f"cam{k}" / "data", root / f"cam{k}"):
            if d.is_dir() and any(p.suffix.lower() == ".png" for p in d.iterdir()):
                return d
        raise SourceError(f"{root}: no cam{k}/ or cam{k}/data/ image folder")

    def yaml_path(k):
        for f in (root / f"cam{k}_sensor.yaml", root / f"cam{k}" / "sensor.yaml"):
            if f.exists():
                return f
        raise SourceError(
            f"{root}: sensor yaml of cam{k} is missing (cam{k}_sensor.yaml or cam{k}/sensor.yaml)"
        )

    left, right = _pair_files(cam_dir(0), cam_dir(1))
    m0, T_B0 = read_asl_yaml(yaml_path(0))
    m1, T_B1 = read_asl_yaml(yaml_path(1))
    T_left_right = geometry.invert(T_B0) @ T_B1
    try:
        stamps = [int(p.stem) for p in left]
    except ValueError:
        raise SourceError(
            f"{left[0].parent}: EuRoC image names must be integer nanosecond stamps"
        ) from None
    poses = None
    pose_file = root / "poses_T_W_cam0.txt"
    if pose_file.exists():
        plist, pstamps = _pose_lines(pose_file, len(left), stamped=True)
        if pstamps != stamps:
            raise SourceError(f"{pose_file}: pose stamps do not match the image stamps")
        poses = plist
    rig = raw_rig(m0, m1, T_left_right, rig_id="euroc", method="euroc_import")
    R_rect = geometry.transform(rig.R_rect_left)

    def read(i: int, truth: bool) -> StereoPair:
        T = None
        if poses is not None:
            # rig = rectified-left camera with axes renamed: T_world_rig = T_world_cam0 R_rect^T C^-1
            T = poses[i] @ geometry.invert(R_rect) @ C_INV
        return StereoPair(
            i,
            stamps[i],
            read_grey(left[i]),
            read_grey(right[i]),
            T,
            None if T is None else T.copy(),
            None,
            left[i].stem,
        )

    return FileSource(f"euroc:{root}", rig, len(left), read)


def mynteye(path: str | Path) -> FileSource:
    """The MYNT EYE fisheye pair: left/right_fisheye_img_*.png, left/right_sensor_fisheye.yaml."""
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"{root}: MYNT EYE folder is missing")
    lefts = sorted(root.glob("left_fisheye_img_*.png"))
    rights = sorted(root.glob("right_fisheye_img_*.png"))
    if not lefts:
        raise SourceError(f"{root}: no left_fisheye_img_*.png")
    if len(lefts) != len(rights):
        raise SourceError(f"{root}: {len(lefts)} left images but {len(rights)} right images")
    m0, T_B0 = read_asl_yaml(root / "left_sensor_fisheye.yaml")
    m1, T_B1 = read_asl_yaml(root / "right_sensor_fisheye.yaml")
    rig = raw_rig(m0, m1, geometry.invert(T_B0) @ T_B1, rig_id="mynteye", method="kimera_import")

    def read(i: int, truth: bool) -> StereoPair:
        return StereoPair(
            i,
            i * 40_000_000,
            read_grey(lefts[i]),
            read_grey(rights[i]),
            None,
            None,
            None,
            lefts[i].stem,
        )

    return FileSource(f"mynteye:{root}", rig, len(lefts), read)


# ----------------------------------------------------------------------- Middlebury

# 2001/2003 8-bit ground truth: disparity = value / scale (0 = unknown)
MIDDLEBURY_SCALES = {
    "tsukuba": 16,
    "venus": 8,
    "sawtooth": 8,
    "bull": 8,
    "poster": 8,
    "barn1": 8,
    "barn2": 8,
    "map": 8,
    "teddy": 4,
    "cones": 4,
}
_MB_LAYOUTS = (
    ("im3", "im4", "disp3"),  # tsukuba
    ("im2", "im6", "disp2"),  # 2001 / 2003
    ("view1", "view5", "disp1"),  # 2005 / 2006
    ("im0", "im1", "disp0GT"),  # Eval3 (PFM)
    ("im0", "im1", "disp0"),  # 2014 (PFM)
)


def _mb_calib(path: Path) -> dict:
    vals = {}
    for ln in path.read_text().splitlines():
        key, sep, body = ln.partition("=")
        if sep:
            vals[key.strip()] = body.strip()
    try:
        m = re.findall(r"[-+0-9.eE]+", vals["cam0"])
        f, cx, cy = float(m[0]), float(m[2]), float(m[5])
        return {
            "f": f,
            "cx": cx,
            "cy": cy,
            "doffs": float(vals.get("doffs", 0)),
            "baseline_m": float(vals["baseline"]) / 1000.0,
        }
    except (KeyError, IndexError, ValueError):
        raise SourceError(
            f"{path}: Middlebury calib.txt needs cam0=[f 0 cx; 0 f cy; 0 0 1] and baseline="
        ) from None


def middlebury(path: str | Path, disparity_scale: float | None = None) -> FileSource:
    """One Middlebury scene folder: 2001/2003 (8-bit disparity, scale by scene: tsukuba 16, venus 8,
    teddy/cones 4), 2005/2006 (view1/view5/disp1 PNG, scale 1), Eval3/2014 (im0/im1, PFM with inf =
    unknown, calib.txt)."""
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"{root}: Middlebury scene folder is missing")

    def find(stem):
        for suf in (".png", ".pgm", ".ppm", ".pfm"):
            if (root / f"{stem}{suf}").exists():
                return root / f"{stem}{suf}"
        return None

    for ls, rs, ds in _MB_LAYOUTS:
        lf, rf = find(ls), find(rs)
        if lf is not None and rf is not None:
            df = find(ds)
            break
    else:
        raise SourceError(
            f"{root}: no Middlebury image pair (im2/im6, im3/im4, view1/view5 or im0/im1)"
        )
    scene = root.name.lower()
    calib = _mb_calib(root / "calib.txt") if (root / "calib.txt").exists() else None
    if df is not None and df.suffix != ".pfm" and disparity_scale is None:
        if ds == "disp1":
            disparity_scale = 1.0
        elif scene in MIDDLEBURY_SCALES:
            disparity_scale = float(MIDDLEBURY_SCALES[scene])
        else:
            raise SourceError(
                f"{df}: the disparity scale of Middlebury scene {scene!r} is unknown; pass disparity_scale"
            )
    first = read_grey(lf)
    h, w = first.shape
    if calib is None:
        rig = StereoRig(
            w,
            h,
            math.nan,
            math.nan,
            (w - 1) / 2,
            (h - 1) / 2,
            math.nan,
            rig_id="middlebury",
            calibration_id=f"middlebury_{scene}",
        )
    else:
        rig = _rectified_rig(
            w,
            h,
            calib["f"],
            calib["f"],
            calib["cx"],
            calib["cy"],
            calib["baseline_m"],
            "middlebury",
            scene,
        )

    def read(i: int, truth: bool) -> StereoPair:
        gt = None
        if truth and df is not None:
            if df.suffix == ".pfm":
                disp = read_pfm(df)
                disp[~np.isfinite(disp)] = np.nan
            else:
                raw = read_image(df)
                if raw.ndim == 3:
                    raw = raw[..., 0]
                disp = raw.astype(np.float32) / np.float32(disparity_scale)
                disp[raw == 0] = np.nan
            if disp.shape != (h, w):
                raise SourceError(
                    f"{df}: disparity is {disp.shape[1]}×{disp.shape[0]}, images are {w}×{h}"
                )
            depth = None
            if calib is not None:
                with np.errstate(divide="ignore", invalid="ignore"):
                    depth = (calib["f"] * calib["baseline_m"] / (disp + calib["doffs"])).astype(
                        np.float32
                    )
            gt = GroundTruth(disparity_left=disp, depth_left=depth)
        return StereoPair(i, 0, read_grey(lf), read_grey(rf), None, None, gt, scene)

    return FileSource(f"middlebury:{root}", rig, 1, read)


def motorcycle() -> FileSource:
    """scikit-image's Middlebury 2014 motorcycle pair (quarter size) with its calibration."""
    from skimage import data

    left, right, disp = data.stereo_motorcycle()
    f, cx, cy, doffs, baseline = 994.978, 311.193, 254.877, 31.086, 0.193001
    h, w = left.shape[:2]
    rig = _rectified_rig(w, h, f, f, cx, cy, baseline, "middlebury2014", "motorcycle")
    d = np.asarray(disp, dtype=np.float32).copy()
    d[~np.isfinite(d)] = np.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (f * baseline / (d + doffs)).astype(np.float32)
    gt = GroundTruth(disparity_left=d, depth_left=depth)
    lg, rg = to_grey(left), to_grey(right)

    def read(i: int, truth: bool) -> StereoPair:
        copy = None
        if truth:
            copy = GroundTruth(
                disparity_left=gt.disparity_left.copy(), depth_left=gt.depth_left.copy()
            )
        return StereoPair(0, 0, lg.copy(), rg.copy(), None, None, copy, "motorcycle")

    return FileSource("motorcycle", rig, 1, read)


# ----------------------------------------------------------------------- the folder format

FOLDER_FORMAT = """\
The stereogrid folder format (folder:PATH):

  rig.yaml          calibration (required), either rectified:
                      width, height, fx, fy, cx, cy, baseline_m   [vertical_shift_px, tilt_deg]
                    or raw: rectified: false, left: {camera}, right: {camera}, T_left_right: 16 numbers
                      camera = {width, height, fx, fy, cx, cy, model: pinhole|radtan|equidistant|flatfish,
                                params: [...]}
  left/*.png        left images (grey or colour; any of .png .jpg .pgm .tif)
  right/*.png       right images, the same names as left/
  stamps.txt        optional: one integer nanosecond stamp per frame (default: 0.1 s apart)
  poses.txt         optional: per frame 12 numbers, the 3×4 row-major T_world_rig (odometry)
  poses_truth.txt   optional: the same for the true poses
  gt/NAME.npz       optional ground truth per frame (NAME = left image stem): float32 arrays
                    disparity_left, depth_left, disparity_right, depth_right (NaN = unknown)
"""


def folder(path: str | Path) -> FileSource:
    """A user's own sequence in the documented folder format (see FOLDER_FORMAT)."""
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"{root}: folder is missing")
    rig = read_rig_yaml(root / "rig.yaml")
    left, right = _pair_files(root / "left", root / "right")
    n = len(left)
    stamps = [k * 100_000_000 for k in range(n)]
    if (root / "stamps.txt").exists():
        t = (root / "stamps.txt").read_text().split()
        if len(t) != n:
            raise SourceError(
                f"{root / 'stamps.txt'}: {len(t)} stamps for {n} frames; the counts must match"
            )
        try:
            stamps = [int(v) for v in t]
        except ValueError:
            raise SourceError(
                f"{root / 'stamps.txt'}: stamps must be integers (nanoseconds)"
            ) from None
    odo = (
        _pose_lines(root / "poses.txt", n, stamped=False)[0]
        if (root / "poses.txt").exists()
        else None
    )
    true_poses = (
        _pose_lines(root / "poses_truth.txt", n, stamped=False)[0]
        if (root / "poses_truth.txt").exists()
        else None
    )

    def read(i: int, truth: bool) -> StereoPair:
        gt = None
        gf = root / "gt" / f"{left[i].stem}.npz"
        if truth and gf.exists():
            try:
                with np.load(gf) as z:
                    arrays = {
                        k: z[k].astype(np.float32)
                        for k in z.files
                        if k in GroundTruth.__dataclass_fields__
                    }
            except (OSError, ValueError) as exc:
                raise SourceError(f"{gf}: not a readable .npz ({exc})") from None
            for k, a in arrays.items():
                if a.shape != (rig.height, rig.width):
                    raise SourceError(f"{gf}: {k} is {a.shape}, expected {(rig.height, rig.width)}")
            gt = GroundTruth(**arrays)
        return StereoPair(
            i,
            stamps[i],
            read_grey(left[i]),
            read_grey(right[i]),
            None if odo is None else odo[i].copy(),
            None if true_poses is None else true_poses[i].copy(),
            gt,
            left[i].stem,
        )

    return FileSource(f"folder:{root}", rig, n, read)


def rig_to_dict(rig: StereoRig) -> dict:
    d = {
        "rig_id": rig.rig_id,
        "calibration_id": rig.calibration_id,
        "rectified": rig.rectified,
        "width": rig.width,
        "height": rig.height,
        "fx": rig.fx,
        "fy": rig.fy,
        "cx": rig.cx,
        "cy": rig.cy,
        "baseline_m": rig.baseline_m,
        "vertical_shift_px": rig.vertical_shift_px,
        "T_rig_left": [float(v) for v in rig.T_rig_left.reshape(-1)],
    }
    if not rig.rectified:
        d["left"] = rig.left_model.to_dict()
        d["right"] = rig.right_model.to_dict()
        d["T_left_right"] = [float(v) for v in np.asarray(rig.T_left_right).reshape(-1)]
    return d


def read_rig_yaml(path: Path) -> StereoRig:
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: calibration file rig.yaml is missing")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SourceError(f"{path}: not valid yaml: {exc}") from None
    if not isinstance(d, dict):
        raise SourceError(f"{path}: expected a table of fields")
    rig_id = str(d.get("rig_id", "folder"))
    try:
        T_rig_left = (
            np.array(d["T_rig_left"], dtype=np.float64).reshape(4, 4)
            if "T_rig_left" in d
            else geometry.camera_in_rig(math.radians(float(d.get("tilt_deg", 0.0))))
        )
        if d.get("rectified", True):
            return StereoRig(
                int(d["width"]),
                int(d["height"]),
                float(d["fx"]),
                float(d["fy"]),
                float(d["cx"]),
                float(d["cy"]),
                float(d["baseline_m"]),
                T_rig_left=T_rig_left,
                rectified=True,
                vertical_shift_px=float(d.get("vertical_shift_px", 0.0)),
                rig_id=rig_id,
                calibration_id=str(d.get("calibration_id", f"{rig_id}_folder")),
                method="folder",
            )
        left = CameraModel.from_dict(d["left"], f"{path}: left")
        right = CameraModel.from_dict(d["right"], f"{path}: right")
        T_lr = np.array(d["T_left_right"], dtype=np.float64).reshape(4, 4)
    except (KeyError, TypeError, ValueError) as exc:
        raise SourceError(
            f"{path}: missing or malformed field ({type(exc).__name__}: {exc})"
        ) from None
    if not geometry.is_rigid(T_lr, 1e-5):
        raise SourceError(f"{path}: T_left_right is not a rigid transform")
    try:
        return raw_rig(left, right, T_lr, rig_id=rig_id, method="folder")
    except ValueError as exc:
        raise SourceError(f"{path}: {exc}") from None


# ----------------------------------------------------------------------- calibration files

# The calibrate service's file (stereogrid.calibrate.calibration writes it, with its header and
# quality); its rig is read here, where every source can use it (calibrate builds on this package,
# so this package cannot import it).
CALIBRATION_FORMAT = "stereogrid-calibration"
CALIBRATION_VERSION = 1


def _raw_camera(d, where: str) -> tuple[CameraModel, np.ndarray]:
    if not isinstance(d, dict):
        raise SourceError(f"{where}: expected a table of camera fields")
    try:
        m = CameraModel.from_dict(d, where)
    except ValueError as exc:
        raise SourceError(str(exc)) from None
    if "R_rect" not in d:
        raise SourceError(f"{where}: a raw camera needs its R_rect")
    try:
        R = np.array(d["R_rect"], dtype=np.float64).reshape(3, 3)
    except (TypeError, ValueError) as exc:
        raise SourceError(f"{where}: R_rect is malformed ({type(exc).__name__}: {exc})") from None
    return m, R


def calibration_file_rig(d, where: str = "calibration") -> StereoRig:
    """The rig of a calibrate-service file's fields (its format and version checked)."""
    if not isinstance(d, dict) or d.get("format") != CALIBRATION_FORMAT:
        raise SourceError(
            f"{where}: not a {CALIBRATION_FORMAT} file (format field missing or different)"
        )
    version = d.get("version")
    if version != CALIBRATION_VERSION:
        raise SourceError(
            f"{where}: format version {version} is not supported (this reads {CALIBRATION_VERSION})"
        )
    try:
        r = d["rectified"]
        rig_id = str(d.get("rig_id", "rig"))
        common = dict(
            width=int(r["width"]),
            height=int(r["height"]),
            fx=float(r["fx"]),
            fy=float(r["fy"]),
            cx=float(r["cx"]),
            cy=float(r["cy"]),
            baseline_m=float(d["baseline_m"]),
            T_rig_left=geometry.transform(geometry.R_RIG_CAM),
            vertical_shift_px=float(d.get("vertical_shift_px", 0.0)),
            rig_id=rig_id,
            calibration_id=str(d.get("calibration_id", rig_id)),
            method=str(d.get("method", "")),
        )
        if r.get("already_rectified", False):
            return StereoRig(**common, rectified=True)
        left, R1 = _raw_camera(d["left"], f"{where}: left")
        right, R2 = _raw_camera(d["right"], f"{where}: right")
        T = np.array(d["T_left_right"], dtype=np.float64).reshape(4, 4)
        return StereoRig(
            **common,
            rectified=False,
            left_model=left,
            right_model=right,
            T_left_right=T,
            R_rect_left=R1,
            R_rect_right=R2,
        )
    except SourceError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise SourceError(
            f"{where}: missing or malformed field ({type(exc).__name__}: {exc})"
        ) from None


def read_calibration(path: str | Path) -> StereoRig:
    """The rig in a calibration file: the calibrate service's (`stereogrid calibrate ... --out
    rig.yaml`) or the folder format's rig.yaml."""
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"{path}: calibration file is missing")
    try:
        d = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not valid yaml: {exc}") from None
    if isinstance(d, dict) and "format" in d:
        return calibration_file_rig(d, str(path))
    if isinstance(d, dict) and ("fx" in d or "left" in d):
        return read_rig_yaml(path)
    raise SourceError(
        f"{path}: not a calibration file (expected the calibrate service's, format "
        f"{CALIBRATION_FORMAT}, or a folder rig.yaml with width, height, fx, fy, cx, cy, "
        "baseline_m)"
    )


def write_folder(
    source, path: str | Path, *, frames=None, progress: Callable[[int, int], None] | None = None
) -> Path:
    """Write any source to the folder format (images, rig.yaml, stamps, poses, ground truth)."""
    root = Path(path)
    (root / "left").mkdir(parents=True, exist_ok=True)
    (root / "right").mkdir(parents=True, exist_ok=True)
    idx = list(range(len(source))) if frames is None else list(frames)
    stamps, odo, truth = [], [], []
    for k, i in enumerate(idx):
        pair = source[i]
        name = f"{k:06d}"
        cv2.imwrite(str(root / "left" / f"{name}.png"), pair.left)
        cv2.imwrite(str(root / "right" / f"{name}.png"), pair.right)
        stamps.append(str(pair.stamp_ns))
        odo.append(pair.T_world_rig)
        truth.append(pair.T_world_rig_truth)
        if pair.gt is not None:
            (root / "gt").mkdir(exist_ok=True)
            arrays = {k2: v for k2, v in pair.gt.__dict__.items() if v is not None}
            np.savez_compressed(root / "gt" / f"{name}.npz", **arrays)
        if progress is not None:
            progress(k + 1, len(idx))
    (root / "stamps.txt").write_text("\n".join(stamps) + "\n")
    for fname, poses in (("poses.txt", odo), ("poses_truth.txt", truth)):
        if all(p is not None for p in poses) and poses:
            (root / fname).write_text(
                "\n".join(" ".join(f"{v:.12g}" for v in p[:3, :].reshape(-1)) for p in poses) + "\n"
            )
    (root / "rig.yaml").write_text(yaml.safe_dump(rig_to_dict(source.rig), sort_keys=False))
    return root
