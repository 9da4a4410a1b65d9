"""The correlator (the report's "Correlation" section) and `match_pair`.

Each chosen interest window is searched for along its row in the other image: a match curve of the
means-adjusted (or plain) SSD over the disparity search, window-mean pre-rejection from sliding sums,
the curve's peaks as distance hypotheses weighted by p_rel = exp(-(m/n)/Cscale) normalised over the
peaks, at most K of them above a threshold, each interpolated to sub-pixel.

Disparity d is positive: a left-image pixel x matches the right-image pixel x - d.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from stereogrid import simd
from stereogrid.geometry import StereoRig
from stereogrid.stereo import interest
from stereogrid.stereo._kernels import curves as curve_kernels
from stereogrid.stereo._kernels import hypotheses as hypothesis_kernels
from stereogrid.stereo._kernels import peaks as peak_kernels
from stereogrid.stereo._kernels import strip as strip_kernels
from stereogrid.stereo._kernels import windows as window_kernels
from stereogrid.stereo.config import CorrelatorConfig, StereoConfig, search_range
from stereogrid.stereo.images import check_pair, checked_pair
from stereogrid.stereo.interest import Features

LEFT = 0
RIGHT = 1


@dataclass
class Curves:
    """Match curves of a set of features: values[i, k] = m/n at disparity d_lo + k (NaN: not computed)."""

    values: np.ndarray  # (F, D) float32
    d_lo: int
    computed: int = 0
    rejected: int = 0
    outside: int = 0
    best_k: np.ndarray | None = None  # (F,) int64 position of each curve's lowest value (-1: none)

    @property
    def disparities(self) -> np.ndarray:
        return self.d_lo + np.arange(self.values.shape[1])


@dataclass
class Hypotheses:
    """Up to K hypotheses per feature, best first (unused slots: d NaN, w 0)."""

    disparity: np.ndarray  # (F, K) float32
    weight: np.ndarray  # (F, K) float32
    measure: np.ndarray  # (F, K) float32 m/n at the peak
    count: np.ndarray  # (F,) int32 kept hypotheses
    peaks: np.ndarray  # (F,) int32 peaks found in the curve
    unselected: int = 0  # features dropped by the selection (distinctiveness, best measure)


@dataclass
class MatchResult:
    """Features of both images and their weighted disparity hypotheses.

    Per feature (F rows): feat_px (pixel in its own image), feat_source (0 left, 1 right),
    feat_strength, feat_strong. Per hypothesis (N rows, best first within a feature): feature_id,
    feature_px (the rectified LEFT-image pixel: for a right-image feature at x it is x + d),
    disparity, weight, measure, rank.
    """

    feat_px: np.ndarray
    feat_source: np.ndarray
    feat_strength: np.ndarray
    feat_strong: np.ndarray
    feature_id: np.ndarray
    feature_px: np.ndarray
    disparity: np.ndarray
    weight: np.ndarray
    measure: np.ndarray
    rank: np.ndarray
    d_range: tuple[int, int]
    k: int
    curves: np.ndarray | None = None  # (F, D) float32 when asked for
    stats: dict = field(default_factory=dict)

    @property
    def n_features(self) -> int:
        return int(self.feat_px.shape[0])

    @property
    def n_matched(self) -> int:
        return int(np.unique(self.feature_id).size)

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """(F,) best disparity per feature (NaN when it has no hypothesis) and (F,) its weight."""
        d = np.full(self.n_features, np.nan, np.float32)
        w = np.zeros(self.n_features, np.float32)
        first = self.rank == 0
        d[self.feature_id[first]] = self.disparity[first]
        w[self.feature_id[first]] = self.weight[first]
        return d, w

    @staticmethod
    def concat(parts: list[MatchResult]) -> MatchResult:
        """One result from the pieces of match_pair_parts, in their order (feature ids continue
        across pieces): the arrays equal match_pair's for the same pair; count stats add up."""
        if not parts:
            raise ValueError("no parts to join")
        offsets = np.cumsum([0] + [p.n_features for p in parts[:-1]])

        def cat(name):
            return np.concatenate([getattr(p, name) for p in parts])

        curves = None
        if all(p.curves is not None for p in parts):
            curves = np.concatenate([p.curves for p in parts])
        stats = {}
        for key in _SUMMED_STATS:
            if all(key in p.stats for p in parts):
                stats[key] = sum(p.stats[key] for p in parts)
        if "positions_computed" in stats and "positions_rejected_by_means" in stats:
            stats["rejected_fraction"] = stats["positions_rejected_by_means"] / max(
                1, stats["positions_computed"] + stats["positions_rejected_by_means"]
            )
        counted = sum(p.stats.get("peaks_counted", 0) for p in parts)
        stats["peaks_mean"] = (
            sum(p.stats.get("peaks_mean", 0.0) * p.stats.get("peaks_counted", 0) for p in parts)
            / counted
            if counted
            else 0.0
        )
        return MatchResult(
            feat_px=cat("feat_px"),
            feat_source=cat("feat_source"),
            feat_strength=cat("feat_strength"),
            feat_strong=cat("feat_strong"),
            feature_id=np.concatenate(
                [p.feature_id + np.uint32(o) for p, o in zip(parts, offsets, strict=True)]
            ).astype(np.uint32),
            feature_px=cat("feature_px"),
            disparity=cat("disparity"),
            weight=cat("weight"),
            measure=cat("measure"),
            rank=cat("rank"),
            d_range=parts[0].d_range,
            k=parts[0].k,
            curves=curves,
            stats=stats,
        )


