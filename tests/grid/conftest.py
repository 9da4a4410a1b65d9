"""kernel_path: a test that takes it runs once on each build of the grid's ray kernels, the one on
the hand-written vector operations and the one on their portable twins, whatever the
STEREOGRID_SIMD switch says (EvidenceGrid follows the switch, set here for the test)."""

from __future__ import annotations

import pytest

from stereogrid import simd
from stereogrid.grid._kernels import PATHS


@pytest.fixture(params=PATHS)
def kernel_path(request):
    before = simd.mode()
    simd.configure("auto" if request.param == "vector" else "off")
    try:
        yield request.param
    finally:
        simd.configure(before)
