"""flatfish: calibration of (fish-eye) cameras from one image of a square spot pattern.

After Moravec 1996. For each camera: the spot image, an aim point on the pattern (in spot
spacings from the centre spot), the lens-to-pattern distance and the desired rectified field of
view. Stages, each kept in the result for the trace:

1. the spot operator over a ladder of radii, and the catalogue of its local maxima (spots.py);
2. the centre spot: the spot closest to four others relative to its size (the half-grid spot);
3. grid linking outward from the centre spot, predicting each next spot from the previous steps
   (their size and direction), which follows the strong scale and orientation changes at the
   edges of wide-angle images; spot coordinates: centre [0, 0], its lower-right neighbour
   [0.5, 0.5], the one below that [0.5, 1.5] (x right, y down, in spacings);
4. the optical axis OA and the aspect ratio that minimise the scatter of pixel radius against
   spot radius over all spots (a coarse search, then a local least-squares refinement); the
   spot coordinates of OA come from interpolating the linked grid; the curve is the radial
   distortion, a least-squares polynomial (no constant term);
5. roll: the least-squares rotation between the pattern and the pixel axes;
6. a final joint least-squares polish of all of them on the 2D spot positions (beyond the
   report), which also fits the pattern plane's tilt when a chi-square test says the data show
   one (the report's set-up is perpendicular; a 1° tilt would move its optical axis ~6 px);
7. the rectification: a pinhole view through the aim point, rows along the pattern rows, the
   requested field of view across the width.

The aim-point view direction absorbs small azimuth and elevation errors of the camera.

The lens model is geometry.CameraModel "flatfish": with r = fx · tan(theta) the ideal pinhole radius,
the pixel radius is sum_i c_i r^i, c_1 = 1; vertical offsets scale by the aspect fy / fx.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from stereogrid import geometry
from stereogrid.calibrate import _kernels as K
from stereogrid.calibrate.errors import CalibrationError
from stereogrid.calibrate.spots import SpotCatalogue, Spotness, SpotParams, catalogue
from stereogrid.geometry import CameraModel, pinhole

if TYPE_CHECKING:
    from stereogrid.calibrate.calibration import Calibration


@dataclass(frozen=True)
class FlatfishParams:
    spots: SpotParams = field(default_factory=SpotParams)
    min_spacings: int = 15  # the pattern is 15 to 35 spot spacings wide (program parameters)
    max_spacings: int = 35
    min_linked_fraction: float = 0.5  # of the catalogued spots, else linking failed
    link_tolerance: float = 0.3  # of the local spacing
    degree: int = 9  # radial polynomial degree
    oa_search_px: float = 0.12  # coarse optical-axis search half-width, fraction of the width
    polish: bool = True  # the joint 2D least-squares step
    tilt: bool = True  # the polish also fits the pattern's tilt (needs distance and spacing)
    # the set-up is "as perpendicular as possible": a Gaussian prior on the tilt (degrees) against
    # spot-centre noise (px) keeps narrow lenses, where tilt and optical axis trade off, well posed
    tilt_prior_deg: float = 2.0
    spot_noise_px: float = 0.02
    ideal_centroids: bool = True  # re-centroid each spot in the model's flat pattern plane
    centre_ratio: float = 0.82  # centre spot: its neighbours' distance / their own spacing (1/√2)


@dataclass
class SpotGrid:
    """Linked spots: pixel positions and spot coordinates (spacings), centre spot first."""

    px: np.ndarray  # (N, 2)
    coords: np.ndarray  # (N, 2)
    catalogue_index: np.ndarray  # (N,) index into the catalogue
    extent: tuple[int, int]  # linked spacings across x and y


@dataclass
class RadialFit:
    axis: tuple[float, float]  # optical axis, pixels
    aspect: float  # vertical / horizontal pixel spacing
    axis_coords: tuple[float, float]  # spot coordinates of the optical axis
    coeffs: np.ndarray  # pixel radius = sum_i coeffs[i-1] * rho^i, rho in spacings
    roll_rad: float
    scatter_rms_px: float  # rms pixel-radius residual about the polynomial
    residual_rms_px: float  # rms 2D residual of the full model
    rho_max: float  # largest spot radius used, spacings
    # tilt of the pattern plane about the camera x and y axes at the optical axis's foot, radians
    # (0, 0: perpendicular, the report's set-up); k: lens-to-pattern distance in spot spacings
    tilt: tuple[float, float] = (0.0, 0.0)
    k: float = 0.0

    def spot_radius(self, coords: np.ndarray) -> np.ndarray:
        """The ideal (pinhole) radius of spot coordinates, in spacings at the pattern distance."""
        xi = _ideal(
            np.asarray(coords, dtype=np.float64), self.axis_coords, self.roll_rad, self.tilt, self.k
        )
        return np.hypot(xi[:, 0], xi[:, 1])

    def radius_px(self, rho: np.ndarray) -> np.ndarray:
        rho = np.asarray(rho, dtype=np.float64)
        return sum(c * rho ** (i + 1) for i, c in enumerate(self.coeffs))

    def predict(self, coords: np.ndarray) -> np.ndarray:
        """Pixel positions of spot coordinates under the model."""
        return _predict(
            np.asarray(coords, dtype=np.float64),
            self.axis,
            self.aspect,
            self.axis_coords,
            self.roll_rad,
            self.coeffs,
            self.tilt,
            self.k,
        )


@dataclass
class FlatfishCamera:
    """One camera's flatfish result: the lens model and everything the trace shows."""

    model: CameraModel  # raw lens, "flatfish"
    R_rect: np.ndarray  # raw camera frame → rectified frame
    rectified: CameraModel  # the rectified pinhole view
    aim: tuple[float, float]  # spot coordinates at the rectified image centre
    distance_m: float
    spacing_m: float
    fit: RadialFit
    grid: SpotGrid
    catalogue: SpotCatalogue
    spotness: Spotness
    centre_index: int  # catalogue index of the centre spot
    random_scatter: tuple[np.ndarray, np.ndarray, float]  # (rho, R, rms) about the centre spot
    optimum_scatter: tuple[np.ndarray, np.ndarray, float]  # (rho, R, rms) about OA
    image_size: tuple[int, int]  # (width, height)

    @property
    def T_target_camera(self) -> np.ndarray:
        """The raw camera pose in the pattern frame (origin at the centre spot, metres)."""
        return camera_pose(self.fit, self.distance_m, self.spacing_m)


