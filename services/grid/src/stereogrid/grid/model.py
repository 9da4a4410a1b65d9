"""The report's stereo sensor model: one evidence pattern per disparity, swept about the view axis.

For integer disparity D (pixels) the nominal range is R = f b / D. One pixel of correlation
uncertainty (``disparity_sigma_px``) gives the range-uncertainty region [f b / (D + s), f b / (D - s)]
(the far end cut at ``max_range_m``). A pattern is a 2D table over distance d along the ray and radius
r from its axis, in cells:

- the beam is a cone whose full angle is ``beam_px`` pixels (1 px up to the correlation window,
  ``window_px``), never narrower than ``min_radius_cells`` so that it covers every cell a thin ray
  through its axis crosses;
- from ``start_m`` to the start of the uncertainty region every cell of the beam gets
  ``empty_log_odds`` (negative evidence);
- over the region every cell gets ``occupied_log_odds`` divided by the region's volume in cells
  (capped at ``occupied_cap_log_odds``): strong positive evidence, diluted;
- beyond it nothing.

Thin rays (one cell wide) use the same pattern's axis, with the positive evidence diluted by the
region's length in cells instead of its volume.

Hypothesis weights select one of ``levels`` precomputed copies scaled by q / (levels - 1).
When a ray is thrown its pattern is stretched along the ray by s = |endpoint - origin| / R (a few
per cent: the endpoint is off the optical axis and the disparity sub-pixel), so the uncertainty
region lands on the triangulated endpoint.

Evidence values are integers: log-odds (nats) times ``EVIDENCE_SCALE``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

EVIDENCE_SCALE = 256.0  # stored integer = round(log-odds in nats * EVIDENCE_SCALE)
R_BINS_PER_CELL = 2  # radius resolution of the (d, r) tables


def log_odds_to_units(log_odds: float) -> int:
    return round(float(log_odds) * EVIDENCE_SCALE)


@dataclass(frozen=True)
class ModelTables:
    """A sensor model discretised for one cell size (ragged rows, one row per disparity)."""

    cell_size: float
    levels: int
    max_disparity: int
    nominal_range_m: np.ndarray  # (D+1,) metres, index = disparity; [0] unused
    near_m: np.ndarray  # (D+1,) start of the uncertainty region
    far_m: np.ndarray  # (D+1,) end of the uncertainty region (cut at max range)
    row_start: np.ndarray  # (D+1,) int64 offset of each disparity's row in the flat tables
    row_len: np.ndarray  # (D+1,) int64 number of d bins (one per cell)
    thin: np.ndarray  # (levels, total) int16: evidence on the axis, per d bin
    fat: np.ndarray  # (levels, total, nr) int16: evidence per (d bin, r bin)
    nr_prof: np.ndarray  # (total,) int32: r bins with evidence at each d bin (a prefix)
    r_prefix: np.ndarray  # (total,) int32: running max of nr_prof along each row
    # The fat kernel's fast path (see run_tables): nr_prof^2 as float64, the value of each d bin
    # whose evidence does not vary with r, and the last bin of its run of equal such bins.
    prof_sq: np.ndarray = field(default=None, repr=False)  # (total,) float64
    flat_value: np.ndarray = field(default=None, repr=False)  # (levels, total) int16
    run_end: np.ndarray = field(default=None, repr=False)  # (total,) int64, -1 = varies with r
    r_bins_per_cell: int = R_BINS_PER_CELL

    def __post_init__(self) -> None:
        if self.prof_sq is None or self.flat_value is None or self.run_end is None:
            prof_sq, flat_value, run_end = run_tables(
                self.fat, self.nr_prof, self.row_start, self.row_len
            )
            object.__setattr__(self, "prof_sq", prof_sq)
            object.__setattr__(self, "flat_value", flat_value)
            object.__setattr__(self, "run_end", run_end)

    @property
    def nbytes(self) -> int:
        return int(
            self.thin.nbytes + self.fat.nbytes + self.nr_prof.nbytes + self.r_prefix.nbytes
            + self.prof_sq.nbytes + self.flat_value.nbytes + self.run_end.nbytes
        )  # fmt: skip


def run_tables(
    fat: np.ndarray, nr_prof: np.ndarray, row_start: np.ndarray, row_len: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tables for the fat kernel's fast path, derived from the (d, r) tables.

    prof_sq[i] = nr_prof[i]^2 (float64); a d bin is r-constant when every level's evidence is
    the same in all its r bins below nr_prof[i] (true of this model, whose evidence depends on d
    only); flat_value[q, i] is then that evidence (0 where nr_prof[i] is 0). run_end[i] is the
    last bin of bin i's row such that bins i..run_end[i] are all r-constant with the same
    nr_prof and flat_value at every level; -1 where bin i is not r-constant.
    """
    _, total, nr = fat.shape
    prof = np.asarray(nr_prof, dtype=np.int64)
    prof_sq = (prof * prof).astype(np.float64)
    inside = np.arange(nr)[None, None, :] < prof[None, :, None]
    r_const = np.where(inside, fat == fat[:, :, :1], True).all(axis=(0, 2))
    flat_value = np.ascontiguousarray(np.where(prof[None, :] > 0, fat[:, :, 0], 0), np.int16)
    same_next = np.zeros(total, dtype=bool)
    if total > 1:
        same_next[:-1] = (
            r_const[:-1] & r_const[1:] & (prof[:-1] == prof[1:])
            & (flat_value[:, :-1] == flat_value[:, 1:]).all(axis=0)
        )  # fmt: skip
    row_last = (np.asarray(row_start) + np.asarray(row_len) - 1)[np.asarray(row_len) > 0]
    same_next[row_last] = False  # runs never cross into the next disparity's row
    # run_end[i] = the first j >= i with same_next[j] False (the run's last bin).
    idx = np.arange(total)
    stop = np.where(~same_next, idx, total)
    run_end = np.minimum.accumulate(stop[::-1])[::-1].astype(np.int64)
    run_end[~r_const] = -1
    return prof_sq, flat_value, run_end


