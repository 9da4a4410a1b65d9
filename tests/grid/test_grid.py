"""The public EvidenceGrid API: specs, queries, hostile inputs, saturation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from stereogrid.grid import EVIDENCE_SCALE, EXAMPLES, EvidenceGrid, GridSpec, SensorModel

SPEC = GridSpec((0.0, 0.0, 0.0), 0.1, (20, 20, 10))


def test_spec_transforms_and_memory():
    spec = GridSpec((1.0, -2.0, 0.5), 0.25, (8, 4, 2))
    pts = np.array([[1.0, -2.0, 0.5], [1.26, -1.0, 0.99], [2.99, -1.01, 0.999], [0.99, 0, 0]])
    cells = spec.world_to_cell(pts)
    np.testing.assert_array_equal(cells, [[0, 0, 0], [1, 4, 1], [7, 3, 1], [-1, 8, -2]])
    np.testing.assert_array_equal(spec.contains(pts), [True, False, True, False])
    np.testing.assert_allclose(spec.cell_to_world([[0, 0, 0]]), [[1.125, -1.875, 0.625]])
    assert spec.memory_bytes() == 8 * 4 * 2 * 2
    assert GridSpec.from_dict(spec.to_dict()) == spec
    for bad in [
        dict(cell_size=0),
        dict(cell_size=np.nan),
        dict(dims=(0, 1, 1)),
        dict(origin=(0, 0)),
    ]:
        kwargs = dict(origin=(0, 0, 0), cell_size=0.1, dims=(2, 2, 2)) | bad
        with pytest.raises(ValueError):
            GridSpec(**kwargs)


def test_example_grid_memory():
    mib = {k: s.memory_bytes() / 2**20 for k, s in EXAMPLES.items()}
    assert mib["report_office"] == 8.0  # the report: 256 x 256 x 64 two-byte cells = 8 MB
    assert EXAMPLES["report_office"].size_m == pytest.approx((6.0, 6.0, 1.5))
    assert EXAMPLES["lab"].size_m == pytest.approx((8.0, 8.0, 2.0))
    assert mib["chair_1m3"] == 4.0
    assert EXAMPLES["outdoor_80m"].size_m == pytest.approx((80.0, 80.0, 6.0))
    assert mib["outdoor_80m"] == pytest.approx(400 * 400 * 30 * 2 / 2**20)


def test_points_query_classify_region_slice():
    g = EvidenceGrid(SPEC)
    origin = (0.05, 1.05, 0.55)
    ends = np.array([[1.55, 1.05, 0.55]] * 5)
    stats = g.insert_points(origin, ends)
    assert stats.rays == 5 and stats.cell_updates == 5 * 16
    p = g.probability([[1.55, 1.05, 0.55], [0.75, 1.05, 0.55], [1.75, 1.05, 0.55], [9, 9, 9]])
    assert p[0] > 0.98 and p[1] < 0.2 and p[2] == 0.5 and p[3] == 0.5
    assert g.data[15, 10, 5] == 5 * g.hit and g.data[3, 10, 5] == 5 * g.miss
    cls = g.classify(0.7, 0.3)
    assert (
        cls.dtype == np.int8 and cls[15, 10, 5] == 1 and cls[3, 10, 5] == -1 and cls[0, 0, 0] == 0
    )
    assert g.counts() == {"occupied": 1, "free": 15, "unknown": SPEC.n_cells - 16}
    sub_spec, sub = g.region((1.0, 0.9, 0.4), (1.6, 1.2, 0.6))
    assert sub.shape == (6, 3, 2) and sub_spec.origin == pytest.approx((1.0, 0.9, 0.4))
    assert sub[5, 1, 1] == g.data[15, 10, 5]
    np.testing.assert_array_equal(g.slice(2, 5), g.data[:, :, 5])
    with pytest.raises(ValueError):
        g.slice(2, 10)
    assert g.log_odds[15, 10, 5] == pytest.approx(5 * g.hit / EVIDENCE_SCALE)


def test_hostile_inputs_are_refused_or_harmless():
    g = EvidenceGrid(SPEC)
    model = SensorModel(focal_px=500.0, baseline_m=0.1)
    with pytest.raises(ValueError, match="NaN"):
        g.insert_points((0, 0, 0), [[np.nan, 1, 1]])
    with pytest.raises(ValueError, match="origin"):
        g.insert_points((np.inf, 0, 0), [[1, 1, 1]])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        g.insert_points((0, 0, 0), [1, 2, 3])
    with pytest.raises(ValueError, match="weights"):
        g.insert_stereo((0, 0, 0), (0.1, 0, 0), [[1, 1, 1]], [1.5], [10.0], model)
    with pytest.raises(ValueError, match="disparities"):
        g.insert_stereo((0, 0, 0), (0.1, 0, 0), [[1, 1, 1]], [0.5], [0.0], model)
    with pytest.raises(ValueError, match=r"weights must be a \(1,\) array"):
        g.insert_stereo((0, 0, 0), (0.1, 0, 0), [[1, 1, 1]], [0.5, 0.5], [10.0], model)
    with pytest.raises(ValueError, match="rays"):
        g.insert_stereo((0, 0, 0), (0.1, 0, 0), [[1, 1, 1]], [0.5], [10.0], model, rays="wide")
    with pytest.raises(ValueError, match="threads"):
        g.insert_points((0, 0, 0), [[1, 1, 1]], threads=0)
    assert not g.data.any()
    # Empty input: a sensing with nothing in it.
    assert g.insert_points((0, 0, 0), np.zeros((0, 3))).rays == 0
    assert g.insert_stereo((0, 0, 0), (0.1, 0, 0), np.zeros((0, 3)), [], [], model).rays == 0
    assert g.updates == 2 and not g.data.any()
    # Rays wholly outside the grid, zero-length rays, endpoints on the far faces.
    g.insert_points((-5, -5, -5), [[-1, -9, -5], [30, -1, 0.5]])
    assert not g.data.any()
    g.insert_points((0.55, 0.55, 0.55), [[0.55, 0.55, 0.55]])
    assert g.data[5, 5, 5] == g.hit and np.count_nonzero(g.data) == 1
    g.insert_points((0.05, 0.05, 0.05), [[2.0, 0.05, 0.05]])  # ends exactly on the x = max face
    assert g.data[19, 0, 0] == g.miss and (g.data > 0).sum() == 1
    # Zero weights and far disparities throw nothing; out-of-grid model rays are clipped.
    s = g.insert_stereo((0, 0, 0), (0.1, 0, 0), [[1, 1, 0.5]], [0.0], [30.0], model)
    assert s.rays == 0 and s.skipped == 2


def test_saturation_holds_at_the_clamp():
    g = EvidenceGrid(SPEC, clamp=(-1000, 1500))
    for _ in range(20):
        g.insert_points((0.05, 0.05, 0.05), [[1.05, 0.05, 0.05]] * 10)
    assert g.data[10, 0, 0] == 1500 and g.data[5, 0, 0] == -1000
    assert g.data.max() == 1500 and g.data.min() == -1000
    with pytest.raises(ValueError):
        EvidenceGrid(SPEC, clamp=(10, 100))


def test_stereo_rays_put_positive_evidence_at_the_endpoint_and_empty_before():
    spec = GridSpec((-0.2, -1.0, 0.0), 0.02, (120, 100, 60))
    model = SensorModel(focal_px=600.0, baseline_m=0.12, window_px=7)
    lo, ro = np.array([0.0, 0.06, 0.6]), np.array([0.0, -0.06, 0.6])
    end = np.array([[1.6, 0.0, 0.6]])
    disp = model.fb / 1.6
    for rays in ("thin", "fat"):
        g = EvidenceGrid(spec)
        s = g.insert_stereo(lo, ro, end, [1.0], [disp], model, rays=rays)
        assert s.rays == 2
        assert g.probability(end)[0] > 0.5
        mid = g.probability([[0.8, 0.03, 0.6], [0.8, -0.03, 0.6]])
        assert (mid < 0.5).all()
        assert g.probability([[2.2, 0.0, 0.6]])[0] == 0.5  # nothing beyond the uncertainty region
    # Fat rays touch more cells than thin ones, never fewer.
    thin, fat = EvidenceGrid(spec), EvidenceGrid(spec)
    thin.insert_stereo(lo, ro, end, [1.0], [disp], model, rays="thin")
    fat.insert_stereo(lo, ro, end, [1.0], [disp], model, rays="fat")
    assert np.count_nonzero(fat.data) > 2 * np.count_nonzero(thin.data)
    # A weaker hypothesis gives proportionally weaker evidence (one of the scaled copies).
    half = EvidenceGrid(spec)
    half.insert_stereo(lo, ro, end, [0.5], [disp], model, rays="thin")
    assert 0 < half.data.max() < thin.data.max()


def test_a_pair_in_parts_within_one_sensing_equals_the_whole_pair():
    """begin_sensing/end_sensing (or `with grid.sensing()`) make several inserts one sensing:
    a pair's hypotheses in parts, in order, give exactly the grid one insert of the pair gives,
    with forgetting on and a clamp tight enough that the order of additions matters."""
    from stereogrid.grid import Forgetting

    spec = GridSpec((-0.2, -1.0, 0.0), 0.04, (60, 50, 30))
    model = SensorModel(focal_px=600.0, baseline_m=0.12, window_px=7)
    lo, ro = np.array([0.0, 0.06, 0.6]), np.array([0.0, -0.06, 0.6])
    rng = np.random.default_rng(3)
    n = 300
    ends = np.stack(
        [rng.uniform(0.8, 2.0, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0.2, 1.0, n)], 1
    )
    ends[: n // 2, 1:] = ends[0, 1:]  # many rays share cells: the clamp is reached
    w, d = rng.uniform(0.3, 1.0, n), model.fb / ends[:, 0]

    def fresh():
        f = Forgetting(enabled=True, per_sensing=0.2, unsensed=0.05, blur=0.1, blur_every=2)
        g = EvidenceGrid(spec, clamp=(-400, 400), forgetting=f)
        g.insert_stereo(lo, ro, ends[::-1], w, d[::-1], model)  # old evidence to trim
        return g

    for rays in ("thin", "fat"):
        whole = fresh()
        whole.insert_stereo(lo, ro, ends, w, d, model, rays=rays)
        assert (np.abs(whole.data) == 400).any()
        parted = fresh()
        with parted.sensing():
            for sl in (slice(0, 100), slice(100, 101), slice(101, 101), slice(101, n)):
                parted.insert_stereo(lo, ro, ends[sl], w[sl], d[sl], model, rays=rays)
        assert parted.updates == whole.updates == 2
        np.testing.assert_array_equal(parted.data, whole.data)
        # the rays go hypothesis by hypothesis, the left camera's first
        by_rays = fresh()
        origins = np.stack([lo, ro] * n)
        by_rays.insert_rays(
            origins, np.repeat(ends, 2, axis=0), np.repeat(w, 2), np.repeat(d, 2), model, rays=rays
        )
        np.testing.assert_array_equal(by_rays.data, whole.data)
    g = fresh()
    g.begin_sensing()
    assert g.sensing_open
    with pytest.raises(RuntimeError, match="already open"):
        g.begin_sensing()
    g.insert_points(lo, ends[:5])
    g.end_sensing()
    assert not g.sensing_open and g.updates == 2
    with pytest.raises(RuntimeError, match="no sensing is open"):
        g.end_sensing()


def test_sensor_model_tables_and_picture():
    model = SensorModel(focal_px=665.0, baseline_m=0.156, window_px=7, levels=8)
    t = model.tables(0.0234)
    assert t.thin.shape[0] == 8 and t.fat.shape[0] == 8
    assert not t.thin[0].any() and not t.fat[0].any()  # weight 0 = no evidence
    d = 20
    row = t.fat[7, t.row_start[d] : t.row_start[d] + t.row_len[d]]
    assert (row[:, 0] < 0).any() and (row[:, 0] > 0).any()
    # The occupied part starts where the +1 px disparity range begins.
    first_pos = int(np.argmax(row[:, 0] > 0))
    assert abs(first_pos * 0.0234 - model.fb / (d + 1)) <= 0.0234
    # The beam widens with distance: more r bins at the far end than at the start.
    prof = t.nr_prof[t.row_start[3] : t.row_start[3] + t.row_len[3]]
    assert prof.max() > prof[0] > 0
    img = model.picture(0.0234)
    assert img.dtype == np.uint8 and img.ndim == 2
    assert img.min() < 100 and img.max() > 200 and (img == 128).any()
    with pytest.raises(ValueError, match="beam_px"):
        SensorModel(focal_px=600, baseline_m=0.1, window_px=7, beam_px=9)
    with pytest.raises(ValueError, match="levels"):
        SensorModel(focal_px=600, baseline_m=0.1, levels=1)


# ------------------------------------------------------------------ the slab split


def _slab_work(nx, g0, g1, slabs, restart):
    """Each slab's work counted ray by ray: the cells of a ray inside the slab's columns, and
    `restart` for a ray that enters the slab from another one."""
    work = []
    for a, b in slabs:
        w = 0.0
        for s, e in zip(g0, g1, strict=True):
            n = int(np.abs(e - s).sum()) + 1
            lo, hi = sorted((min(max(int(np.floor(s[0])), 0), nx - 1),
                             min(max(int(np.floor(e[0])), 0), nx - 1)))  # fmt: skip
            inside = max(0, min(hi, b - 1) - max(lo, a) + 1)
            w += n * inside / (hi - lo + 1)
            first = min(max(int(np.floor(s[0])), 0), nx - 1)
            if inside and not (a <= first < b):
                w += restart
        work.append(w)
    return np.array(work)


@pytest.mark.parametrize("threads", [2, 3, 5])
@pytest.mark.parametrize("restart", [0.0, 30.0])
def test_slab_cuts_cover_the_axis_with_balanced_work(threads, restart):
    from stereogrid.grid.grid import slab_cuts

    rng = np.random.default_rng(3)
    nx = 120
    g0 = np.broadcast_to([[2.5, 40.0, 20.0]], (400, 3))
    g1 = np.column_stack(
        [rng.uniform(3, 119, 400), rng.uniform(0, 80, 400), rng.uniform(0, 40, 400)]
    )
    slabs = slab_cuts(nx, g0, g1, threads, restart)
    assert slabs[0][0] == 0 and slabs[-1][1] == nx
    assert all(b > a for a, b in slabs)
    assert all(s[1] == t[0] for s, t in itertools.pairwise(slabs))
    assert len(slabs) == threads
    work = _slab_work(nx, g0, g1, slabs, restart)
    assert work.max() / work.mean() < 1.1, (slabs, work)


def test_slab_cuts_charge_restarts_to_the_slab_a_ray_enters():
    from stereogrid.grid.grid import slab_cuts

    # rays from x = 0 going up: the upper slab restarts every ray that reaches it, so with a
    # restart cost it gets fewer columns than the cells alone would give it
    rng = np.random.default_rng(4)
    g0 = np.broadcast_to([[0.5, 10.0, 10.0]], (300, 3))
    g1 = np.column_stack([rng.uniform(60, 100, 300), np.full(300, 10.0), np.full(300, 10.0)])
    plain = slab_cuts(100, g0, g1, 2, 0.0)
    charged = slab_cuts(100, g0, g1, 2, 30.0)
    assert charged[0][1] > plain[0][1]
    for slabs, restart in ((plain, 0.0), (charged, 30.0)):
        work = _slab_work(100, g0, g1, slabs, restart)
        assert work.max() / work.mean() < 1.05, (slabs, work)


def test_slab_cuts_small_inputs():
    from stereogrid.grid.grid import slab_cuts

    one = np.array([[0.5, 0.5, 0.5]])
    assert slab_cuts(50, one, one + 3, 1) == [(0, 50)]
    assert slab_cuts(1, one, one, 4) == [(0, 1)]
    assert slab_cuts(50, np.zeros((0, 3)), np.zeros((0, 3)), 2) == [(0, 50)]
    # more threads than columns with work: every slab still non-empty and in order
    slabs = slab_cuts(6, one, one + np.array([4.0, 0.0, 0.0]), 8)
    assert slabs[0][0] == 0 and slabs[-1][1] == 6 and all(b > a for a, b in slabs)
