"""A cell's update: the saturating addition of evidence, and forgetting's trim of the old
evidence on a cell's first touch in a sensing (a mark per cell holds the sensing's stamp)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def decayed(v, keep):
    """v with a proportion trimmed: |v| * keep / 65536 rounded toward zero (keep < 65536)."""
    if v >= 0:
        return (v * keep) >> 16
    return -(((-v) * keep) >> 16)


@njit(cache=True, nogil=True, inline="always")
def add_plain(flat, mflat, idx, value, lo, hi, keep, stamp):
    """Saturating add (no forgetting)."""
    v = np.int32(flat[idx]) + value
    if v < lo:
        v = lo
    elif v > hi:
        v = hi
    flat[idx] = v


@njit(cache=True, nogil=True, inline="always")
def add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp):
    """Saturating add after trimming the cell's old evidence on its first touch this sensing."""
    v = np.int32(flat[idx])
    if mflat[idx] != stamp:
        mflat[idx] = stamp
        v = decayed(v, keep)
    v += value
    if v < lo:
        v = lo
    elif v > hi:
        v = hi
    flat[idx] = v


@njit(cache=True, nogil=True, inline="always")
def add_cell(flat, mflat, idx, value, lo, hi, keep, stamp, forgetting):
    """add_forgetting where forgetting, else add_plain."""
    if forgetting:
        add_forgetting(flat, mflat, idx, value, lo, hi, keep, stamp)
    else:
        add_plain(flat, mflat, idx, value, lo, hi, keep, stamp)