@dataclass(frozen=True, kw_only=True)
class SensorModelConfig:
    """The sensor model's constants other than the rig's focal length and baseline (log-odds in
    nats): the settings a graph, the grid node and the pipeline give it. The defaults are the
    report's model (one pixel of disparity uncertainty, the correlation window's beam)."""

    window_px: int = 7
    beam_px: float | None = None  # full beam angle in pixels; None = the correlation window
    disparity_sigma_px: float = 1.0
    empty_log_odds: float = -0.12
    occupied_log_odds: float = 5.0
    occupied_cap_log_odds: float = 1.5
    start_m: float = 0.0
    min_range_m: float = 0.3
    max_range_m: float = 12.0
    min_radius_cells: float = 0.87  # half a cell diagonal: covers every cell the axis crosses
    levels: int = 16

    def __post_init__(self) -> None:
        checks = [
            (self.window_px >= 1, "window_px must be at least 1"),
            (1.0 <= self.beam <= self.window_px, "beam_px must lie between 1 and window_px"),
            (self.disparity_sigma_px > 0, "disparity_sigma_px must be positive"),
            (self.empty_log_odds <= 0, "empty_log_odds must be zero or negative"),
            (self.occupied_log_odds >= 0, "occupied_log_odds must be zero or positive"),
            (self.occupied_cap_log_odds >= 0, "occupied_cap_log_odds must be zero or positive"),
            (0 <= self.start_m < self.min_range_m, "start_m must lie in [0, min_range_m)"),
            (0 < self.min_range_m < self.max_range_m, "need 0 < min_range_m < max_range_m"),
            (self.min_radius_cells > 0, "min_radius_cells must be positive"),
            (2 <= self.levels <= 256, "levels must lie in 2..256 (8 or 16 are usual)"),
        ]
        for value in (self.max_range_m, self.min_range_m):
            if not math.isfinite(value):
                raise ValueError(f"sensor model constants must be finite, got {value!r}")
        for ok, message in checks:
            if not ok:
                raise ValueError(f"sensor model: {message}")

    @property
    def beam(self) -> float:
        return float(self.window_px if self.beam_px is None else self.beam_px)

    def constants(self) -> dict:
        """The constants as keyword arguments (for SensorModel, or another config)."""
        return {f.name: getattr(self, f.name) for f in fields(SensorModelConfig)}

    def for_rig(self, focal_px: float, baseline_m: float) -> SensorModel:
        """The model for a rig with this focal length (pixels) and baseline (metres)."""
        return SensorModel(focal_px=focal_px, baseline_m=baseline_m, **self.constants())