# ------------------------------------------------------------------------------ model


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def _tilt_matrix(tilt) -> np.ndarray:
    ax, ay = tilt
    return geometry.rot_y(ay) @ geometry.rot_x(ax)


def _ideal(coords, axis_coords, roll, tilt=(0.0, 0.0), k=0.0):
    """Ideal pinhole image coordinates of spot coordinates, scaled to spacings at the pattern
    distance: R(roll) (S - S_axis) for a perpendicular pattern; through the plane's tilt otherwise."""
    d = (coords - np.asarray(axis_coords)) @ _rot(roll).T
    if k <= 0 or (tilt[0] == 0.0 and tilt[1] == 0.0):
        return d
    Q = np.concatenate([d, np.zeros((len(d), 1))], axis=1) @ _tilt_matrix(tilt).T
    z = Q[:, 2] + k
    return k * Q[:, :2] / z[:, None]


def _predict(coords, axis, aspect, axis_coords, roll, coeffs, tilt=(0.0, 0.0), k=0.0):
    xi = _ideal(coords, axis_coords, roll, tilt, k)
    rho = np.hypot(xi[:, 0], xi[:, 1])
    R = np.zeros_like(rho)
    for c in reversed(coeffs):
        R = (R + c) * rho
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(rho[:, None] > 1e-12, xi / np.where(rho > 1e-12, rho, 1.0)[:, None], 0.0)
    v = v * R[:, None]
    return np.stack([axis[0] + v[:, 0], axis[1] + aspect * v[:, 1]], axis=1)


def camera_pose(fit: RadialFit, distance_m: float, spacing_m: float) -> np.ndarray:
    """T_target_camera: the camera in the pattern frame (z away from the camera).

    Camera coordinates of the pattern point with spot coordinates S are
    Rt (spacing · R(roll) (S - S_axis), 0) + (0, 0, distance), Rt the plane's tilt.
    """
    R2 = _rot(fit.roll_rad)
    R = np.eye(3)
    R[:2, :2] = R2  # camera = R (target - centre)
    R = _tilt_matrix(fit.tilt) @ R
    a = np.array([*fit.axis_coords, 0.0]) * spacing_m
    T_cam_target = geometry.transform(R, -R @ a + np.array([0, 0, distance_m]))
    return geometry.invert(T_cam_target)


# ------------------------------------------------------------------------------ centre spot


def find_centre(cat: SpotCatalogue, params: FlatfishParams) -> int:
    """Index of the half-grid centre spot: the one closest to four others relative to its size."""
    n = len(cat)
    if n < 9:
        raise CalibrationError(
            f"found {n} spots; a flatfish pattern shows at least {params.min_spacings}² "
            "(is this a spot pattern, and are the spot radii within the operator's range?)"
        )
    tree = cKDTree(cat.xy)
    d, idx = tree.query(cat.xy, k=5)
    # the report's criterion ranks the candidates: closest to four others relative to spot size
    ratio = d[:, 4] / np.maximum(cat.radius, 0.5)
    med = float(np.median(ratio))
    order = np.argsort(ratio)
    for i in order[:8]:
        # the check: its four neighbours sit at about 1/sqrt(2) of their own grid spacing, in four
        # different diagonal directions, about equally far
        own = np.median(d[idx[i, 1:], 4])
        local = d[i, 1:].mean() / max(own, 1e-9)
        v = cat.xy[idx[i, 1:]] - cat.xy[i]
        ang = np.sort(np.mod(np.degrees(np.arctan2(v[:, 1], v[:, 0])), 360.0))
        gaps = np.diff(np.concatenate([ang, ang[:1] + 360.0]))
        if (
            local < params.centre_ratio
            and np.all(np.abs(gaps - 90.0) < 30.0)
            and d[i, 4] < 1.35 * d[i, 1]
        ):
            return int(i)
    raise CalibrationError(
        f"found {n} spots but no centre spot (no spot has four neighbours clearly closer than "
        f"the grid spacing; best 4th-neighbour distance / radius {ratio[order[0]]:.2f}, median {med:.2f})"
    )


