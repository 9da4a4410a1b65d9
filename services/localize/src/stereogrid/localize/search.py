"""Grid-to-grid registration: scores, the coarse-to-fine 3-DoF branch-and-bound search, the 6-DoF
refinement with its covariance, and the global (lost robot) search.

A pose T_world_rig places the local cloud (rig frame) in the map. The score of a pose is

    sum over occupied samples  w * (occ(T p) - lam * free(T p))
  + sum over free samples      w * (free(T p) - lam * occ(T p))

with the map's fields read by nearest cell (search) or trilinear interpolation (refinement, smooth
below one cell). Unknown map cells read 0 on both fields. Normalised scores divide by the total
weight: 1 is perfect agreement.

The search turns the prior about world z at the prior's position and shifts it in x and y:
T = Trans(t_prior + (dx, dy, 0)) Rz(yaw) R_prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stereogrid.geometry import check_rigid, rot_z, rotation_from_vector, rotation_vector
from stereogrid.localize import _kernels as K
from stereogrid.localize.cloud import LocalCloud
from stereogrid.localize.pyramid import MapPyramid


@dataclass(frozen=True)
class SearchConfig:
    lam: float = 0.5  # disagreement penalty (occupied in free space, free in occupied)
    max_occupied: int = 500  # samples the search uses (the refinement uses more)
    max_free: int = 300
    yaw_step_deg: float | None = None  # None: one cell at the 90th-percentile sample radius
    keep: int = 1  # best leaves kept (global mode keeps more)
    seed: int = 0
    # coarse to fine: a first branch and bound with leaves at coarse_level and a yaw step
    # coarse_yaw times longer keeps coarse_keep candidates; each is searched again at full
    # resolution within one coarse leaf and yaw step (0 = one full-resolution search)
    coarse_level: int = 2
    coarse_yaw: int = 4
    coarse_keep: int = 4
    # Occupied samples within floor_band_m of the world plane z = floor_z_m (placed by the prior)
    # are left out: a floor says nothing about x, y and yaw, and a textured one fills the samples
    # (None: every sample counts)
    floor_z_m: float | None = None
    floor_band_m: float = 0.15

    def validate(self) -> None:
        if not (math.isfinite(self.lam) and 0 <= self.lam <= 10):
            raise ValueError(f"lam must lie in [0, 10], got {self.lam!r}")
        _check_floor(self.floor_z_m, self.floor_band_m)
        if self.max_occupied < 1 or self.max_free < 0:
            raise ValueError("max_occupied must be >= 1 and max_free >= 0")
        if self.yaw_step_deg is not None and not (0 < self.yaw_step_deg <= 30):
            raise ValueError(f"yaw_step_deg must lie in (0, 30], got {self.yaw_step_deg!r}")
        if self.keep < 1:
            raise ValueError("keep must be at least 1")
        if self.coarse_level < 0 or self.coarse_yaw < 1 or self.coarse_keep < 1:
            raise ValueError("coarse_level must be >= 0, coarse_yaw and coarse_keep >= 1")


@dataclass(frozen=True)
class RefineConfig:
    lam: float = 0.5
    levels: tuple[int, ...] = (1, 0)  # mean-pyramid levels, coarse to fine
    iterations: int = 12  # per level
    max_occupied: int = 3000
    max_free: int = 1500
    # small extents of the off-floor degrees of freedom: a prior around the start pose
    sigma_z_m: float = 0.05
    sigma_tilt_deg: float = 0.3  # a level floor and odometry that measures tilt well
    prior_weight: float = 0.02  # the prior counts as this fraction of the samples with a gradient
    min_score: float = 0.05  # normalised score below which the result is not converged
    # free samples rewarded for landing in map free space too (off: they only count against
    # occupied cells). On: measured on the office (map seed 0) with single-frame local grids
    # refined from the true pose, route seeds 1-3: max error 4.9 -> 2.2 cm, rms 1.48 -> 1.18 cm;
    # registration pairs 0.95-0.975 -> 1.0; KITTI unchanged (0.96)
    free_reward: bool = True
    seed: int = 0
    # as SearchConfig's
    floor_z_m: float | None = None
    floor_band_m: float = 0.15

    def validate(self) -> None:
        if not (math.isfinite(self.lam) and 0 <= self.lam <= 10):
            raise ValueError(f"lam must lie in [0, 10], got {self.lam!r}")
        _check_floor(self.floor_z_m, self.floor_band_m)
        if not self.levels or any(int(h) < 0 for h in self.levels):
            raise ValueError(
                f"levels must be a non-empty tuple of levels >= 0, got {self.levels!r}"
            )
        if self.iterations < 1:
            raise ValueError("iterations must be at least 1")
        if not (self.sigma_z_m > 0 and self.sigma_tilt_deg > 0 and self.prior_weight >= 0):
            raise ValueError("sigma_z_m and sigma_tilt_deg must be positive, prior_weight >= 0")


@dataclass
class SearchResult:
    pose: np.ndarray  # best T_world_rig on the search lattice
    score: float  # normalised leaf score of pose
    candidates: list[tuple[float, np.ndarray]]  # (normalised score, pose), best first
    yaw_step_deg: float
    window_cells: int
    nodes: int  # bounds computed
    leaves: int  # leaves scored
    rotations_expanded: int
    rotations: int
    leaf_level: int
    yaws: np.ndarray = field(default_factory=lambda: np.zeros(0))  # searched, relative to the prior


@dataclass
class RefineResult:
    pose: np.ndarray
    score: float  # normalised trilinear score at level 0
    covariance: (
        np.ndarray
    )  # 6 x 6: (x, y, z) metres in world axes, (roll, pitch, yaw) rad, rig axes
    iterations: int
    converged: bool
    active: int  # samples with a gradient at the end
    start_score: float = 0.0


@dataclass
class Registration:
    pose: np.ndarray
    score: float
    covariance: np.ndarray
    converged: bool
    search: SearchResult | None
    refine: RefineResult | None
    prior: np.ndarray
    timings_ms: dict = field(default_factory=dict)


# ---------------------------------------------------------------- validation helpers


def _check_floor(floor_z_m, floor_band_m) -> None:
    if floor_z_m is not None and not math.isfinite(floor_z_m):
        raise ValueError(f"floor_z_m must be a finite height or None, got {floor_z_m!r}")
    if not (math.isfinite(floor_band_m) and floor_band_m > 0):
        raise ValueError(f"floor_band_m must be a positive number of metres, got {floor_band_m!r}")


def _off_floor(cloud: LocalCloud, T_world_rig: np.ndarray, cfg) -> LocalCloud:
    if cfg.floor_z_m is None:
        return cloud
    return cloud.without_floor(T_world_rig, cfg.floor_z_m, cfg.floor_band_m)


def _check(pyramid: MapPyramid, cloud: LocalCloud) -> None:
    if not isinstance(pyramid, MapPyramid):
        raise ValueError(f"pyramid must be a MapPyramid, got {type(pyramid).__name__}")
    if not isinstance(cloud, LocalCloud):
        raise ValueError(f"cloud must be a LocalCloud, got {type(cloud).__name__}")


def _cell_frame(pyramid: MapPyramid, T: np.ndarray, level: int):
    c = pyramid.cell(level)
    R = np.ascontiguousarray(T[:3, :3] / c)
    t = np.ascontiguousarray((T[:3, 3] - np.asarray(pyramid.spec.origin)) / c)
    return R, t


def _level(pyramid: MapPyramid, level) -> int:
    if not isinstance(level, (int, np.integer)) or not (0 <= level < pyramid.levels):
        raise ValueError(f"level must be an integer in 0..{pyramid.levels - 1}, got {level!r}")
    return int(level)


# ---------------------------------------------------------------- scores


def score_pose(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    T_world_rig,
    *,
    level: int = 0,
    trilinear: bool = True,
    lam: float = 0.5,
    per_point: bool = False,
    free_reward: bool = True,
):
    """Normalised agreement of the cloud with the map's level-`level` mean fields under a pose.
    With per_point, also each sample's unweighted value. Without free_reward a free sample only
    counts against occupied map cells (the search's and the refinement's objective)."""
    _check(pyramid, cloud)
    T = check_rigid(T_world_rig, "T_world_rig")
    h = _level(pyramid, level)
    if not (math.isfinite(lam) and lam >= 0):
        raise ValueError(f"lam must be a finite number >= 0, got {lam!r}")
    R, t = _cell_frame(pyramid, T, h)
    out = np.zeros(len(cloud) if per_point else 0)
    total = K.score_points(
        pyramid.occ_mean[h], pyramid.free_mean[h], cloud.points, cloud.weights, cloud.kinds,
        R, t, float(lam), bool(trilinear), bool(free_reward), out,
    )  # fmt: skip
    wsum = float(cloud.weights.sum())
    s = total / wsum if wsum > 0 else 0.0
    return (s, out) if per_point else s


# ---------------------------------------------------------------- the 3-DoF search


# The finest heading step a search takes (a cloud reaching 60 m at 5 cm cells needs it): a cloud
# with points far out (1e8 m, found by tests/properties) asked for billions of headings, which ran
# for minutes or aborted the process allocating them.
MIN_YAW_STEP = math.radians(0.05)


# How far (in cells, any axis) a search's cloud and prior may reach from the map's origin:
# 2^19 cells (26 km at 5 cm) keeps the kernel's integer cell arithmetic far from wrapping.
MAX_REACH_CELLS = 2**19


def _yaw_step(cloud: LocalCloud, cell: float) -> float:
    r = np.hypot(cloud.points[:, 0], cloud.points[:, 1])
    r90 = float(np.percentile(r, 90)) if len(r) else 1.0
    return max(MIN_YAW_STEP, 2.0 * math.asin(min(1.0, cell / (2.0 * max(r90, cell)))))


def _search(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    prior,
    *,
    window_m: float = 0.5,
    window_deg: float = 20.0,
    leaf_level: int = 0,
    config: SearchConfig | None = None,
    full_turn: bool = False,
    yaw_step: float | None = None,
) -> SearchResult:
    """One branch and bound (see search_3dof)."""
    cfg = config
    P = prior
    L = _level(pyramid, leaf_level)
    if not (math.isfinite(window_m) and 0 <= window_m <= 1e4):
        raise ValueError(f"window_m must be a finite number of metres >= 0, got {window_m!r}")
    if not full_turn and not (math.isfinite(window_deg) and 0 <= window_deg <= 180):
        raise ValueError(f"window_deg must lie in [0, 180], got {window_deg!r}")
    if len(cloud) == 0 or cloud.n_occupied == 0:
        raise ValueError("the local cloud has no occupied samples to register")
    sub = cloud.subsample(cfg.max_occupied, cfg.max_free, cfg.seed)
    cell = pyramid.cell_size
    if yaw_step is None:
        yaw_step = (
            math.radians(cfg.yaw_step_deg) if cfg.yaw_step_deg else _yaw_step(sub, pyramid.cell(0))
        )
    step = yaw_step
    if full_turn:
        n = max(1, math.ceil(2 * math.pi / step))
        yaws = np.arange(n) * (2 * math.pi / n)
    else:
        half = max(0, math.ceil(math.radians(window_deg) / step - 1e-9))
        d = math.radians(window_deg) / half if half else 0.0
        yaws = (np.arange(2 * half + 1) - half) * d
    W = math.ceil(window_m / cell - 1e-9)
    span = 2 * W + 1
    top = max(L, min(pyramid.levels - 1, math.ceil(math.log2(span)) if span > 1 else 0))
    q = sub.points @ P[:3, :3].T / cell  # world-aligned offsets from the rig, cell units
    t0 = (P[:3, 3] - np.asarray(pyramid.spec.origin)) / cell
    reach = float(np.abs(q).max() + np.abs(t0).max()) + W + 2
    if not reach < MAX_REACH_CELLS:  # the kernel's cell indices must not wrap (found by
        raise ValueError(  # tests/properties: points at 1e300 m crashed the process)
            f"the cloud around the prior reaches {reach * cell:.3g} m from the map's origin; "
            f"a search covers at most {MAX_REACH_CELLS * cell:.3g} m"
        )
    best = np.full((cfg.keep, 4), -np.inf)
    stats = np.zeros(3, np.int64)
    K.branch_and_bound(
        np.ascontiguousarray(q), sub.kinds, sub.weights, np.cos(yaws), np.sin(yaws),
        np.ascontiguousarray(t0), int(W), int(L), int(top), pyramid.bound_occ, pyramid.bound_occ,
        pyramid.bound_offset, pyramid.bound_dims, pyramid.occ_mean[L], pyramid.free_mean[L],
        float(cfg.lam), best, stats,
    )  # fmt: skip
    wsum = float(sub.weights.sum())
    cands = []
    centre = ((1 << L) - 1) / 2.0
    for s, r, mx, my in best:
        if not np.isfinite(s):
            continue
        T = P.copy()
        T[:3, :3] = rot_z(float(yaws[int(r)])) @ P[:3, :3]
        T[0, 3] += (int(mx) * (1 << L) + centre - W) * cell
        T[1, 3] += (int(my) * (1 << L) + centre - W) * cell
        cands.append((float(s) / wsum, T))
    if not cands:
        cands.append((0.0, P.copy()))
    return SearchResult(
        pose=cands[0][1],
        score=cands[0][0],
        candidates=cands,
        yaw_step_deg=math.degrees(step),
        window_cells=W,
        nodes=int(stats[0]),
        leaves=int(stats[1]),
        rotations_expanded=int(stats[2]),
        rotations=len(yaws),
        leaf_level=L,
        yaws=yaws,
    )


def search_3dof(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    prior,
    *,
    window_m: float = 0.5,
    window_deg: float = 20.0,
    leaf_level: int = 0,
    config: SearchConfig | None = None,
    full_turn: bool = False,
) -> SearchResult:
    """Best (x, y, yaw) within +-window_m and +-window_deg of the prior (or every heading with
    full_turn) by branch and bound over the pyramid, likeliest first. Leaves sit at leaf_level:
    offsets of 2^leaf_level cells scored with that level's mean fields (0 = full resolution).

    With config.coarse_level above leaf_level (and a window wider than a few coarse cells) the
    search runs coarse to fine: leaves at coarse_level with a yaw step coarse_yaw times longer
    first, keeping coarse_keep candidates, then each candidate's neighbourhood (one coarse leaf,
    one coarse yaw step) at leaf_level. The result's counters sum both stages."""
    _check(pyramid, cloud)
    cfg = config or SearchConfig()
    cfg.validate()
    P = check_rigid(prior, "prior")
    L = _level(pyramid, leaf_level)
    if not (math.isfinite(window_m) and 0 <= window_m <= 1e4):
        raise ValueError(f"window_m must be a finite number of metres >= 0, got {window_m!r}")
    if not full_turn and not (math.isfinite(window_deg) and 0 <= window_deg <= 180):
        raise ValueError(f"window_deg must lie in [0, 180], got {window_deg!r}")
    cloud = _off_floor(cloud, P, cfg)
    if len(cloud) == 0 or cloud.n_occupied == 0:
        raise ValueError("the local cloud has no occupied samples to register")
    C = min(cfg.coarse_level, pyramid.levels - 1)
    W = math.ceil(window_m / pyramid.cell_size - 1e-9)
    sub = cloud.subsample(cfg.max_occupied, cfg.max_free, cfg.seed)
    fine_step = (
        math.radians(cfg.yaw_step_deg) if cfg.yaw_step_deg else _yaw_step(sub, pyramid.cell(L))
    )
    if C <= L or W < 4 * (1 << C):
        return _search(pyramid, cloud, P, window_m=window_m, window_deg=window_deg, leaf_level=L,
                       config=cfg, full_turn=full_turn, yaw_step=fine_step)  # fmt: skip
    coarse_cfg = replace(cfg, keep=max(cfg.keep, cfg.coarse_keep))
    coarse_step = fine_step * cfg.coarse_yaw
    first = _search(pyramid, cloud, P, window_m=window_m, window_deg=window_deg, leaf_level=C,
                    config=coarse_cfg, full_turn=full_turn, yaw_step=coarse_step)  # fmt: skip
    fine_cfg = replace(cfg, keep=cfg.keep)
    results = []
    nodes = leaves = expanded = rotations = 0
    for _, cand in first.candidates:
        r = _search(
            pyramid, cloud, cand, window_m=pyramid.cell(C) * 0.75,
            window_deg=math.degrees(coarse_step) * 0.75, leaf_level=L, config=fine_cfg,
            yaw_step=fine_step,
        )  # fmt: skip
        nodes, leaves = nodes + r.nodes, leaves + r.leaves
        expanded, rotations = expanded + r.rotations_expanded, rotations + r.rotations
        results.append(r)
    cands = sorted((c for r in results for c in r.candidates), key=lambda c: -c[0])[: cfg.keep]
    return SearchResult(
        pose=cands[0][1], score=cands[0][0], candidates=cands, yaw_step_deg=math.degrees(fine_step),
        window_cells=W, nodes=first.nodes + nodes, leaves=first.leaves + leaves,
        rotations_expanded=first.rotations_expanded + expanded,
        rotations=first.rotations + rotations, leaf_level=L, yaws=first.yaws,
    )  # fmt: skip