_SUMMED_STATS = (
    "features_left",
    "features_right",
    "positions_computed",
    "positions_rejected_by_means",
    "cross_check_dropped",
    "selection_dropped",
    "peaks_counted",
)


def _check_features(px: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    px = np.asarray(px)
    if px.ndim != 2 or px.shape[1] != 2:
        raise ValueError(f"feature pixels have shape {px.shape}; expected (N, 2) (x, y)")
    if px.size and (not np.isfinite(px).all()):
        raise ValueError("feature pixels hold NaN or infinite values")
    pxi = np.ascontiguousarray(np.round(px), dtype=np.int64)
    if pxi.size and (
        (pxi[:, 0] < 0).any()
        or (pxi[:, 0] >= shape[1]).any()
        or (pxi[:, 1] < 0).any()
        or (pxi[:, 1] >= shape[0]).any()
    ):
        raise ValueError(f"feature pixels lie outside the {shape[1]} x {shape[0]} image")
    return pxi


def correlate(
    src: np.ndarray,
    dst: np.ndarray,
    px: np.ndarray,
    d_range: tuple[int, int],
    config: CorrelatorConfig | None = None,
    *,
    sign: int = -1,
    sums: tuple[np.ndarray, np.ndarray] | None = None,
) -> Curves:
    """Match curves for features px (N, 2) of src searched in dst at x + sign * d, d in d_range.

    sign = -1 for left-image features searched in the right image, +1 for the reverse.
    """
    config = config or CorrelatorConfig()
    a, b = check_pair(src, dst)
    pxi = _check_features(px, a.shape)
    lo, hi = int(d_range[0]), int(d_range[1])
    if hi < lo:
        raise ValueError(f"disparity range {lo} .. {hi} is empty")
    if sign not in (-1, 1):
        raise ValueError("sign must be -1 or +1")
    return _correlate(a, b, pxi, lo, hi, config, sign, sums)


def _correlate(
    a, b, pxi, lo, hi, config: CorrelatorConfig, sign: int, sums, best: bool = True
) -> Curves:
    """correlate() on validated float32 images and int64 feature pixels."""
    x, y = pxi[:, 0].copy(), pxi[:, 1].copy()
    return _correlate_xy(a, b, x, y, lo, hi, config, sign, sums, best)


def _correlate_xy(
    a, b, x, y, lo, hi, config: CorrelatorConfig, sign: int, sums, best: bool = True, shift=None
) -> Curves:
    """_correlate with the feature pixels as contiguous int64 columns x and y. best: track each
    curve's lowest position as it is written (Curves.best_k) where the strip kernel runs.
    shift: the window shift in place of config.window_shift (the back-check's)."""
    window_shift = int(config.window_shift if shift is None else shift)
    h = config.window // 2
    n = float(config.window * config.window)
    if sums is None:
        sums = (window_kernels.box_sum(a, h), window_kernels.box_sum(b, h))
    thr = (
        config.mean_reject_fraction * config.brightness_range * n
        if config.mean_reject_fraction > 0
        else 0.0
    )
    out = np.empty((x.shape[0], hi - lo + 1), np.float32)
    images = (a, b, sums[0], sums[1], x, y)
    adjusted = config.measure == "adjusted"
    best_k = None
    if config.window_shift_rows <= 0:
        if best:
            best_k = np.empty(x.shape[0], np.int64)
        search = curve_kernels.make_search(
            lo, hi - lo + 1, sign, h, thr, adjusted, sx=window_shift, slide=True
        )
        strip = (
            strip_kernels.match_curves_strip
            if simd.enabled()
            else strip_kernels.match_curves_strip_portable
        )
        computed, rejected, outside = strip(*images, search, out, best_k)
    elif window_shift > 0:
        sy = min(config.window_shift_rows, window_shift)
        search = curve_kernels.make_search(
            lo, hi - lo + 1, sign, h, thr, adjusted, window_shift, sy
        )
        computed, rejected, outside = curve_kernels.match_curves_shiftable(*images, search, out)
    else:
        search = curve_kernels.make_search(lo, hi - lo + 1, sign, h, thr, adjusted)
        computed, rejected, outside = curve_kernels.match_curves(*images, search, out)
    return Curves(out, lo, int(computed), int(rejected), int(outside), best_k)


def best_disparity(curves: Curves, subpixel: bool) -> np.ndarray:
    """(F,) float64 disparity of each curve's lowest value (extract_peaks' first hypothesis); NaN
    for a curve without one."""
    d = np.empty(curves.values.shape[0], np.float64)
    if curves.best_k is not None:
        peak_kernels.argmin_disparity(curves.values, curves.best_k, int(curves.d_lo), subpixel, d)
    else:
        peak_kernels.curve_argmin(curves.values, int(curves.d_lo), subpixel, d)
    return d


def peaks(curves: Curves, config: CorrelatorConfig | None = None) -> Hypotheses:
    """Weighted hypotheses from match curves (see the module text)."""
    config = config or CorrelatorConfig()
    values = np.ascontiguousarray(curves.values, dtype=np.float32)
    if values.ndim != 2:
        raise ValueError(f"match curves have shape {values.shape}; expected (F, D)")
    F = values.shape[0]
    K = int(config.max_hypotheses)
    d = np.empty((F, K), np.float32)
    w = np.empty((F, K), np.float32)
    m = np.empty((F, K), np.float32)
    npk = np.empty(F, np.int32)
    rule = peak_kernels.make_peak_rule(
        curves.d_lo,
        K,
        config.cscale,
        config.min_probability,
        config.subpixel,
        config.null_measure,
        config.peak_merge_px,
        config.cscale_offset,
        config.uniqueness_ratio,
        config.uniqueness_margin,
        config.max_best_measure,
        config.outlier_probability,
    )
    extract = peak_kernels.extract_peaks if simd.enabled() else peak_kernels.extract_peaks_portable
    kept = extract(values, rule, d, w, m, npk)
    unselected = int(np.count_nonzero(kept < 0))
    return Hypotheses(d, w, m, np.maximum(kept, 0, out=kept), npk, unselected)  # kept: int32


def _back_search(src, dst, px, idx, d_best, d_range, cc, sign, sums):
    """The left-right check's search of features idx whose best disparity is d_best (float32):
    the best match's window searched back in the feature's image. Returns (d_back, inside):
    the back search's best disparity, and whether the best match lies inside the image."""
    xb, y, inside = hypothesis_kernels.back_check_pixels(
        px, idx, d_best, int(sign), int(src.shape[1])
    )
    lo, hi = d_range
    back = (sums[1], sums[0])
    curves = _correlate_xy(dst, src, xb, y, lo, hi, cc, -sign, back, shift=cc.cross_check_shift)
    return best_disparity(curves, bool(cc.subpixel)), inside


def _back_match_ok(src, dst, px, idx, d_best, d_range, cc, sign, sums) -> np.ndarray:
    """Whether features idx pass the left-right check: the back search lands within
    cross_check_px of d_best."""
    d_back, inside = _back_search(src, dst, px, idx, d_best, d_range, cc, sign, sums)
    return inside & (np.abs(d_back - d_best) <= cc.cross_check_px)


def _cross_check(src, dst, px, hyp: Hypotheses, d_range, cc, sign, sums) -> int:
    """Drop (in place) the hypotheses of features whose best match does not match back."""
    idx, d_best = hypothesis_kernels.matched_best(hyp.count, hyp.disparity)
    if idx.size == 0:
        return 0
    d_back, inside = _back_search(src, dst, px, idx, d_best, d_range, cc, sign, sums)
    return int(
        hypothesis_kernels.back_check_drop(
            d_back, d_best, inside, float(cc.cross_check_px), idx, hyp.disparity, hyp.weight,
            hyp.measure, hyp.count,
        )
    )  # fmt: skip


def _checked_peaks(src, dst, px, curves: Curves, d_range, cc, sign, sums) -> tuple[Hypotheses, int]:
    """peaks() then the left-right check, in the cheaper order when no selection runs: the check
    first, on each curve's best position (curve_argmin: extract_peaks' first hypothesis, same
    float32 value), then the peaks of the curves it keeps only. The same hypotheses either way."""
    if not _checks_first(cc):
        hyp = peaks(curves, cc)
        dropped = (
            _cross_check(src, dst, px, hyp, d_range, cc, sign, sums) if cc.cross_check_px > 0 else 0
        )
        return hyp, dropped
    F = curves.values.shape[0]
    d_first = best_disparity(curves, bool(cc.subpixel)).astype(np.float32)
    idx = np.nonzero(np.isfinite(d_first))[0]
    ok = _back_match_ok(src, dst, px, idx, d_first[idx], d_range, cc, sign, sums)
    kept = idx[ok]
    sub = peaks(Curves(curves.values[kept], curves.d_lo), cc)
    K = int(cc.max_hypotheses)
    hyp = Hypotheses(
        np.full((F, K), np.nan, np.float32),
        np.zeros((F, K), np.float32),
        np.full((F, K), np.nan, np.float32),
        np.zeros(F, np.int32),
        np.zeros(F, np.int32),
        sub.unselected,
    )
    hyp.disparity[kept] = sub.disparity
    hyp.weight[kept] = sub.weight
    hyp.measure[kept] = sub.measure
    hyp.count[kept] = sub.count
    hyp.peaks[kept] = sub.peaks  # the dropped curves' peaks are not counted (0)
    return hyp, int(idx.size - kept.size)


def _checks_first(cc: CorrelatorConfig) -> bool:
    """Whether _checked_peaks runs the left-right check before the peaks (no selection)."""
    return cc.cross_check_px > 0 and not (cc.uniqueness_ratio > 0 or cc.max_best_measure > 0)


def _peak_stats(npk: np.ndarray) -> tuple[float, int]:
    """(the mean over the curves with peaks, how many have some) of the peak counts npk (>= 0):
    the zeros add nothing to the sum, so no selection is needed."""
    counted = int(np.count_nonzero(npk))
    return (int(npk.sum(dtype=np.int64)) / counted if counted else 0.0), counted


def half_image_features(
    left: np.ndarray, right: np.ndarray, config: StereoConfig
) -> tuple[Features, Features]:
    """Interest features of the left and right images (float32, checked: check_pair's) under the
    configured scheme."""
    W = left.shape[1]
    ic = config.interest
    if ic.scheme == "half":
        fl = interest.select_grey(left, ic, x_range=(W // 2, W))
        fr = interest.select_grey(right, ic, x_range=(0, W // 2))
    elif ic.scheme == "full_left":
        fl = interest.select_grey(left, ic)
        fr = Features.empty()
    else:
        fl = interest.select_grey(left, ic)
        fr = interest.select_grey(right, ic)
    return fl, fr


def match_pair(
    left_rect: np.ndarray,
    right_rect: np.ndarray,
    rig: StereoRig | None,
    config: StereoConfig | None = None,
    *,
    return_curves: bool = False,
    features: tuple[Features, Features] | None = None,
    check_images: bool = True,
) -> MatchResult:
    """Interest operator + correlator on a rectified pair: features and weighted hypotheses.

    The rig's rectified geometry bounds the disparity search through config's depth range unless
    config.disparity_range is set (rig may then be None). features overrides the interest operator's choice.
    check_images=False: the pair comes from Rectifier.rectify or check_pair and is not converted
    or scanned again (its form is still checked).
    """
    config, a, b, d_range = _prepared(left_rect, right_rect, rig, config, check_images)
    fl, fr = features if features is not None else half_image_features(a, b, config)
    return _match_features(a, b, fl, fr, d_range, config, return_curves)


def match_pair_parts(
    left_rect: np.ndarray,
    right_rect: np.ndarray,
    rig: StereoRig | None,
    config: StereoConfig | None = None,
    *,
    parts: int,
    taper: float = 1.0,
    return_curves: bool = False,
    check_images: bool = True,
) -> Iterator[MatchResult]:
    """match_pair in `parts` pieces, for a consumer that takes each piece while the next is
    matched: the interest operator once, then its features (the left image's first, as
    match_pair orders them) in `parts` runs, each correlated on its own; each run holds `taper`
    times the features of the one before (1: equal runs; less makes the last run short, so that a
    consumer working on the runs as they come finishes soon after the matcher).
    Every piece is yielded, empty ones too; MatchResult.concat of them is match_pair's result
    for the pair (each feature's correlation and selection depend on that feature alone)."""
    if isinstance(parts, bool) or not isinstance(parts, (int, np.integer)) or parts < 1:
        raise ValueError(f"parts must be a positive integer, got {parts!r}")
    if not 0.0 < taper <= 1.0:
        raise ValueError(f"taper must lie in (0, 1], got {taper!r}")
    config, a, b, d_range = _prepared(left_rect, right_rect, rig, config, check_images)
    fl, fr = half_image_features(a, b, config)
    n_left, n = len(fl), len(fl) + len(fr)
    shares = np.cumsum(float(taper) ** np.arange(int(parts)))
    cuts = np.concatenate([[0], np.round(n * shares / shares[-1])]).astype(np.int64)

    def pieces() -> Iterator[MatchResult]:
        # the sliding sums once, on every feature row (a row's sums do not depend on the others)
        sums = _row_sums(a, b, fl, fr, config)
        for start, stop in itertools.pairwise(cuts):
            take_l = np.arange(min(start, n_left), min(stop, n_left))
            take_r = np.arange(max(start, n_left), max(stop, n_left)) - n_left
            yield _match_features(
                a, b, fl.take(take_l), fr.take(take_r), d_range, config, return_curves, sums
            )

    return pieces()  # the arguments are checked, and the interest operator run, at the call


def _prepared(left_rect, right_rect, rig, config, check_images=True):
    config = config or StereoConfig()
    config.validate()
    a, b = (check_pair if check_images else checked_pair)(left_rect, right_rect)
    if rig is not None and (a.shape[1] != rig.width or a.shape[0] != rig.height):
        raise ValueError(
            f"images are {a.shape[1]} x {a.shape[0]} but the geometry is {rig.width} x {rig.height}"
        )
    return config, a, b, search_range(rig, config)


def _row_sums(a, b, fl: Features, fr: Features, config: StereoConfig):
    """Both images' sliding window sums on the feature rows only: every search stays on its row."""
    h = config.correlator.window // 2
    rows = window_kernels.feature_rows(fl.px, fr.px, a.shape[0])
    return window_kernels.box_sum_rows(a, h, rows), window_kernels.box_sum_rows(b, h, rows)


def _match_features(
    a: np.ndarray,
    b: np.ndarray,
    fl: Features,
    fr: Features,
    d_range: tuple[int, int],
    config: StereoConfig,
    return_curves: bool,
    sums: tuple[np.ndarray, np.ndarray] | None = None,
) -> MatchResult:
    """sums: both images' sliding sums on (at least) these features' rows (_row_sums)."""
    lo, hi = d_range
    cc = config.correlator
    if sums is None:
        sums = _row_sums(a, b, fl, fr, config)
    pl = fl.px.astype(np.int64)
    pr = fr.px.astype(np.int64)
    best = _checks_first(cc)  # the check starts from each curve's lowest value
    cl = _correlate(a, b, pl, lo, hi, cc, -1, sums, best)
    cr = _correlate(b, a, pr, lo, hi, cc, +1, (sums[1], sums[0]), best)
    hl, dropped_l = _checked_peaks(a, b, fl.px, cl, (lo, hi), cc, -1, sums)
    hr, dropped_r = _checked_peaks(b, a, fr.px, cr, (lo, hi), cc, +1, (sums[1], sums[0]))
    unselected = hl.unselected + hr.unselected
    dropped = dropped_l + dropped_r
    F_l = len(fl)
    feat_px = np.concatenate([fl.px, fr.px]).astype(np.int32, copy=False)
    feat_source = np.zeros(F_l + len(fr), np.uint8)
    feat_source[F_l:] = 1
    K = cc.max_hypotheses
    fid, feature_px, d_rows, w_rows, m_rows, rank = hypothesis_kernels.gather_hypotheses(
        hl.disparity, hl.weight, hl.measure, fl.px, hr.disparity, hr.weight, hr.measure, fr.px
    )
    computed = cl.computed + cr.computed
    rejected = cl.rejected + cr.rejected
    peaks_mean, peaks_counted = _peak_stats(np.concatenate([hl.peaks, hr.peaks]))
    result = MatchResult(
        feat_px=feat_px,
        feat_source=feat_source,
        feat_strength=np.concatenate([fl.strength, fr.strength]).astype(np.float32, copy=False),
        feat_strong=np.concatenate([fl.strong, fr.strong]),
        feature_id=fid,
        feature_px=feature_px,
        disparity=d_rows,
        weight=w_rows,
        measure=m_rows,
        rank=rank,
        d_range=(lo, hi),
        k=K,
        curves=np.concatenate([cl.values, cr.values]) if return_curves else None,
        stats={
            "features_left": F_l,
            "features_right": len(fr),
            "positions_computed": computed,
            "positions_rejected_by_means": rejected,
            "rejected_fraction": rejected / max(1, computed + rejected),
            "cross_check_dropped": dropped,
            "selection_dropped": unselected,
            # over the curves weighed (with the selection off, those the left-right check kept)
            "peaks_mean": peaks_mean,
            "peaks_counted": peaks_counted,
        },
    )
    return result
