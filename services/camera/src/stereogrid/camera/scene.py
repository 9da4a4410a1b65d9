"""Scene geometry from analytic primitives (boxes, upright cylinders, spheres), its rendering and
its exact ground truth: per-camera depth and the occupancy of any grid.

A Scene is immutable; `Scene.moved(group, T)` gives a copy with one object moved (the
moving-object variant). Pure numpy in front of the numba kernels in _kernels.py.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from stereogrid import geometry
from stereogrid.camera import _kernels as K
from stereogrid.geometry import CameraModel


@dataclass(frozen=True)
class Material:
    albedo: float = 0.7
    texture: int = K.TEX_PLAIN
    contrast: float = 0.0
    scale: float = 0.1  # metres per texture unit
    param: float = 0.0  # e.g. tile grout width (m)


# Materials of the report's office: weakly textured carpet, near-plain walls and doors,
# a strongly textured coat.
CARPET = Material(0.42, K.TEX_CARPET, 0.12, 0.012)
# The carpet of SimConfig(carpet="textured"): a pattern at every scale from 4.8 cm down, at a
# contrast that gives the floor about the report's number of cells with stereo evidence
# (~11,000 over the 20 pairs; figures in docs/bench/camera.md).
CARPET_TEXTURED = Material(0.42, K.TEX_CARPET_TEXTURED, 0.24, 0.012)
WALL = Material(0.78, K.TEX_PLAIN, 0.012, 0.9)
CEILING = Material(0.85, K.TEX_PLAIN, 0.008, 1.2)
DOOR = Material(0.62, K.TEX_PLAIN, 0.015, 0.7)
TILES = Material(0.70, K.TEX_TILES, 0.10, 0.30, 0.006)
WOOD = Material(0.55, K.TEX_WOOD, 0.22, 0.10)
FABRIC = Material(0.35, K.TEX_NOISE, 0.30, 0.03)
METAL = Material(0.30, K.TEX_NOISE, 0.12, 0.05)
COAT = Material(0.40, K.TEX_COAT, 0.45, 0.05)
BOOKS = Material(0.55, K.TEX_CHECKER, 0.35, 0.04)
POSTER = Material(0.65, K.TEX_CHECKER, 0.30, 0.08)
CONCRETE = Material(0.50, K.TEX_NOISE, 0.10, 0.05)


@dataclass
class _Group:
    name: str
    start: int
    end: int = -1


class SceneBuilder:
    """Collects primitives object by object; textures are seeded from the scene seed."""

    def __init__(self, seed: int = 0):
        self.seed = int(seed)
        self.rows: list[np.ndarray] = []
        self.labels: list[str] = []
        self.groups: list[_Group] = []
        self._open: _Group | None = None

    def begin(self, name: str) -> SceneBuilder:
        if self._open is not None:
            self.end()
        self._open = _Group(name, len(self.rows))
        return self

    def end(self) -> None:
        if self._open is not None:
            self._open.end = len(self.rows)
            if self._open.end > self._open.start:
                self.groups.append(self._open)
            self._open = None

    def _row(self, kind, center, R, half, mat: Material, label: str) -> None:
        if self._open is None:
            raise RuntimeError("SceneBuilder: call begin(name) before adding primitives")
        row = np.zeros(K.NCOL)
        row[K.KIND] = kind
        row[K.CX : K.CZ + 1] = center
        row[K.R00 : K.R00 + 9] = np.asarray(R, dtype=np.float64).reshape(9)
        row[K.HX : K.HZ + 1] = half
        row[K.ALBEDO] = mat.albedo
        row[K.TEX] = mat.texture
        row[K.CONTRAST] = mat.contrast
        row[K.SCALE] = mat.scale
        row[K.SEED] = (self.seed * 7919 + len(self.rows) * 104729) % 2_147_483_647
        row[K.PARAM] = mat.param
        self.rows.append(row)
        self.labels.append(label or self._open.name)

    def box(self, center, half, mat: Material, R=None, label: str = "") -> None:
        half = np.asarray(half, dtype=np.float64)
        if (half <= 0).any():
            raise ValueError(f"box half sizes must be positive, got {half}")
        self._row(K.BOX, center, np.eye(3) if R is None else R, half, mat, label)

    def box_between(self, lo, hi, mat: Material, label: str = "") -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self.box((lo + hi) / 2, (hi - lo) / 2, mat, label=label)

    def cylinder(
        self, center, radius: float, half_height: float, mat: Material, label: str = ""
    ) -> None:
        """An upright (z-axis) cylinder."""
        if radius <= 0 or half_height <= 0:
            raise ValueError("cylinder radius and height must be positive")
        self._row(K.CYLINDER, center, np.eye(3), (radius, radius, half_height), mat, label)

    def sphere(self, center, radius: float, mat: Material, label: str = "") -> None:
        if radius <= 0:
            raise ValueError("sphere radius must be positive")
        self._row(K.SPHERE, center, np.eye(3), (radius, radius, radius), mat, label)

    def build(self, lights, ambient: float, name: str = "scene", bounds=None) -> Scene:
        self.end()
        return Scene(
            prims=np.array(self.rows, dtype=np.float64),
            groups=tuple((g.name, g.start, g.end) for g in self.groups),
            labels=tuple(self.labels),
            lights=np.asarray(lights, dtype=np.float64).reshape(-1, 4),
            ambient=float(ambient),
            name=name,
            bounds=None if bounds is None else np.asarray(bounds, dtype=np.float64),
        )


def _prim_aabb(p: np.ndarray) -> np.ndarray:
    """(n, 6) world bounding boxes lo, hi of the primitive table."""
    R = p[:, K.R00 : K.R00 + 9].reshape(-1, 3, 3)
    half = p[:, K.HX : K.HZ + 1]
    ext = np.einsum("nij,nj->ni", np.abs(R), half)
    c = p[:, K.CX : K.CZ + 1]
    return np.concatenate([c - ext, c + ext], axis=1)


@dataclass(frozen=True, eq=False)
class Scene:
    prims: np.ndarray  # (n, NCOL)
    groups: tuple[tuple[str, int, int], ...]  # (name, start, end) rows per object
    labels: tuple[str, ...]
    lights: np.ndarray  # (k, 4): x, y, z, intensity
    ambient: float
    name: str = "scene"
    bounds: np.ndarray | None = None  # (2, 3) the region of interest (e.g. the 6×6×2 m office)
    # What the synthetic world fills in: the rig and its true poses (ground_truth_grid's default).
    rig: object | None = None
    poses: tuple[np.ndarray, ...] = ()
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        p = self.prims
        if p.ndim != 2 or p.shape[1] != K.NCOL or not np.isfinite(p).all():
            raise ValueError(f"primitive table must be a finite (n, {K.NCOL}) array")
        cyl = p[:, K.KIND] == K.CYLINDER
        if cyl.any():
            axis = p[cyl][:, [K.R00 + 2, K.R00 + 5, K.R00 + 8]]
            if not np.allclose(np.abs(axis[:, 2]), 1.0, atol=1e-9):
                raise ValueError("cylinders must be upright (their axis along world z)")
        aabb = _prim_aabb(p)
        glo = np.array([aabb[s:e, :3].min(axis=0) for _, s, e in self.groups]).reshape(-1, 3)
        ghi = np.array([aabb[s:e, 3:].max(axis=0) for _, s, e in self.groups]).reshape(-1, 3)
        self._cache.update(
            aabb=aabb,
            glo=glo - 1e-9,
            ghi=ghi + 1e-9,
            gstart=np.array([s for _, s, _ in self.groups], dtype=np.int64),
            gend=np.array([e for _, _, e in self.groups], dtype=np.int64),
        )

    # ------------------------------------------------------------------ objects
    @property
    def group_names(self) -> list[str]:
        return [g for g, _, _ in self.groups]

    def group_rows(self, name: str) -> tuple[int, int]:
        for g, s, e in self.groups:
            if g == name:
                return s, e
        raise KeyError(
            f"scene {self.name!r} has no object {name!r} (has: {', '.join(self.group_names)})"
        )

    def object_bounds(self, name: str) -> np.ndarray:
        """(2, 3) world bounding box lo, hi of an object."""
        s, e = self.group_rows(name)
        aabb = self._cache["aabb"][s:e]
        return np.stack([aabb[:, :3].min(axis=0), aabb[:, 3:].max(axis=0)])

    def moved(self, name: str, T_new_old: np.ndarray) -> Scene:
        """A copy with object `name` moved by the rigid transform T_new_old (world frame);
        upright cylinders stay upright only under rotations about z."""
        s, e = self.group_rows(name)
        p = self.prims.copy()
        R = T_new_old[:3, :3]
        t = T_new_old[:3, 3]
        for i in range(s, e):
            p[i, K.CX : K.CZ + 1] = R @ p[i, K.CX : K.CZ + 1] + t
            Ri = p[i, K.R00 : K.R00 + 9].reshape(3, 3)
            if p[i, K.KIND] == K.BOX:
                p[i, K.R00 : K.R00 + 9] = (R @ Ri).reshape(9)
        return Scene(
            p,
            self.groups,
            self.labels,
            self.lights,
            self.ambient,
            self.name,
            self.bounds,
            self.rig,
            self.poses,
        )

    def with_views(self, rig, poses) -> Scene:
        return Scene(
            self.prims,
            self.groups,
            self.labels,
            self.lights,
            self.ambient,
            self.name,
            self.bounds,
            rig,
            tuple(poses),
        )

    # ------------------------------------------------------------------ rendering
    def _rays(self, camera: CameraModel):
        return _camera_rays(camera)

    def render(self, T_world_cam: np.ndarray, camera: CameraModel, shade: bool = True):
        """Cast a ray through every pixel: (z-depth float32 NaN = no hit, radiance float32, primitive id int32)."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if not geometry.is_rigid(T, 1e-6):
            raise ValueError("T_world_cam must be a rigid 4×4 transform")
        rays, ok = self._rays(camera)
        c = self._cache
        return K.render(
            np.ascontiguousarray(T[:3, 3]),
            np.ascontiguousarray(T[:3, :3]),
            rays,
            ok,
            self.prims,
            c["glo"],
            c["ghi"],
            c["gstart"],
            c["gend"],
            self.lights,
            self.ambient,
            1.0 / camera.fx,
            bool(shade),
        )

    # ------------------------------------------------------------------ ground truth
    def occupied(self, origin, cell_size: float | None = None, dims=None) -> np.ndarray:
        """Cells (nx, ny, nz) that some surface passes through, exactly from the primitives.
        `origin` may also be a GridSpec-like object (origin, cell_size, dims attributes)."""
        origin, cell_size, dims = _check_grid(origin, cell_size, dims)
        return K.occupied_cells(self.prims, self._cache["aabb"], origin, cell_size, dims)

    def truth_views(self, rig, poses, scale: float = 0.5) -> TruthViews:
        """The first-surface depth of the left and right rectified cameras of every rig pose
        (rendered at scale x the image size): what ground_truth_grid's visibility reads. Made once,
        they serve any number of grids (a big scene's truth is built tile by tile)."""
        cams = []
        for which, T_rig_cam in (("left", rig.T_rig_left), ("right", rig.T_rig_right)):
            cams.append((rig.rectified_camera(which).scaled(scale), T_rig_cam))
        n = len(poses) * 2
        H, W = cams[0][0].height, cams[0][0].width
        Rcw = np.empty((n, 3, 3))
        tcw = np.empty((n, 3))
        intr = np.empty((n, 4))
        depth = np.empty((n, H, W), dtype=np.float32)
        centres = np.empty((n, 3))
        k = 0
        for T_world_rig in poses:
            for cam, T_rig_cam in cams:
                T_world_cam = np.asarray(T_world_rig) @ T_rig_cam
                z, _, _ = self.render(T_world_cam, cam, shade=False)
                T_cam_world = geometry.invert(T_world_cam)
                Rcw[k], tcw[k] = T_cam_world[:3, :3], T_cam_world[:3, 3]
                intr[k] = (cam.fx, cam.fy, cam.cx, cam.cy)
                depth[k] = z
                centres[k] = T_world_cam[:3, 3]
                k += 1
        return TruthViews(Rcw, tcw, intr, depth, centres)

    def ground_truth_grid(
        self, origin, cell_size: float, dims, poses=None, rig=None, scale: float = 0.5,
        *, views: TruthViews | None = None, max_depth_m: float = math.inf,
    ):  # fmt: skip
        """(occupied, free, visible) bool arrays of shape dims for the grid whose cell (0,0,0) has its
        corner at origin (or of the GridSpec-like object passed as `origin`).

        occupied: cells a surface passes through (all geometry, seen or not); visible: cells whose
        centre is in the image of at least one camera (left and right of every pose in `poses`,
        default the scene's true rig poses) and not hidden behind the first surface by more than
        half a cell diagonal; free: visible, not occupied, and in front of that surface by more
        than the margin. Visibility uses the rig's rectified pinhole cameras rendered at `scale`
        × the image size, or the `views` given (truth_views), and only cells at most max_depth_m
        in front of a camera (default: any depth).
        """
        origin, cell_size, dims = _check_grid(origin, cell_size, dims)
        rig = rig if rig is not None else self.rig
        poses = self.poses if poses is None else poses
        occ = self.occupied(origin, cell_size, dims)
        if views is not None and len(views) == 0:
            z = np.zeros(tuple(dims), dtype=bool)
            return occ, z, z.copy()
        if views is None and (rig is None or len(poses) == 0):
            z = np.zeros(tuple(dims), dtype=bool)
            return occ, z, z.copy()
        if views is None:
            views = self.truth_views(rig, poses, scale)
        if not (max_depth_m > 0):
            raise ValueError(
                f"max_depth_m must be a positive number of metres, got {max_depth_m!r}"
            )
        visible, free = K.seen_cells(
            origin, cell_size, dims, views.R_cam_world, views.t_cam_world, views.intrinsics,
            views.depth, float(max_depth_m),
        )  # fmt: skip
        free &= ~occ
        return occ, free, visible

    def cell_centers_of(self, mask: np.ndarray, origin, cell_size: float) -> np.ndarray:
        idx = np.argwhere(mask)
        return np.asarray(origin, dtype=np.float64) + (idx + 0.5) * float(cell_size)


