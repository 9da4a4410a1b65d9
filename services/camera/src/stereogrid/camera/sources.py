"""open_source: one spec string for every source.

    sim:office  sim:lab  sim:office_moving  sim:office_fisheye     (seed=, and SimConfig fields)
    sim:office_moving?odometry_drift_fraction=0.02&odometry_drift_deg_per_m=0.5&frames=10
                                        (SimConfig fields in the spec itself, for a node's config)
    kitti:PATH  kitti2015:PATH  euroc:PATH  middlebury:PATH/teddy  motorcycle  mynteye:PATH  folder:PATH
    ros2bag:PATH?left=/topic&right=/topic[&odom=/topic&sync_ms=0.5&rectified=auto]
                                        (a ROS 2 bag, MCAP or sqlite3: stereogrid.camera.ros2bag)
    v4l2:/dev/videoN[,/dev/videoM]?calib=rig.yaml[&layout=sbs|pair&fps=30&fourcc=MJPG]
    video:FILE[,RIGHT]?calib=rig.yaml[&layout=sbs|pair&fps=30&frames=100]
                                        (live cameras and video files, read in order:
                                        stereogrid.camera.capture)

Relative dataset paths are taken as given; `data:NAME` inside a path stands for the shared data
folder (../shared/data beside the repository, or $SG_DATA).
"""

from __future__ import annotations

import os
from pathlib import Path

from stereogrid.camera import datasets
from stereogrid.camera.rig import SourceError
from stereogrid.camera.sim import SCENES, SimConfig, SimSource

KINDS = (
    "sim",
    "kitti",
    "kitti2015",
    "euroc",
    "middlebury",
    "motorcycle",
    "mynteye",
    "folder",
    "ros2bag",
    "v4l2",
    "video",
)


def shared_data_dir() -> Path:
    """The shared real-data folder: $SG_DATA, else ../shared/data relative to the repository."""
    env = os.environ.get("SG_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "pyproject.toml").exists() and (parent / "services").is_dir():
            return parent.parent / "shared" / "data"
    return Path("../shared/data")


def _path(text: str) -> Path:
    if text.startswith("data:"):
        return shared_data_dir() / text[5:]
    return Path(text).expanduser()


def _value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def _query_options(query: str, spec: str) -> dict:
    """`a=1&b=x` of a sim spec as {a: 1, b: "x"}; numbers stay numbers (NaN is refused later by
    the field's own check)."""
    out = {}
    for part in filter(None, query.split("&")):
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise SourceError(f"source {spec!r}: option {part!r} is not NAME=VALUE")
        out[key] = _value(value)
    return out


def open_source(spec: str, seed: int = 0, **options):
    """A source from its spec; options go to the loader (e.g. width=, frames= for sim;
    disparity_scale= for middlebury). Raises SourceError with what is wrong."""
    if not isinstance(spec, str) or not spec:
        raise SourceError(
            "source spec must be a non-empty string such as 'sim:office' or 'kitti:PATH'"
        )
    kind, _, arg = spec.partition(":")
    kind = kind.lower()
    if kind == "sim":
        arg, _, query = arg.partition("?")
        options = {**_query_options(query, spec), **options}
        scene = arg or "office"
        if scene not in SCENES:
            raise SourceError(f"sim scene {scene!r} is unknown (known: {', '.join(SCENES)})")
        fields = SimConfig.__dataclass_fields__
        bad = [k for k in options if k not in fields]
        if bad:
            raise SourceError(f"sim options {bad} are unknown (known: {', '.join(sorted(fields))})")
        return SimSource(SimConfig(scene=scene, seed=seed), **options)
    if kind == "motorcycle":
        return datasets.motorcycle()
    if kind == "ros2bag":
        from stereogrid.camera import ros2bag

        arg, _, query = arg.partition("?")
        options = {**_query_options(query, spec), **options}
        bad = [k for k in options if k not in ros2bag.OPTIONS]
        if bad:
            raise SourceError(
                f"ros2bag options {bad} are unknown (known: {', '.join(ros2bag.OPTIONS)})"
            )
        if not arg:
            raise SourceError(
                f"source {spec!r} needs a path: ros2bag:PATH?left=/topic&right=/topic"
            )
        return ros2bag.ros2bag(_path(arg), **options)
    if kind in ("v4l2", "video"):
        from stereogrid.camera import capture

        arg, _, query = arg.partition("?")
        options = {**_query_options(query, spec), **options}
        if "calib" in options:
            options["calib"] = str(_path(str(options["calib"])))
        if kind == "video":
            arg = ",".join(str(_path(p)) if p else p for p in arg.split(","))
        return capture.open_capture(kind, arg, options, datasets.read_calibration)
    loaders = {
        "kitti": datasets.kitti,
        "kitti2015": datasets.kitti2015,
        "euroc": datasets.euroc,
        "middlebury": datasets.middlebury,
        "mynteye": datasets.mynteye,
        "folder": datasets.folder,
    }
    if kind not in loaders:
        raise SourceError(f"source kind {kind!r} is unknown (known: {', '.join(KINDS)})")
    if not arg:
        raise SourceError(f"source {spec!r} needs a path: {kind}:PATH")
    try:
        return loaders[kind](_path(arg), **options)
    except TypeError as exc:
        raise SourceError(f"{kind} loader: {exc}") from None