@dataclass(frozen=True)
class SensorModel(SensorModelConfig):
    """The stereo evidence-ray model: a rig's focal length and baseline with the constants."""

    focal_px: float
    baseline_m: float
    _cache: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    def __post_init__(self) -> None:
        for value in (self.focal_px, self.baseline_m):
            if not math.isfinite(value):
                raise ValueError(f"sensor model constants must be finite, got {value!r}")
        if not self.focal_px > 0:
            raise ValueError("sensor model: focal_px must be positive")
        if not self.baseline_m > 0:
            raise ValueError("sensor model: baseline_m must be positive")
        super().__post_init__()

    @property
    def fb(self) -> float:
        """focal length x baseline: range (m) = fb / disparity (px)."""
        return self.focal_px * self.baseline_m

    @property
    def max_disparity(self) -> int:
        return math.ceil(self.fb / self.min_range_m)

    def disparity_index(self, disparities: np.ndarray) -> np.ndarray:
        """The pattern index (integer disparity, at least 1) for each disparity."""
        return np.maximum(1, np.rint(np.asarray(disparities, dtype=np.float64))).astype(np.int64)

    def level_index(self, weights: np.ndarray) -> np.ndarray:
        return np.rint(np.asarray(weights, dtype=np.float64) * (self.levels - 1)).astype(np.int64)

    def beam_radius_m(self, d_m: np.ndarray) -> np.ndarray:
        """Beam radius (m) at distance d: half the beam angle times d."""
        return np.asarray(d_m, dtype=np.float64) * (self.beam / (2.0 * self.focal_px))

    # ------------------------------------------------------------ tables
    def tables(self, cell_size: float) -> ModelTables:
        key = round(float(cell_size), 12)
        if key not in self._cache:
            self._cache[key] = self._build(float(cell_size))
        return self._cache[key]

    def _build(self, cs: float) -> ModelTables:
        nd = self.max_disparity
        L = self.levels
        disp = np.arange(nd + 1, dtype=np.float64)
        disp[0] = 1.0
        rng = self.fb / disp
        near = self.fb / (disp + self.disparity_sigma_px)
        with np.errstate(divide="ignore"):
            far = np.where(
                disp > self.disparity_sigma_px,
                self.fb / np.maximum(disp - self.disparity_sigma_px, 1e-12),
                np.inf,
            )
        far = np.minimum(far, self.max_range_m)
        near = np.minimum(near, self.max_range_m)
        row_len = np.maximum(1, np.ceil(far / cs)).astype(np.int64)
        row_len[0] = 0
        row_start = np.zeros(nd + 1, dtype=np.int64)
        row_start[1:] = np.cumsum(row_len)[:-1]
        total = int(row_len.sum())
        half_angle = self.beam / (2.0 * self.focal_px)
        max_r_cells = max(self.min_radius_cells, self.max_range_m * half_angle / cs)
        nr = math.ceil(max_r_cells * R_BINS_PER_CELL) + 1
        base_thin = np.zeros(total, dtype=np.float64)
        base_fat = np.zeros((total, nr), dtype=np.float64)
        nr_prof = np.zeros(total, dtype=np.int32)
        r_prefix = np.zeros(total, dtype=np.int32)
        empty = self.empty_log_odds * EVIDENCE_SCALE
        for D in range(1, nd + 1):
            s, n = int(row_start[D]), int(row_len[D])
            d_centre = (np.arange(n) + 0.5) * cs  # metres, centre of each d bin
            radius_cells = np.maximum(self.min_radius_cells, d_centre * half_angle / cs)
            # r bins whose inner edge lies inside the beam.
            nbin = np.minimum(nr, np.ceil(radius_cells * R_BINS_PER_CELL)).astype(np.int32)
            # d bin b spans [b, b + 1) cells: the region takes every bin it overlaps (at least
            # one), the empty part every bin wholly before it.
            bin_lo = np.arange(n) * cs
            bin_hi = bin_lo + cs
            in_region = (bin_hi > near[D]) & (bin_lo <= far[D])
            before = (bin_hi <= near[D]) & (bin_lo >= self.start_m)
            positive_region = near[D] < self.max_range_m and in_region.any()
            thin = np.where(before, empty, 0.0)
            fat = np.zeros((n, nr))
            rb = np.arange(nr)
            inside = rb[None, :] < nbin[:, None]
            fat[before[:, None] & inside] = empty
            if positive_region:
                length_cells = float(in_region.sum())
                volume_cells = float((math.pi * radius_cells[in_region] ** 2).sum())
                cap = self.occupied_cap_log_odds
                occ_thin = min(self.occupied_log_odds / length_cells, cap) * EVIDENCE_SCALE
                occ_fat = min(self.occupied_log_odds / volume_cells, cap) * EVIDENCE_SCALE
                thin = np.where(in_region, occ_thin, thin)
                fat[in_region[:, None] & inside] = occ_fat
            has = before | (in_region & positive_region)
            prof = np.where(has, nbin, 0).astype(np.int32)
            base_thin[s : s + n] = thin
            base_fat[s : s + n] = fat
            nr_prof[s : s + n] = prof
            r_prefix[s : s + n] = np.maximum.accumulate(prof)
        scale = np.arange(L, dtype=np.float64) / (L - 1)
        thin_t = np.rint(base_thin[None, :] * scale[:, None])
        fat_t = np.rint(base_fat[None, :, :] * scale[:, None, None])
        thin_t = np.clip(thin_t, -32767, 32767).astype(np.int16)
        fat_t = np.clip(fat_t, -32767, 32767).astype(np.int16)
        return ModelTables(
            cell_size=cs,
            levels=L,
            max_disparity=nd,
            nominal_range_m=rng,
            near_m=near,
            far_m=far,
            row_start=row_start,
            row_len=row_len,
            thin=thin_t,
            fat=fat_t,
            nr_prof=nr_prof,
            r_prefix=r_prefix,
        )

    # ------------------------------------------------------------ the picture (report figure 10)
    def picture(self, cell_size: float, max_cells: int | None = None) -> np.ndarray:
        """The model as an image like the report's figure 10: one column band per disparity (large
        disparities, near, on the left), distance down the image, each band showing the (d, r)
        pattern mirrored about its axis. Grey = no evidence, dark = empty, bright = occupied.
        uint8, H x W."""
        t = self.tables(cell_size)
        level = t.levels - 1
        rows = int(t.row_len.max()) if max_cells is None else int(max_cells)
        nr = t.fat.shape[2]
        band = 2 * nr
        disparities = list(range(t.max_disparity, 0, -1))
        img = np.full((rows, band * len(disparities)), 0.0)
        peak = float(max(1, np.abs(t.fat[level]).max()))
        for col, D in enumerate(disparities):
            s, n = int(t.row_start[D]), int(min(t.row_len[D], rows))
            pattern = t.fat[level, s : s + n, :].astype(np.float64)
            mirrored = np.concatenate([pattern[:, :0:-1], pattern], axis=1)
            img[:n, col * band : col * band + 2 * nr - 1] = mirrored
        # Signed evidence to grey: 128 = none; a square root keeps weak empty evidence visible.
        norm = np.sign(img) * np.sqrt(np.abs(img) / peak)
        return np.clip(128 + 127 * norm, 0, 255).astype(np.uint8)