# ------------------------------------------------------------------------------ grid linking


def link_grid(cat: SpotCatalogue, centre: int, params: FlatfishParams) -> SpotGrid:
    """Link the catalogue into a grid, outward from the centre spot, adapting the expected step."""
    xy = cat.xy
    tree = cKDTree(xy)
    d, idx = tree.query(xy[centre], k=5)
    nb = idx[1:]
    v = xy[nb] - xy[centre]
    ang = np.degrees(np.arctan2(v[:, 1], v[:, 0]))  # y down: +45° is lower right
    # assign each neighbour the diagonal it is closest to, after removing the common roll
    targets = np.array([45.0, 135.0, -135.0, -45.0])
    lattice_of = {45.0: (0, 0), 135.0: (-1, 0), -135.0: (-1, -1), -45.0: (0, -1)}
    off = (
        np.degrees(
            np.angle(np.mean(np.exp(1j * np.radians(4 * (ang - 45.0)))))  # roll, mod 90°
        )
        / 4.0
    )
    where: dict[tuple[int, int], int] = {}
    owner = np.full(len(xy), -1, dtype=np.int64)
    for k, a in zip(nb, ang, strict=True):
        t = targets[np.argmin(np.abs(((a - off) - targets + 180) % 360 - 180))]
        ij = lattice_of[float(t)]
        if ij in where:
            raise CalibrationError(
                "the four spots around the centre spot are not in four diagonal directions"
            )
        where[ij] = int(k)
        owner[k] = 1
    owner[centre] = 1
    pos = {ij: xy[k] for ij, k in where.items()}
    spacing0 = float(np.mean(d[1:])) * math.sqrt(2.0)
    steps = ((1, 0), (-1, 0), (0, 1), (0, -1))

    def predict(ij):
        preds = []
        i, j = ij
        for di, dj in steps:
            a = (i - di, j - dj)
            b = (i - 2 * di, j - 2 * dj)
            c = (i - 3 * di, j - 3 * dj)
            if a in pos and b in pos and c in pos:
                preds.append(3 * pos[a] - 3 * pos[b] + pos[c])
            elif a in pos and b in pos:
                preds.append(2 * pos[a] - pos[b])
        for di, dj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            a, b, c = (i - di, j), (i, j - dj), (i - di, j - dj)
            if a in pos and b in pos and c in pos:
                preds.append(pos[a] + pos[b] - pos[c])
        if not preds:
            for di, dj in steps:
                a = (i - di, j - dj)
                if a in pos:
                    # one step from a neighbour, along its measured perpendicular step turned 90°
                    step = None
                    for ei, ej in steps:
                        if (ei, ej) in ((di, dj), (-di, -dj)):
                            continue
                        e = (a[0] + ei, a[1] + ej)
                        if e in pos:
                            w = pos[e] - pos[a]
                            # turn (ei, ej) onto (di, dj)
                            cross = ei * dj - ej * di
                            step = np.array([-w[1], w[0]]) * cross
                            break
                    if step is None:
                        step = np.array([di, dj], dtype=np.float64) * spacing0
                    preds.append(pos[a] + step)
        if not preds:
            return None, None
        p = np.median(np.array(preds), axis=0)
        # local spacing: the nearest linked neighbour distances
        ds = [
            np.linalg.norm(pos[(i - di, j - dj)] - p) for di, dj in steps if (i - di, j - dj) in pos
        ]
        return p, (min(ds) if ds else spacing0)

    import heapq

    heap: list = []
    seen = set(pos)

    def push_neighbours(ij):
        for di, dj in steps:
            nij = (ij[0] + di, ij[1] + dj)
            if nij not in seen:
                seen.add(nij)
                heapq.heappush(heap, (abs(nij[0] + 0.5) + abs(nij[1] + 0.5), nij))

    for ij in list(pos):
        push_neighbours(ij)
    retry: dict[tuple[int, int], int] = {}
    while heap:
        _, ij = heapq.heappop(heap)
        p, spacing = predict(ij)
        if p is None:
            continue
        dist, k = tree.query(p, k=1)
        if dist > params.link_tolerance * spacing or owner[k] >= 0:
            # maybe a later, better-informed prediction finds it: retry once more neighbours exist
            if retry.get(ij, 0) < 2:
                retry[ij] = retry.get(ij, 0) + 1
                seen.discard(ij)
            continue
        owner[k] = 1
        pos[ij] = xy[k]
        where[ij] = int(k)
        push_neighbours(ij)
        for di, dj in steps:  # neighbours that failed before may now be predictable
            nij = (ij[0] + di, ij[1] + dj)
            if nij not in pos and nij not in seen:
                seen.add(nij)
                heapq.heappush(heap, (abs(nij[0] + 0.5) + abs(nij[1] + 0.5), nij))

    ijs = np.array(list(where), dtype=np.int64)
    nx = int(ijs[:, 0].max() - ijs[:, 0].min())
    ny = int(ijs[:, 1].max() - ijs[:, 1].min())
    frac = (len(where) + 1) / len(cat)
    if max(nx, ny) < params.min_spacings or frac < params.min_linked_fraction:
        raise CalibrationError(
            f"grid linking stopped at {nx} × {ny}; expected {params.min_spacings} to "
            f"{params.max_spacings} spacings ({len(where) + 1} of {len(cat)} spots linked)"
        )
    keys = sorted(where)
    px = np.concatenate([xy[centre][None], np.array([xy[where[k]] for k in keys])])
    coords = np.concatenate([np.zeros((1, 2)), np.array(keys, dtype=np.float64) + 0.5])
    cidx = np.array([centre] + [where[k] for k in keys], dtype=np.int64)
    return SpotGrid(px, coords, cidx, (nx, ny))