@dataclass(frozen=True, eq=False)
class TruthViews:
    """Cameras and their first-surface depth maps (Scene.truth_views): per camera its
    T_cam_world rotation and translation, fx, fy, cx, cy, depth (H, W) and centre in world."""

    R_cam_world: np.ndarray  # (n, 3, 3)
    t_cam_world: np.ndarray  # (n, 3)
    intrinsics: np.ndarray  # (n, 4)
    depth: np.ndarray  # (n, H, W) float32, NaN = no surface
    centres: np.ndarray  # (n, 3)

    def __len__(self) -> int:
        return len(self.centres)

    def subset(self, index) -> TruthViews:
        i = np.asarray(index, dtype=np.int64)
        return TruthViews(np.ascontiguousarray(self.R_cam_world[i]),
                          np.ascontiguousarray(self.t_cam_world[i]),
                          np.ascontiguousarray(self.intrinsics[i]),
                          np.ascontiguousarray(self.depth[i]), self.centres[i])  # fmt: skip


@functools.lru_cache(maxsize=16)
def _camera_rays(camera: CameraModel):
    """Unit rays of every pixel of a camera (shared by every scene; read-only)."""
    rays, ok = camera.pixel_rays()
    rays = np.ascontiguousarray(np.nan_to_num(rays))
    rays.flags.writeable = False
    ok.flags.writeable = False
    return rays, ok


def _check_grid(origin, cell_size, dims):
    if (
        cell_size is None
        and dims is None
        and hasattr(origin, "cell_size")
        and hasattr(origin, "dims")
    ):
        origin, cell_size, dims = origin.origin, origin.cell_size, origin.dims
    if cell_size is None or dims is None:
        raise ValueError("give a grid as (origin, cell_size, dims) or as one GridSpec")
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(f"grid origin must be 3 finite numbers, got {origin}")
    cell_size = float(cell_size)
    if not (math.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell size must be positive, got {cell_size}")
    dims = np.asarray(dims, dtype=np.int64).reshape(-1)
    if dims.shape != (3,) or (dims <= 0).any():
        raise ValueError(f"grid dims must be 3 positive integers, got {dims}")
    if int(np.prod(dims)) > 512**3:
        raise ValueError(f"grid of {tuple(dims)} cells is larger than 512^3")
    return origin, cell_size, dims