def score_surfaces(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    prior,
    *,
    window_m: float = 0.5,
    yaw: float = 0.0,
    levels=None,
    lam: float = 0.5,
    max_points: int = 4000,
) -> dict[int, np.ndarray]:
    """The score of every translation node of each level for one yaw (radians, relative to the
    prior), normalised: {level: (n, n) array over x offsets, y offsets}."""
    _check(pyramid, cloud)
    P = check_rigid(prior, "prior")
    if len(cloud) == 0:
        raise ValueError("the local cloud is empty")
    sub = cloud.subsample(max_points, max_points // 2)
    cell = pyramid.cell_size
    W = math.ceil(window_m / cell - 1e-9)
    span = 2 * W + 1
    q = np.ascontiguousarray((sub.points @ P[:3, :3].T) / cell)
    t0 = np.ascontiguousarray((P[:3, 3] - np.asarray(pyramid.spec.origin)) / cell)
    levels = range(pyramid.levels) if levels is None else levels
    out = {}
    wsum = float(sub.weights.sum())
    for h in levels:
        h = _level(pyramid, h)
        n = -(-span // (1 << h))
        surf = np.zeros((n, n))
        K.score_surface(
            q, sub.kinds, sub.weights, math.cos(yaw), math.sin(yaw), t0, int(W), h,
            pyramid.occ_mean[h], pyramid.free_mean[h], float(lam), surf,
        )  # fmt: skip
        out[h] = surf / wsum
    return out


# ---------------------------------------------------------------- the 6-DoF refinement


def refine_6dof(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    initial,
    *,
    config: RefineConfig | None = None,
    prior=None,
) -> RefineResult:
    """Local optimisation of all six degrees of freedom from `initial` (Levenberg-Marquardt on the
    trilinear score, coarse to fine over the mean pyramid), z, roll and pitch held near `prior`
    (default: initial) by a weak prior. Covariance: the residual variance times the inverse of the
    Gauss-Newton curvature of the score at the optimum."""
    _check(pyramid, cloud)
    cfg = config or RefineConfig()
    cfg.validate()
    T = check_rigid(initial, "initial pose").copy()
    P = T.copy() if prior is None else check_rigid(prior, "prior")
    cloud = _off_floor(cloud, P, cfg)
    if len(cloud) == 0 or cloud.n_occupied == 0:
        raise ValueError("the local cloud has no occupied samples to register")
    sub = cloud.subsample(cfg.max_occupied, cfg.max_free, cfg.seed)
    H = np.zeros((6, 6))
    g = np.zeros(6)
    its = 0
    start_score = score_pose(pyramid, sub, T, lam=cfg.lam, free_reward=cfg.free_reward)
    active = 0

    def system(level, T):
        R, t = _cell_frame(pyramid, T, level)
        sse, score, active = K.gauss_newton_system(
            pyramid.occ_mean[level], pyramid.free_mean[level], sub.points, sub.weights,
            sub.kinds, R, t, float(cfg.lam), bool(cfg.free_reward), H, g,
        )  # fmt: skip
        c = pyramid.cell(level)
        kp = cfg.prior_weight * max(active, 1)
        sz = cfg.sigma_z_m / c
        st = math.radians(cfg.sigma_tilt_deg)
        ez = (T[2, 3] - P[2, 3]) / c
        phi = rotation_vector(T[:3, :3] @ P[:3, :3].T)
        Hp = H.copy()
        gp = g.copy()
        Hp[2, 2] += kp / sz**2
        gp[2] += kp * ez / sz**2
        for a in (3, 4):
            Hp[a, a] += kp / st**2
            gp[a] += kp * phi[a - 3] / st**2
        cost = sse + kp * ((ez / sz) ** 2 + (phi[0] / st) ** 2 + (phi[1] / st) ** 2)
        return cost, score, active, Hp, gp

    def step(T, delta, level):
        c = pyramid.cell(level)
        out = T.copy()
        out[:3, :3] = rotation_from_vector(delta[3:]) @ T[:3, :3]
        out[:3, 3] = T[:3, 3] + delta[:3] * c
        return out

    Hp = np.eye(6)
    for level in cfg.levels:
        level = _level(pyramid, level)
        cost, _, active, Hp, gp = system(level, T)
        mu = 1e-3
        for _ in range(cfg.iterations):
            its += 1
            if active < 6:
                break
            A = Hp + mu * np.diag(np.diag(Hp) + 1e-9)
            try:
                delta = -np.linalg.solve(A, gp)
            except np.linalg.LinAlgError:
                break
            Tn = step(T, delta, level)
            cn, _, an, Hn, gn = system(level, Tn)
            if cn < cost:
                small = np.abs(delta[:3]).max() < 1e-3 and np.abs(delta[3:]).max() < 1e-5
                T, cost, active, Hp, gp = Tn, cn, an, Hn, gn
                mu = max(mu / 4, 1e-6)
                if small:
                    break
            else:
                mu *= 8
                if mu > 1e4:
                    break
    final = score_pose(pyramid, sub, T, lam=cfg.lam, free_reward=cfg.free_reward)
    # covariance at level 0 (the last level of a usual schedule; recomputed if it was not)
    cost, _, active, Hp, gp = system(0, T)
    dof = max(active - 6, 1)
    sigma2 = max(cost, 1e-12) / dof
    try:
        C = sigma2 * np.linalg.inv(Hp)
    except np.linalg.LinAlgError:
        C = np.full((6, 6), np.inf)
    c0 = pyramid.cell(0)
    S = np.zeros((6, 6))
    S[:3, :3] = np.eye(3) * c0
    S[3:, 3:] = T[:3, :3].T  # world-axes small rotation into rig axes (roll, pitch, yaw)
    if np.isfinite(C).all():
        cov = S @ C @ S.T
        cov = (cov + cov.T) / 2
    else:
        cov = np.full((6, 6), np.inf)
    converged = bool(active >= 6 and final >= cfg.min_score and np.isfinite(cov).all())
    return RefineResult(
        pose=T,
        score=float(final),
        covariance=cov,
        iterations=its,
        converged=converged,
        active=int(active),
        start_score=float(start_score),
    )


# ---------------------------------------------------------------- the whole registration


def register(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    prior,
    *,
    window_m: float = 0.5,
    window_deg: float = 20.0,
    search: SearchConfig | None = None,
    refine: RefineConfig | None = None,
) -> Registration:
    """search_3dof around the prior, then refine_6dof from its best pose (z, roll and pitch held
    near the prior's)."""
    import time

    P = check_rigid(prior, "prior")
    t = time.perf_counter()
    s = search_3dof(pyramid, cloud, P, window_m=window_m, window_deg=window_deg, config=search)
    t1 = time.perf_counter()
    r = refine_6dof(pyramid, cloud, s.pose, config=refine, prior=P)
    t2 = time.perf_counter()
    return Registration(
        pose=r.pose,
        score=r.score,
        covariance=r.covariance,
        converged=r.converged,
        search=s,
        refine=r,
        prior=P,
        timings_ms={"search": (t1 - t) * 1e3, "refine": (t2 - t1) * 1e3},
    )


def global_localize(
    pyramid: MapPyramid,
    cloud: LocalCloud,
    *,
    z: float | None = None,
    hint=None,
    coarse_level: int = 2,
    keep: int = 8,
    search: SearchConfig | None = None,
    refine: RefineConfig | None = None,
    window_m: float | None = None,
) -> Registration:
    """The lost robot: every position of the map and every heading. A branch-and-bound search with
    leaves at coarse_level keeps the `keep` best coarse poses; each is searched again at full
    resolution in a small window and refined; the best refined pose wins.

    z (rig height in world) comes from `z`, else from `hint` (a pose whose roll, pitch and z are
    kept), else the middle of the map. window_m: half the side of the square of rig positions
    searched about the map's middle (default half the map's longest side; a cloud that may sit
    partly off the map, such as another robot's whole map, needs more)."""
    _check(pyramid, cloud)
    base = SearchConfig() if search is None else search
    spec = pyramid.spec
    if hint is not None:
        P = check_rigid(hint, "hint").copy()
        yaw = math.atan2(P[1, 0], P[0, 0])
        P[:3, :3] = rot_z(-yaw) @ P[:3, :3]  # keep roll and pitch, heading searched
    else:
        P = np.eye(4)
    lo = np.asarray(spec.origin)
    size = np.asarray(spec.size_m)
    P[0, 3], P[1, 3] = lo[0] + size[0] / 2, lo[1] + size[1] / 2
    if z is not None:
        if not math.isfinite(z):
            raise ValueError(f"z must be finite, got {z!r}")
        P[2, 3] = float(z)
    elif hint is None:
        P[2, 3] = lo[2] + size[2] / 2
    L = min(_level(pyramid, coarse_level), pyramid.levels - 1)
    cfg = SearchConfig(
        lam=base.lam, max_occupied=base.max_occupied, max_free=base.max_free,
        yaw_step_deg=None, keep=max(1, keep), seed=base.seed,
    )  # fmt: skip
    half = float(max(size[0], size[1])) / 2
    if window_m is not None:
        if not (math.isfinite(window_m) and window_m > 0):
            raise ValueError(f"window_m must be a positive number of metres, got {window_m!r}")
        half = float(window_m)
    coarse = search_3dof(pyramid, cloud, P, window_m=half, leaf_level=L, config=cfg, full_turn=True)
    best = None
    fine_cfg = SearchConfig(
        lam=base.lam, max_occupied=base.max_occupied, max_free=base.max_free, seed=base.seed
    )
    for _, cand in coarse.candidates:
        s = search_3dof(
            pyramid, cloud, cand, window_m=pyramid.cell(L) * 1.5,
            window_deg=2 * coarse.yaw_step_deg, config=fine_cfg,
        )  # fmt: skip
        r = refine_6dof(pyramid, cloud, s.pose, config=refine, prior=s.pose)
        if best is None or r.score > best[1].score:
            best = (s, r)
    s, r = best
    return Registration(
        pose=r.pose, score=r.score, covariance=r.covariance, converged=r.converged,
        search=s, refine=r, prior=P,
    )  # fmt: skip
