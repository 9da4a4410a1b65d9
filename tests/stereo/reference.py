"""Plain numpy references of the stereo kernels (slow, obvious, for comparison only)."""

from __future__ import annotations

import math

import numpy as np


def feature_rows(px_a: np.ndarray, px_b: np.ndarray, H: int) -> np.ndarray:
    ys = np.concatenate([px_a[:, 1], px_b[:, 1]]).astype(np.int64)
    return np.unique(ys[(ys >= 0) & (ys < H)])


def box_sum(img: np.ndarray, h: int) -> np.ndarray:
    img = np.asarray(img, np.float64)
    H, W = img.shape
    side = 2 * h + 1
    out = np.full((H, W), np.nan)
    if side > H or side > W:
        return out
    win = np.lib.stride_tricks.sliding_window_view(img, (side, side))
    out[h : H - h, h : W - h] = win.sum(axis=(2, 3))
    return out


def interest_raw(img: np.ndarray, w: int, full: bool) -> np.ndarray:
    img = np.asarray(img, np.float64)
    ny, nx = img.shape[0] // w, img.shape[1] // w
    out = np.full((ny, nx), np.nan)
    for by in range(ny):
        for bx in range(nx):
            a = img[by * w : (by + 1) * w, bx * w : (bx + 1) * w]
            if np.isnan(a).any():
                continue
            hz = np.mean(np.diff(a, axis=1) ** 2)
            if not full:
                out[by, bx] = hz
                continue
            vt = np.mean(np.diff(a, axis=0) ** 2)
            d1 = np.mean((a[1:, 1:] - a[:-1, :-1]) ** 2)
            d2 = np.mean((a[1:, :-1] - a[:-1, 1:]) ** 2)
            out[by, bx] = min(hz, vt, d1, d2)
    return out


def highpass(raw: np.ndarray) -> np.ndarray:
    ny, nx = raw.shape
    out = np.full((ny, nx), np.nan)
    for i in range(ny):
        for j in range(nx):
            if np.isnan(raw[i, j]):
                continue
            nb = raw[max(0, i - 1) : i + 2, max(0, j - 1) : j + 2].astype(np.float64).copy()
            ci, cj = i - max(0, i - 1), j - max(0, j - 1)
            nb[ci, cj] = np.nan
            vals = nb[np.isfinite(nb)]
            if vals.size:
                out[i, j] = raw[i, j] - vals.mean()
    return out


def chosen_windows(raw, hp, min_raw, w, off, x_off, x_lo, x_hi):
    with np.errstate(invalid="ignore"):
        keep = (hp > 0) & (raw >= min_raw)
    by, bx = np.nonzero(keep)
    px = np.stack([bx * w + off + x_off, by * w + off], axis=1).astype(np.int32)
    inside = (px[:, 0] >= x_lo) & (px[:, 0] < x_hi)
    return px[inside], hp[by, bx].astype(np.float32)[inside], raw[by, bx].astype(np.float32)[inside]


def _measure(a: np.ndarray, b: np.ndarray, adjusted: bool) -> float:
    n = a.size
    m = float(np.sum((a - b) ** 2))
    if adjusted:
        m -= float((a.sum() - b.sum()) ** 2) / n
        m = max(m, 0.0)
    return m / n


