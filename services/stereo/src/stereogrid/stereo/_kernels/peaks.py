"""Peaks of the match curves as weighted distance hypotheses, and each curve's best position."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from stereogrid.stereo._kernels import peak_lanes, peak_twins
from stereogrid.stereo._kernels.lanes import CHUNK


class PeakRule(NamedTuple):
    """How extract_peaks turns a curve into hypotheses (see it for each field's meaning). Build it
    with make_peak_rule(), which gives every field the type the compiled kernels take."""

    d_lo: int
    K: int
    cscale: float
    min_p: float
    subpixel: bool
    null_measure: float = -1.0
    merge_px: int = 0
    rel_offset: float = -1.0
    uniq_ratio: float = 0.0
    uniq_margin: float = 0.5
    max_best: float = 0.0
    outlier_p: float = 0.0


def make_peak_rule(d_lo, K, cscale, min_p, subpixel, null_measure=-1.0, merge_px=0, rel_offset=-1.0,
              uniq_ratio=0.0, uniq_margin=0.5, max_best=0.0, outlier_p=0.0) -> PeakRule:  # fmt: skip
    """A PeakRule of Python ints, floats and a bool (one compiled specialisation)."""
    return PeakRule(
        int(d_lo), int(K), float(cscale), float(min_p), bool(subpixel), float(null_measure),
        int(merge_px), float(rel_offset), float(uniq_ratio), float(uniq_margin), float(max_best),
        float(outlier_p),
    )  # fmt: skip


@njit(cache=True, inline="always")
def subpixel_d(curves, i, kb, best, d_lo, subpixel):
    """The disparity of curve i's minimum at position kb, value `best` (parabolic sub-pixel when
    asked and both neighbours exist). The curves are indexed in place: a row view per curve
    costs its reference counting (argmin_disparity 27 -> 6 us on 1,900 curves)."""
    D = curves.shape[1]
    d = float(d_lo + kb)
    if subpixel and 0 < kb < D - 1:
        a = curves[i, kb - 1]
        b = curves[i, kb + 1]
        if not (math.isnan(a) or math.isnan(b)):
            den = a - 2.0 * best + b
            if den > 0.0:
                off = 0.5 * (a - b) / den
                if off > 0.5:
                    off = 0.5
                elif off < -0.5:
                    off = -0.5
                d += off
    return d


@njit(cache=True, inline="always")
def band_bits(k0, kb, merge_px):
    """Bits of the chunk starting at k0 for the positions within merge_px of kb."""
    lo = max(kb - merge_px - k0, 0)
    hi = min(kb + merge_px - k0, CHUNK - 1)
    if lo > hi:
        return 0
    return ((1 << (hi - lo + 1)) - 1) << lo


def _make_extract_peaks(lanes):
    """extract_peaks(curves, rule, out_d, out_w, out_m, out_npeaks) over the lanes module given
    (peak_lanes or peak_twins: the same values).

    Peaks (local minima) of each match curve as up to K weighted hypotheses, with the fields of
    rule (a PeakRule): p_rel = exp(-(m/n) / cscale) for every peak, normalised over all peaks of
    the curve; the K most probable with p >= min_p are kept, best first. out_d: disparity
    (parabolic sub-pixel when subpixel and both neighbours exist), out_w: normalised probability,
    out_m: m/n at the peak, out_npeaks: number of peaks found. Unused slots hold NaN (d, m) and 0
    (w). Returns the number of hypotheses per curve.

    null_measure > 0 adds a "no true match among the peaks" term exp(-null_measure / cscale) to
    the normalisation, so a feature whose best match is poor keeps less than all of its
    probability. merge_px > 0 folds a peak lying within merge_px positions of a better peak into
    that peak (its p_rel is added to it): two minima a pixel or two apart are one distance
    hypothesis. rel_offset > 0 makes the scale relative to the curve's best match: p_rel =
    exp(-(m/n) / C) with C = cscale * (m_best/n + rel_offset) (cscale then dimensionless), the same
    C in the null term: a low-texture feature's small absolute gaps between peaks count as much as
    a textured feature's large ones.

    outlier_p: the probability, before looking at the curve, that none of its peaks is the true
    match (an occlusion, a depth edge, a repeated texture); every weight is scaled by 1 -
    outlier_p.

    Feature selection (before any weighting): with m1 the curve's lowest value and m2 the lowest
    peak more than merge_px positions from m1's first position (inf when none), a curve with
    uniq_ratio > 0 and not m2 >= uniq_ratio * m1 + uniq_margin (not distinct), or with
    max_best > 0 and m1 > max_best (a poor best match), keeps no hypothesis and returns -1.
    """

    @njit(cache=True)
    def extract_peaks(curves, rule, out_d, out_w, out_m, out_npeaks):
        (d_lo, K, cscale, min_p, subpixel, null_measure, merge_px, rel_offset, uniq_ratio,
         uniq_margin, max_best, outlier_p) = rule  # fmt: skip
        N, D = curves.shape
        kept = np.zeros(N, dtype=np.int32)
        pk = np.empty(D, dtype=np.int64)
        pv = np.empty(D)
        acc_k = np.empty(D, dtype=np.int64)
        acc_v = np.empty(D)
        acc_w = np.empty(D)
        order = np.empty(D, dtype=np.int64)
        n_chunks = (D + CHUNK - 1) // CHUNK
        masks = np.empty(n_chunks, dtype=np.int64)
        starts = np.empty(n_chunks, dtype=np.int64)
        selecting = uniq_ratio > 0.0 or max_best > 0.0
        out_d[:, :K] = np.nan  # the unused slots, all at once (a curve's own stores took longer)
        out_w[:, :K] = 0.0
        out_m[:, :K] = np.nan
        for i in range(N):
            npk = 0
            cmin = np.inf
            tested = False
            if D >= CHUNK:  # the peaks of CHUNK positions at a time, as bit masks
                nch = 0
                k0 = 0
                done = 0
                count = 0
                low = np.float32(np.inf)
                while k0 < D:
                    if k0 + CHUNK > D:
                        k0 = D - CHUNK  # overlaps the chunk before: its lanes are shifted out below
                    m = lanes.peak_mask(curves, i, k0, D)
                    masks[nch] = m
                    starts[nch] = k0
                    count += lanes.bit_count(m >> (done - k0))
                    v = lanes.masked_min(curves, i, k0, m)  # a lane seen twice changes no minimum
                    low = v if v < low else low
                    nch += 1
                    done = k0 + CHUNK
                    k0 += CHUNK
                if count == 0:
                    out_npeaks[i] = 0
                    continue
                cmin = float(low)
                if selecting:
                    # the selection from the masks, before any peak is listed: most curves fail it
                    drop = max_best > 0.0 and cmin > max_best
                    if not drop and uniq_ratio > 0.0:
                        kb = -1  # the first position of the lowest peak
                        for ch in range(nch):
                            e = lanes.equal_mask(curves, i, starts[ch], low) & masks[ch]
                            if e:
                                kb = starts[ch] + lanes.lowest_bit(e)
                                break
                        m2 = np.float32(np.inf)
                        for ch in range(nch):
                            far = masks[ch] & ~band_bits(starts[ch], kb, merge_px)
                            v = lanes.masked_min(curves, i, starts[ch], far)
                            m2 = v if v < m2 else m2
                        drop = not (m2 >= uniq_ratio * cmin + uniq_margin)
                    if drop:
                        out_npeaks[i] = count
                        kept[i] = -1
                        continue
                    tested = True
                # with min_p > 0, only the peaks that can get a weight are listed (see below): a
                # float32 bound a little above the exact test's, which the listed peaks then pass
                # (curves from the correlator are >= 0; other values are listed whole)
                live = np.float32(np.inf)
                if min_p > 0.0 and cmin >= 0.0:
                    cs = cscale * (cmin + rel_offset) if rel_offset > 0.0 else cscale
                    if cs > 0.0:
                        live = np.float32((cmin + 40.0 * cs) * (1.0 + 1e-6) + 1e-30)
                done = 0
                for ch in range(nch):
                    k0 = starts[ch]
                    m = masks[ch]
                    if live < np.inf:
                        m &= lanes.less_mask(curves, i, k0, live)
                    m >>= done - k0
                    while m:
                        b = lanes.lowest_bit(m)
                        m &= m - 1
                        k = done + b
                        pk[npk] = k
                        pv[npk] = curves[i, k]
                        npk += 1
                    done = k0 + CHUNK
            else:
                # branch-free: every position is written, and the count moves on only past a peak
                for k in range(D):
                    v = curves[i, k]
                    lv = curves[i, k - 1] if k > 0 else np.float32(np.nan)
                    rv = curves[i, k + 1] if k < D - 1 else np.float32(np.nan)
                    is_peak = (v == v) & ((lv != lv) | (v < lv)) & ((rv != rv) | (v <= rv))
                    pk[npk] = k
                    pv[npk] = v
                    npk += 1 if is_peak else 0
                    cmin = v if (is_peak & (v < cmin)) else cmin
                count = npk
            out_npeaks[i] = count  # every peak, listed or not
            if npk == 0:
                continue
            if not tested and max_best > 0.0 and cmin > max_best:
                kept[i] = -1
                continue
            if not tested and uniq_ratio > 0.0:
                kb = -1
                for o in range(npk):
                    if pv[o] == cmin:
                        kb = pk[o]
                        break
                m2 = np.inf
                for o in range(npk):
                    if abs(pk[o] - kb) > merge_px and pv[o] < m2:
                        m2 = pv[o]
                if not (m2 >= uniq_ratio * cmin + uniq_margin):
                    kept[i] = -1
                    continue
            cs = cscale * (cmin + rel_offset) if rel_offset > 0.0 else cscale
            if min_p > 0.0:
                # A peak with z >= 40 (below) has p_rel 0: it adds nothing to the total or to the peak
                # it merges into, and its own entry comes after every positive one and is never kept
                # (w = 0 < min_p). Only the others are weighed (the same hypotheses, less sorting).
                n_live = 0
                for o in range(npk):
                    if (pv[o] - cmin) / cs < 40.0:
                        pk[n_live] = pk[o]
                        pv[n_live] = pv[o]
                        n_live += 1
                npk = n_live
            total = 0.0
            # the (few) peaks in order of measure, ties in position order (a stable argsort): each
            # peak's rank counted without branches (an insertion sort's mispredicted branches took
            # longer), no allocation per curve
            for o in range(npk):
                v = pv[o]
                r = 0
                for q in range(npk):
                    u = pv[q]
                    r += 1 if (u < v) | ((u == v) & (q < o)) else 0
                order[r] = o
            nacc = 0
            for o in range(npk):
                p = order[o]
                z = (pv[p] - cmin) / cs
                pr = math.exp(-z) if z < 40.0 else 0.0  # exp(-40): beyond float32 resolution
                total += pr
                target = -1
                if merge_px > 0:
                    dist = merge_px + 1
                    for a in range(nacc):
                        dd = abs(acc_k[a] - pk[p])
                        if dd <= merge_px and dd < dist:
                            dist = dd
                            target = a
                if target >= 0:
                    acc_w[target] += pr
                else:
                    acc_k[nacc] = pk[p]
                    acc_v[nacc] = pv[p]
                    acc_w[nacc] = pr
                    nacc += 1
            if null_measure > 0.0:
                z = (null_measure - cmin) / cs
                total += math.exp(-z) if z > -40.0 else math.exp(40.0)
            nsel = 0
            for a in range(min(K, nacc)):
                w = acc_w[a] / total * (1.0 - outlier_p)
                if w < min_p:
                    break
                bestv = acc_v[a]
                out_d[i, nsel] = subpixel_d(curves, i, acc_k[a], bestv, d_lo, subpixel)
                out_w[i, nsel] = w
                out_m[i, nsel] = bestv
                nsel += 1
            kept[i] = nsel
        return kept

    return extract_peaks


extract_peaks = _make_extract_peaks(peak_lanes)
extract_peaks_portable = _make_extract_peaks(peak_twins)


@njit(cache=True)
def curve_argmin(curves, d_lo, subpixel, out):
    """The best (lowest) position of each match curve as a disparity (parabolic sub-pixel when
    asked and both neighbours exist); NaN for a curve with no value. The same disparity as
    extract_peaks' first hypothesis."""
    N, D = curves.shape
    for i in range(N):
        best = np.inf
        kb = -1
        for k in range(D):
            v = curves[i, k]
            if v < best:
                best = v
                kb = k
        if kb < 0:
            out[i] = np.nan
            continue
        out[i] = subpixel_d(curves, i, kb, best, d_lo, subpixel)


@njit(cache=True)
def argmin_disparity(curves, best_k, d_lo, subpixel, out):
    """curve_argmin's disparities from positions already known (match_curves_strip's best_k)."""
    for i in range(curves.shape[0]):
        kb = best_k[i]
        if kb < 0:
            out[i] = np.nan
            continue
        out[i] = subpixel_d(curves, i, kb, float(curves[i, kb]), d_lo, subpixel)
