"""Plain numpy references of the localize kernels, written for clarity, not speed."""

from __future__ import annotations

import itertools
import math

import numpy as np


def fields(evidence, occ_lo, occ_hi, free_lo, free_hi):
    e = evidence.astype(np.float64)
    occ = np.clip((e - occ_lo) / (occ_hi - occ_lo), 0, 1)
    free = np.clip((-e - free_lo) / (free_hi - free_lo), 0, 1)
    return occ.astype(np.float32), free.astype(np.float32)


def soften(a, neighbour):
    p = np.pad(a, 1, constant_values=0)
    m = np.zeros_like(a)
    nx, ny, nz = a.shape
    for dx, dy, dz in itertools.product(range(3), repeat=3):
        m = np.maximum(m, p[dx : dx + nx, dy : dy + ny, dz : dz + nz])
    return np.maximum(a, neighbour * m)


def pool(a, op, axes=(0, 1, 2)):
    """2x pooling over the given axes; cells beyond the array: left out of max, 0 in the mean."""
    shape = [-(-s // 2) if ax in axes else s for ax, s in enumerate(a.shape)]
    pad = [(0, 2 * s - a.shape[ax]) if ax in axes else (0, 0) for ax, s in enumerate(shape)]
    p = np.pad(a.astype(np.float64), pad, constant_values=0.0)
    new = []
    for ax, s in enumerate(shape):
        new += [s, 2] if ax in axes else [s, 1]
    r = p.reshape(new)
    red = tuple(2 * i + 1 for i in range(3))
    if op == "max":
        return r.max(axis=red).astype(np.float32)
    return (r.sum(axis=red) / 8.0).astype(np.float32)


def dilate_xy(a):
    nx, ny, nz = a.shape
    p = np.pad(a, ((1, 1), (1, 1), (0, 0)), constant_values=0)
    out = np.zeros((nx + 1, ny + 1, nz), a.dtype)
    for dx, dy in itertools.product(range(2), repeat=2):
        out = np.maximum(out, p[dx : dx + nx + 1, dy : dy + ny + 1])
    return out


def lookup_nearest(field, x):
    i = np.floor(x).astype(np.int64)
    ok = np.all((i >= 0) & (i < np.array(field.shape)), axis=1)
    out = np.zeros(len(x))
    out[ok] = field[i[ok, 0], i[ok, 1], i[ok, 2]]
    return out


def lookup_trilinear(field, x):
    u = x - 0.5
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    out = np.zeros(len(x))
    for corner in itertools.product((0, 1), repeat=3):
        c = np.array(corner)
        idx = i0 + c
        w = np.prod(np.where(c == 1, f, 1 - f), axis=1)
        ok = np.all((idx >= 0) & (idx < np.array(field.shape)), axis=1)
        v = np.zeros(len(x))
        v[ok] = field[idx[ok, 0], idx[ok, 1], idx[ok, 2]]
        out += w * v
    return out


def score(occ, free, pts, weights, kinds, R, t, lam, trilinear):
    """Weighted agreement; R and t in cell units (as the kernel takes them)."""
    x = pts @ R.T + t
    look = lookup_trilinear if trilinear else lookup_nearest
    o, f = look(occ, x), look(free, x)
    v = np.where(kinds == 1, o - lam * f, f - lam * o)
    return float((weights * v).sum()), v


def brute_force_search(occ, free, pts, weights, kinds, yaws, t0, W, lam):
    """Every (yaw, dx, dy) of the search lattice scored as the B&B leaves are (nearest cells of the
    rotated points, free samples counted only against occupied cells): the best (score, r, mx, my)."""
    best = (-math.inf, -1, -1, -1)
    for r, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        x = (
            np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1], pts[:, 2]], 1)
            + t0
        )
        b = np.floor(x).astype(np.int64) - np.array([W, W, 0])
        for mx in range(2 * W + 1):
            for my in range(2 * W + 1):
                cell = b + np.array([mx, my, 0])
                o = lookup_nearest(occ, cell + 0.5)
                f = lookup_nearest(free, cell + 0.5)
                v = np.where(kinds == 1, o - lam * f, -lam * o)
                total = float((weights * v).sum())
                if total > best[0] + 1e-9:
                    best = (total, r, mx, my)
    return best