def match_curves(src, dst, px, py, d_lo, n_d, sign, h, thr_sum, adjusted, sx=0, sy=0):
    """Curves by direct window extraction; shifts sx, sy give the shiftable-window measure."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    H, W = dst.shape
    out = np.full((len(px), n_d), np.nan)
    rx, ry = h + sx, h + sy
    for i, (x, y) in enumerate(zip(px, py, strict=True)):
        if y < ry or y >= H - ry or x < rx or x >= src.shape[1] - rx:
            continue
        ca = src[y - h : y + h + 1, x - h : x + h + 1]
        if np.isnan(ca).any():
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < rx or xb >= W - rx:
                continue
            cb = dst[y - h : y + h + 1, xb - h : xb + h + 1]
            if np.isnan(cb).any():
                continue
            if thr_sum > 0 and abs(ca.sum() - cb.sum()) > thr_sum:
                continue
            best = math.inf
            for oy in range(-sy, sy + 1):
                for ox in range(-sx, sx + 1):
                    a = src[y + oy - h : y + oy + h + 1, x + ox - h : x + ox + h + 1]
                    b = dst[y + oy - h : y + oy + h + 1, xb + ox - h : xb + ox + h + 1]
                    if np.isnan(a).any() or np.isnan(b).any():
                        continue
                    best = min(best, _measure(a, b, adjusted))
            if best < math.inf:
                out[i, k] = best
    return out


def match_volume_2d(src, dst, px, py, d_lo, n_d, sign, h, max_dy, thr_sum, adjusted):
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    H, W = dst.shape
    out = np.full((len(px), n_d, 2 * max_dy + 1), np.nan)
    for i, (x, y) in enumerate(zip(px, py, strict=True)):
        if y < h or y >= src.shape[0] - h or x < h or x >= src.shape[1] - h:
            continue
        a = src[y - h : y + h + 1, x - h : x + h + 1]
        if np.isnan(a).any():
            continue
        for k in range(n_d):
            xb = x + sign * (d_lo + k)
            if xb < h or xb >= W - h:
                continue
            for j in range(2 * max_dy + 1):
                yb = y + j - max_dy
                if yb < h or yb >= H - h:
                    continue
                b = dst[yb - h : yb + h + 1, xb - h : xb + h + 1]
                if np.isnan(b).any():
                    continue
                if thr_sum > 0 and abs(a.sum() - b.sum()) > thr_sum:
                    continue
                out[i, k, j] = _measure(a, b, adjusted)
    return out


def extract_peaks(
    curves,
    d_lo,
    K,
    cscale,
    min_p,
    subpixel,
    null_measure=-1.0,
    merge_px=0,
    rel_offset=-1.0,
    uniq_ratio=0.0,
    uniq_margin=0.5,
    max_best=0.0,
    outlier_p=0.0,
):
    """(disparity, weight, measure, npeaks) per curve, best first; npeaks -1 - n when the
    selection drops the curve (not distinct, or a poor best match)."""
    results = []
    for c in np.asarray(curves, np.float64):
        D = c.size
        peaks = []
        for k in range(D):
            v = c[k]
            if np.isnan(v):
                continue
            left_ok = k == 0 or np.isnan(c[k - 1]) or v < c[k - 1]
            right_ok = k == D - 1 or np.isnan(c[k + 1]) or v <= c[k + 1]
            if left_ok and right_ok:
                peaks.append((v, k))
        if not peaks:
            results.append(([], [], [], 0))
            continue
        vmin = min(v for v, _ in peaks)
        if np.isfinite(c).any():
            kb = int(np.nanargmin(c))
            others = [v for v, k in peaks if abs(k - kb) > merge_px]
            m2 = min(others) if others else np.inf
            if (max_best > 0 and vmin > max_best) or (
                uniq_ratio > 0 and not m2 >= uniq_ratio * vmin + uniq_margin
            ):
                results.append(([], [], [], -1 - len(peaks)))
                continue
        cs = cscale * (vmin + rel_offset) if rel_offset > 0 else cscale
        groups = []  # [k, v, mass] in order of measure
        total = 0.0
        for v, k in sorted(peaks):
            pr = np.exp(-(v - vmin) / cs)
            total += pr
            near = [g for g in groups if abs(g[0] - k) <= merge_px] if merge_px > 0 else []
            if near:
                min(near, key=lambda g: abs(g[0] - k))[2] += pr
            else:
                groups.append([k, v, pr])
        if null_measure > 0:
            total += np.exp(-(null_measure - vmin) / cs)
        ds, ws, ms = [], [], []
        for k, v, mass in groups[:K]:
            p = mass / total * (1 - outlier_p)
            if p < min_p:
                break
            d = float(d_lo + k)
            if subpixel and 0 < k < D - 1 and np.isfinite(c[k - 1]) and np.isfinite(c[k + 1]):
                den = c[k - 1] - 2 * c[k] + c[k + 1]
                if den > 0:
                    d += float(np.clip(0.5 * (c[k - 1] - c[k + 1]) / den, -0.5, 0.5))
            ds.append(d)
            ws.append(p)
            ms.append(v)
        results.append((ds, ws, ms, len(peaks)))
    return results


def gather_hypotheses(d_l, w_l, m_l, px_l, d_r, w_r, m_r, px_r):
    """The (F, K) hypothesis slots of both images as rows, by np.nonzero over the stacked arrays."""
    disp = np.concatenate([d_l, d_r])
    px = np.concatenate([px_l, px_r]).astype(np.int64)
    fid, rank = np.nonzero(np.isfinite(disp))
    d = disp[fid, rank]
    fx = px[fid, 0].astype(np.float32)
    fx = np.where(fid >= d_l.shape[0], fx + d, fx)
    fpx = np.stack([fx, px[fid, 1].astype(np.float32)], axis=1)
    w = np.concatenate([w_l, w_r])[fid, rank]
    m = np.concatenate([m_l, m_r])[fid, rank]
    return fid, fpx, d, w, m, rank


def triangulate_rows(px, d, fx, fy, cx, cy, baseline, T_wl):
    px = np.asarray(px, np.float64)
    d = np.asarray(d, np.float64)
    ok = np.isfinite(d) & (d > 0) & np.isfinite(px).all(axis=1)
    keep = np.nonzero(ok)[0]
    d, px = d[ok], px[ok]
    z = fx * baseline / d
    p = np.stack([(px[:, 0] - cx) * z / fx, (px[:, 1] - cy) * z / fy, z], axis=1)
    ends = p @ T_wl[:3, :3].T + T_wl[:3, 3]
    fb = fx * baseline
    with np.errstate(divide="ignore"):
        far = np.where(d > 1.0, fb / np.maximum(d - 1.0, 1e-12), np.inf)
    return keep, ends, z, np.stack([fb / (d + 1.0), far], axis=1)


def remap_bilinear(src: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """src (float32) sampled bilinearly at (map_x, map_y); NaN where one of the four pixels
    lies outside or the point is not finite. float32 arithmetic in the kernel's order."""
    src = np.asarray(src, np.float32)
    H, W = src.shape
    mx = np.asarray(map_x, np.float32)
    my = np.asarray(map_y, np.float32)
    with np.errstate(invalid="ignore"):
        xf = np.floor(mx)
        yf = np.floor(my)
        ok = (xf >= 0) & (yf >= 0) & (xf <= W - 2) & (yf <= H - 2)
        u = np.where(ok, mx - xf, 0).astype(np.float32)
        v = np.where(ok, my - yf, 0).astype(np.float32)
    i = np.where(ok, xf, 0).astype(np.int64)
    j = np.where(ok, yf, 0).astype(np.int64)
    i1 = np.minimum(i + 1, W - 1)
    j1 = np.minimum(j + 1, H - 1)
    a, b, c, d = src[j, i], src[j, i1], src[j1, i], src[j1, i1]
    top = a + u * (b - a)
    bot = c + u * (d - c)
    with np.errstate(invalid="ignore"):
        out = top + v * (bot - top)
    return np.where(ok, out, np.float32(np.nan)).astype(np.float32)


def matched_best(count, disparity):
    idx = np.flatnonzero(count > 0).astype(np.int64)
    return idx, disparity[idx, 0].astype(np.float32)


def back_check_pixels(px, idx, d_best, sign, W):
    x = px[idx, 0].astype(np.int64)
    with np.errstate(invalid="ignore"):
        finite = np.abs(d_best) <= 1e15
        xb = x + sign * np.round(np.where(finite, d_best, 0)).astype(np.int64)
    inside = finite & (xb >= 0) & (xb < W)
    return np.where(inside, xb, x), px[idx, 1].astype(np.int64), inside


def back_check_drop(d_back, d_best, inside, tol, idx, disparity, weight, measure, count):
    with np.errstate(invalid="ignore"):
        ok = inside & (np.abs(d_back - d_best.astype(np.float64)) <= tol)
    bad = idx[~ok]
    disparity[bad] = np.nan
    weight[bad] = 0.0
    measure[bad] = np.nan
    count[bad] = 0
    return int(bad.size)