# ------------------------------------------------------------------------------ interpolation


def spot_coords_at(grid: SpotGrid, q: np.ndarray, k: int = 16) -> np.ndarray:
    """Spot coordinates of pixel positions q (M, 2): a local quadratic fit to the nearest spots."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    regular = grid.coords[1:]
    pix = grid.px[1:]
    tree = cKDTree(pix)
    k = min(k, len(pix))
    _, idx = tree.query(q, k=k)
    out = np.empty_like(q)
    for m in range(len(q)):
        P = pix[idx[m]] - q[m]
        scale = max(float(np.abs(P).max()), 1.0)
        x, y = P[:, 0] / scale, P[:, 1] / scale
        A = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)
        sol, *_ = np.linalg.lstsq(A, regular[idx[m]], rcond=None)
        out[m] = sol[0]
    return out


# ------------------------------------------------------------------------------ radial fit


def _design(rho: np.ndarray, degree: int, rho_scale: float) -> np.ndarray:
    t = rho / rho_scale
    return np.stack([t ** (i + 1) for i in range(degree)], axis=1)


def scatter(
    px: np.ndarray, coords: np.ndarray, axis, aspect: float, axis_coords, degree: int
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, float]:
    """(rho, R, rms, coeffs in rho, rho_scale): pixel radius R about `axis` (aspect-corrected)
    against spot radius rho about `axis_coords`, and its least-squares polynomial."""
    d = px - np.asarray(axis)
    R = np.hypot(d[:, 0], d[:, 1] / aspect)
    e = coords - np.asarray(axis_coords)
    rho = np.hypot(e[:, 0], e[:, 1])
    scale = max(float(rho.max()), 1e-6)
    A = _design(rho, degree, scale)
    sol, *_ = np.linalg.lstsq(A, R, rcond=None)
    res = R - A @ sol
    coeffs = sol / scale ** np.arange(1, degree + 1)
    return rho, R, float(np.sqrt(np.mean(res**2))), coeffs, scale


def fit_radial(
    grid: SpotGrid,
    width: int,
    height: int,
    params: FlatfishParams,
    start: RadialFit | None = None,
    k: float = 0.0,
) -> RadialFit:
    """Optical axis, aspect, radial polynomial and roll, by the report's scatter criterion, then
    (optionally) the joint 2D polish. With `start`, the coarse search is skipped."""
    px, coords = grid.px[1:], grid.coords[1:]  # the centre spot is not on the regular lattice
    deg = min(params.degree, max(2, len(px) // 10))
    if start is not None and params.polish:
        fit = _polish_select(start, px, coords, k, params)
        res = fit.predict(coords) - px
        fit.residual_rms_px = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
        return fit

    # coarse search around the image centre
    cx0, cy0 = (width - 1) / 2.0, (height - 1) / 2.0
    half = params.oa_search_px * width
    best = (math.inf, cx0, cy0)
    for step in (half / 6.0, half / 30.0) if start is None else ():
        xs = best[1] + np.arange(-6, 7) * step
        ys = best[2] + np.arange(-6, 7) * step
        qs = np.array([(x, y) for y in ys for x in xs])
        S0s = spot_coords_at(grid, qs)
        for q, S0 in zip(qs, S0s, strict=True):
            r = scatter(px, coords, q, 1.0, S0, deg)[2]
            if r < best[0]:
                best = (r, q[0], q[1])
    # local refinement of (OA, aspect, S0) on the radius residuals
    if start is None:
        S0 = spot_coords_at(grid, np.array([[best[1], best[2]]]))[0]
        x0 = np.array([best[1], best[2], 0.0, S0[0], S0[1]])
    else:
        S0 = np.asarray(start.axis_coords)
        x0 = np.array([*start.axis, math.log(start.aspect), *start.axis_coords])

    def radial_res(p):
        q, aspect, S = p[:2], math.exp(p[2]), p[3:5]
        d = px - q
        R = np.hypot(d[:, 0], d[:, 1] / aspect)
        e = coords - S
        rho = np.hypot(e[:, 0], e[:, 1])
        A = _design(rho, deg, scale0)
        sol, *_ = np.linalg.lstsq(A, R, rcond=None)
        return R - A @ sol

    scale0 = float(np.hypot(*(coords - S0).T).max())
    sol = least_squares(radial_res, x0, method="lm", x_scale=[1.0, 1.0, 1e-3, 0.02, 0.02])
    q = sol.x[:2]
    aspect = math.exp(sol.x[2])
    S0 = sol.x[3:5]
    rho, _, rms, coeffs, _ = scatter(px, coords, q, aspect, S0, deg)
    # roll: the rotation taking pattern directions onto (aspect-corrected) pixel directions
    d = px - q
    d[:, 1] /= aspect
    e = coords - S0
    dot = np.sum(d * e, axis=1)
    cross = e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0]
    roll = math.atan2(float(cross.sum()), float(dot.sum()))
    fit = RadialFit(
        (float(q[0]), float(q[1])),
        aspect,
        (float(S0[0]), float(S0[1])),
        coeffs,
        roll,
        rms,
        math.nan,
        float(rho.max()),
    )
    if params.polish:
        fit = _polish_select(fit, px, coords, k, params)
    res = fit.predict(coords) - px
    fit.residual_rms_px = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    return fit


def _prior(params: FlatfishParams) -> tuple[float, float]:
    return math.radians(params.tilt_prior_deg), params.spot_noise_px


def _rss(fit: RadialFit, px: np.ndarray, coords: np.ndarray) -> float:
    return float(np.sum((fit.predict(coords) - px) ** 2))


def _polish_select(start: RadialFit, px, coords, k: float, params: FlatfishParams) -> RadialFit:
    """The polish without tilt, and with it when the data call for it: the tilted model is kept
    only when it lowers the residual significantly (a chi-square test on its two extra
    parameters, p < 0.001). For narrow lenses a tiny tilt and an optical-axis shift are nearly the
    same thing; then the perpendicular set-up of the report is kept and the axis stays well posed."""
    flat_start = RadialFit(
        start.axis,
        start.aspect,
        start.axis_coords,
        start.coeffs,
        start.roll_rad,
        start.scatter_rms_px,
        start.residual_rms_px,
        start.rho_max,
    )
    flat = polish(flat_start, px, coords, 0.0)
    if not (params.tilt and k > 0):
        return flat
    tilted = polish(start if start.k > 0 else flat, px, coords, k, *_prior(params))
    rss0, rss1 = _rss(flat, px, coords), _rss(tilted, px, coords)
    dof = max(px.size - (8 + len(start.coeffs)), 1)
    sigma2 = max(rss1 / dof, 1e-12)
    return tilted if (rss0 - rss1) / sigma2 > 13.8 else flat


def polish(
    fit: RadialFit,
    px: np.ndarray,
    coords: np.ndarray,
    k: float = 0.0,
    tilt_prior_rad: float = math.radians(2.0),
    noise_px: float = 0.02,
) -> RadialFit:
    """Joint least squares of every parameter on the 2D spot positions; with k (the distance in
    spacings) > 0 the pattern's tilt about the camera x and y axes is fitted too."""
    deg = len(fit.coeffs)
    scale = max(fit.rho_max, 1e-6)
    a0 = fit.coeffs * scale ** np.arange(1, deg + 1)
    powers = scale ** np.arange(1, deg + 1)
    ntilt = 2 if k > 0 else 0

    def unpack(p):
        tilt = (p[6], p[7]) if ntilt else (0.0, 0.0)
        return (p[0], p[1]), math.exp(p[2]), (p[3], p[4]), p[5], p[6 + ntilt :] / powers, tilt

    def res(p):
        axis, aspect, S0, roll, coeffs, tilt = unpack(p)
        r = (_predict(coords, axis, aspect, S0, roll, coeffs, tilt, k) - px).ravel()
        if ntilt:
            r = np.concatenate([r, np.asarray(tilt) / tilt_prior_rad * noise_px])
        return r

    x0 = np.concatenate(
        [
            [fit.axis[0], fit.axis[1], math.log(fit.aspect)],
            fit.axis_coords,
            [fit.roll_rad],
            list(fit.tilt)[:ntilt],
            a0,
        ]
    )
    sol = least_squares(res, x0, method="lm")
    axis, aspect, S0, roll, coeffs, tilt = unpack(sol.x)
    out = RadialFit(
        (float(axis[0]), float(axis[1])),
        float(aspect),
        (float(S0[0]), float(S0[1])),
        np.asarray(coeffs),
        float(roll),
        math.nan,
        math.nan,
        math.nan,
        (float(tilt[0]), float(tilt[1])),
        float(k),
    )
    d = px - np.asarray(axis)
    R = np.hypot(d[:, 0], d[:, 1] / aspect)
    rho = out.spot_radius(coords)
    out.scatter_rms_px = float(np.sqrt(np.mean((R - out.radius_px(rho)) ** 2)))
    out.rho_max = float(rho.max())
    return out


# ------------------------------------------------------------------------------ ideal centroids


def ideal_centroids(
    image: np.ndarray, grid: SpotGrid, fit: RadialFit, radius_frac: float = 0.42
) -> np.ndarray:
    """Spot centres re-measured in the model's flat pattern plane.

    A round spot seen through a fish-eye lens is not round; its pixel centroid lies off the image
    of its centre. Mapped into the pattern plane through the current model the spot is round
    again (and any small model error is locally affine, which keeps centroids), so its centroid
    there, mapped back, is the image of the centre. Returns (N, 2) pixels (NaN where unusable).
    """
    img = np.asarray(image, dtype=np.float64)
    H, W = img.shape
    out = np.full_like(grid.px, np.nan)
    # the pattern coordinates of every pixel, and each pixel's area in the pattern plane
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    SX, SY = pattern_coords(fit, u, v)
    GXX, GXY = np.gradient(SX, axis=1), np.gradient(SX, axis=0)
    GYX, GYY = np.gradient(SY, axis=1), np.gradient(SY, axis=0)
    AREA = np.abs(GXX * GYY - GXY * GYX)
    circle = 0.5 * np.stack(
        [np.cos(np.linspace(0, 2 * np.pi, 16)), np.sin(np.linspace(0, 2 * np.pi, 16))], axis=1
    )
    for n, S in enumerate(grid.coords):
        # the pixel window covering the pattern disc |S' - S| < 0.5 spacing
        rp = fit.predict(S + circle)
        x0, y0 = np.floor(rp.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(rp.max(axis=0)).astype(int) + 1
        if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
            continue
        Sx, Sy = SX[y0 : y1 + 1, x0 : x1 + 1], SY[y0 : y1 + 1, x0 : x1 + 1]
        dist = np.hypot(Sx - S[0], Sy - S[1])
        inside = dist < radius_frac
        if inside.sum() < 4:
            continue
        patch = img[y0 : y1 + 1, x0 : x1 + 1]
        ann = (dist >= radius_frac) & (dist < 0.5)
        bg = float(np.median(patch[ann])) if ann.any() else float(patch.max())
        fg = float(np.percentile(patch[inside], 10))
        if bg - fg < 5:
            continue
        w = np.clip((bg - patch) / (bg - fg), 0.0, 1.0) * inside
        w = w * AREA[y0 : y1 + 1, x0 : x1 + 1]
        sw = w.sum()
        if sw <= 0:
            continue
        Sc = np.array([(w * Sx).sum() / sw, (w * Sy).sum() / sw])
        out[n] = fit.predict(Sc[None])[0]
    return out


def pattern_coords(fit: RadialFit, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel → spot coordinates under a RadialFit (Newton on the radial polynomial; NaN where
    the polynomial has no monotonic solution); through the plane's tilt when it has one."""
    u = np.ascontiguousarray(np.atleast_2d(u), dtype=np.float64)
    v = np.ascontiguousarray(np.atleast_2d(v), dtype=np.float64)
    coeffs = np.asarray(fit.coeffs, dtype=np.float64)
    tilted = fit.k > 0 and (fit.tilt[0] != 0.0 or fit.tilt[1] != 0.0)
    if not tilted:
        return K.radial_inverse(
            u,
            v,
            fit.axis[0],
            fit.axis[1],
            fit.aspect,
            coeffs,
            fit.roll_rad,
            fit.axis_coords[0],
            fit.axis_coords[1],
            30,
        )
    xx, xy = K.radial_inverse(u, v, fit.axis[0], fit.axis[1], fit.aspect, coeffs, 0.0, 0.0, 0.0, 30)
    # the ray (xi / k, 1) meets the tilted plane: target = Rt^T (lam ray - (0, 0, k))
    Rt = _tilt_matrix(fit.tilt)
    ray = np.stack([xx / fit.k, xy / fit.k, np.ones_like(xx)], axis=-1)
    d = ray @ Rt  # Rt^T ray
    o = -Rt.T @ np.array([0.0, 0.0, fit.k])
    lam = -o[2] / d[..., 2]
    qx = lam * d[..., 0] + o[0]
    qy = lam * d[..., 1] + o[1]
    c, s_ = math.cos(-fit.roll_rad), math.sin(-fit.roll_rad)
    return fit.axis_coords[0] + c * qx - s_ * qy, fit.axis_coords[1] + s_ * qx + c * qy


# ------------------------------------------------------------------------------ lens model


def lens_model(
    fit: RadialFit, width: int, height: int, distance_m: float, spacing_m: float
) -> CameraModel:
    """The flatfish CameraModel of a fit: fx from the paraxial slope, c_i from the polynomial."""
    a1 = float(fit.coeffs[0])
    if not a1 > 0:
        raise CalibrationError("the radial fit has a non-positive paraxial slope")
    k = distance_m / spacing_m  # spacings per unit tan(theta)
    fx = a1 * k
    c = np.array([fit.coeffs[i] / a1 ** (i + 1) for i in range(len(fit.coeffs))])
    max_angle = math.atan(fit.rho_max / k) * 1.02
    return CameraModel(
        width,
        height,
        fx,
        fx * fit.aspect,
        fit.axis[0],
        fit.axis[1],
        "flatfish",
        tuple(float(v) for v in c),
        roll=fit.roll_rad,
        max_angle_rad=min(max_angle, math.radians(89.0)),
    )


def aim_rotation(
    fit: RadialFit,
    aim: tuple[float, float],
    distance_m: float,
    spacing_m: float,
    x_dir: np.ndarray | None = None,
) -> np.ndarray:
    """R_rect (raw camera → rectified): z through the aim point, x along the pattern rows (or
    along x_dir, a camera-frame direction such as the baseline)."""
    R2 = _rot(fit.roll_rad)
    a = np.asarray(aim, dtype=np.float64) - np.asarray(fit.axis_coords)
    P = np.array([*(R2 @ a * spacing_m), distance_m])
    e1 = (
        np.array([*(R2 @ np.array([1.0, 0.0])), 0.0]) if x_dir is None else np.asarray(x_dir, float)
    )
    e1 = e1 / np.linalg.norm(e1)
    e3 = P / np.linalg.norm(P)
    e3 = e3 - e1 * (e1 @ e3)
    e3 /= np.linalg.norm(e3)
    e2 = np.cross(e3, e1)
    return np.stack([e1, e2, e3])


def rectified_pinhole(width: int, height: int, hfov_deg: float) -> CameraModel:
    """geometry.pinhole, with CalibrationError for a field of view it refuses."""
    try:
        return pinhole(width, height, hfov_deg)
    except ValueError as exc:
        raise CalibrationError(f"rectified {exc}") from None


# ------------------------------------------------------------------------------ the program


def _as_grey(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    if a.ndim != 2:
        raise CalibrationError(f"a spot image must be grey H×W (or RGB), got shape {a.shape}")
    return np.asarray(a, dtype=np.float64)


def calibrate_camera(
    image: np.ndarray,
    *,
    distance_m: float,
    spacing_m: float,
    hfov_deg: float,
    aim: tuple[float, float] = (0.0, 0.0),
    params: FlatfishParams | None = None,
) -> FlatfishCamera:
    """flatfish for one camera: the spot image, the lens-to-pattern distance, the pattern's spot
    spacing, the requested rectified field of view and the aim point (spot coordinates)."""
    params = params or FlatfishParams()
    for name, v in (("distance", distance_m), ("spot spacing", spacing_m)):
        if not (math.isfinite(v) and v > 0):
            raise CalibrationError(f"{name} must be a positive number of metres, got {v}")
    if not all(math.isfinite(a) for a in aim):
        raise CalibrationError(f"aim point {aim} is not finite")
    img = _as_grey(image)
    rectified_pinhole(img.shape[1], img.shape[0], hfov_deg)  # refuse a bad field of view first
    H, W = img.shape
    cat, sp = catalogue(img, params.spots)
    centre = find_centre(cat, params)
    grid = link_grid(cat, centre, params)
    k = distance_m / spacing_m
    fit = fit_radial(grid, W, H, params, k=k)
    if params.ideal_centroids:
        for _ in range(1):
            better = ideal_centroids(img, grid, fit)
            ok = np.isfinite(better[:, 0])
            if ok.sum() < 0.5 * len(ok):
                break
            refined = SpotGrid(better[ok], grid.coords[ok], grid.catalogue_index[ok], grid.extent)
            if not ok[0]:  # keep the centre spot first
                refined = SpotGrid(
                    np.concatenate([grid.px[:1], better[ok]]),
                    np.concatenate([grid.coords[:1], grid.coords[ok]]),
                    np.concatenate([grid.catalogue_index[:1], grid.catalogue_index[ok]]),
                    grid.extent,
                )
            fit = fit_radial(refined, W, H, params, start=fit, k=k)
            grid = refined
    model = lens_model(fit, W, H, distance_m, spacing_m)
    R_rect = aim_rotation(fit, aim, distance_m, spacing_m)
    rect = rectified_pinhole(W, H, hfov_deg)
    px, coords = grid.px[1:], grid.coords[1:]
    deg = len(fit.coeffs)
    c0 = grid.px[0]
    r_rho, r_R, r_rms, *_ = scatter(px, coords, c0, 1.0, spot_coords_at(grid, c0[None])[0], deg)
    o_rho = fit.spot_radius(coords)
    d = px - np.asarray(fit.axis)
    o_R = np.hypot(d[:, 0], d[:, 1] / fit.aspect)
    o_rms = float(np.sqrt(np.mean((o_R - fit.radius_px(o_rho)) ** 2)))
    return FlatfishCamera(
        model,
        R_rect,
        rect,
        (float(aim[0]), float(aim[1])),
        float(distance_m),
        float(spacing_m),
        fit,
        grid,
        cat,
        sp,
        centre,
        (r_rho, r_R, r_rms),
        (o_rho, o_R, o_rms),
        (W, H),
    )


# ------------------------------------------------------------------------------ rigs


def camera_details(ff: FlatfishCamera) -> dict:
    """What flatfish measured for one camera, for the calibration file."""
    f = ff.fit
    return {
        "image_size": list(ff.image_size),
        "distance_m": ff.distance_m,
        "spacing_m": ff.spacing_m,
        "aim_spacings": list(ff.aim),
        "optical_axis_px": list(f.axis),
        "optical_axis_spacings": list(f.axis_coords),
        "aspect": f.aspect,
        "roll_deg": math.degrees(f.roll_rad),
        "tilt_deg": [math.degrees(t) for t in f.tilt],
        "radial_px_per_spacing_powers": [float(c) for c in f.coeffs],
        "spots_catalogued": len(ff.catalogue),
        "spots_linked": len(ff.grid.px),
        "grid_extent_spacings": list(ff.grid.extent),
        "scatter_rms_px_random_centre": ff.random_scatter[2],
        "scatter_rms_px_optimum": ff.optimum_scatter[2],
        "residual_rms_px": f.residual_rms_px,
    }


def _quality(ff: FlatfishCamera, prefix: str) -> dict[str, float]:
    return {
        f"{prefix}scatter_rms_px": ff.fit.scatter_rms_px,
        f"{prefix}residual_rms_px": ff.fit.residual_rms_px,
        f"{prefix}spots": float(len(ff.grid.px)),
    }


def camera_calibration(ff: FlatfishCamera, rig_id: str = "camera") -> Calibration:
    """One flatfish camera as a Calibration (both sides the same camera, no baseline)."""
    from stereogrid.calibrate.calibration import Calibration
    from stereogrid.geometry import rig_from_rectification

    rig = rig_from_rectification(
        ff.model,
        ff.model,
        ff.R_rect,
        ff.R_rect,
        ff.rectified,
        0.0,
        rig_id=rig_id,
        method="flatfish",
    )
    return Calibration(
        rig, "flatfish", _quality(ff, ""), {"camera": camera_details(ff), "single_camera": True}
    )


def calibrate_rig(
    left_image: np.ndarray,
    right_image: np.ndarray,
    *,
    distance_m: float,
    spacing_m: float,
    hfov_deg: float,
    aim_left: tuple[float, float],
    aim_right: tuple[float, float],
    params: FlatfishParams | None = None,
    rig_id: str = "rig",
) -> tuple[Calibration, FlatfishCamera, FlatfishCamera]:
    """A stereo rig from one spot image per camera, the two aim points one baseline apart.

    Each rectified camera looks through its aim point with x along the line joining the aim
    points (the baseline), so the rectified rows align; baseline = spacing × aim separation.
    """
    from stereogrid.calibrate.calibration import Calibration
    from stereogrid.calibrate.errors import check_same_size
    from stereogrid.geometry import rig_from_rectification

    check_same_size([np.asarray(left_image), np.asarray(right_image)])
    b = np.asarray(aim_right, dtype=np.float64) - np.asarray(aim_left, dtype=np.float64)
    sep = float(np.hypot(*b))
    if not sep > 0:
        raise CalibrationError(
            f"the two aim points {tuple(aim_left)} and {tuple(aim_right)} coincide; for a stereo rig "
            "they lie one baseline apart"
        )
    cams = []
    for k, (img, aim) in enumerate(((left_image, aim_left), (right_image, aim_right))):
        try:
            cams.append(
                calibrate_camera(
                    img,
                    distance_m=distance_m,
                    spacing_m=spacing_m,
                    hfov_deg=hfov_deg,
                    aim=aim,
                    params=params,
                )
            )
        except CalibrationError as exc:
            raise CalibrationError(
                f"image {k + 1} ({'left' if k == 0 else 'right'}): {exc}"
            ) from None
    Rs = []
    for ff in cams:
        R2 = _rot(ff.fit.roll_rad)
        x_dir = _tilt_matrix(ff.fit.tilt) @ np.array([*(R2 @ (b / sep)), 0.0])
        Rs.append(aim_rotation(ff.fit, ff.aim, distance_m, spacing_m, x_dir=x_dir))
    L, R = cams
    rig = rig_from_rectification(
        L.model,
        R.model,
        Rs[0],
        Rs[1],
        L.rectified,
        spacing_m * sep,
        rig_id=rig_id,
        method="flatfish",
    )
    quality = {**_quality(L, "left_"), **_quality(R, "right_")}
    cal = Calibration(
        rig, "flatfish", quality, {"left": camera_details(L), "right": camera_details(R)}
    )
    return cal, L, R
