"""The second stereo implementation: OpenCV SGBM sampled to a hypothesis budget, weighted by
uniqueness and left-right agreement; as a service it keeps the stereo contract."""

from __future__ import annotations

import json

import json5
import numpy as np
import pytest

from stereogrid.cli import conform
from stereogrid.cli.conform import inputs
from stereogrid.stereo.sgbm import SgbmConfig, match
from tests.conftest import REPO


@pytest.fixture(scope="module")
def pair():
    return inputs.office(3).pairs[0]


def test_sgbm_samples_to_the_budget_and_weighs_good_matches_higher(pair):
    r = match(pair.left, pair.right, (4, 173), SgbmConfig(budget=1500))
    assert len(r.disparity) == 1500 < r.valid_pixels
    assert r.feature_px.shape == (1500, 2) and r.weight.dtype == np.float32
    assert (r.weight >= 0.05 - 1e-6).all() and (r.weight <= 0.95 + 1e-6).all()
    u, v = r.feature_px[:, 0].astype(int), r.feature_px[:, 1].astype(int)
    truth = pair.gt.disparity_left[v, u]
    ok = np.isfinite(truth)
    err = np.abs(r.disparity[ok] - truth[ok])
    assert (err <= 1).mean() > 0.5
    # the confidence means something: right matches weigh more than wrong ones
    assert r.weight[ok][err <= 1].mean() > 1.5 * r.weight[ok][err > 3].mean()
    # the samples spread over the image, not one corner
    # (SGBM leaves the left border of min + num disparities columns, 180 here, unmatched)
    assert np.ptp(v) > 0.6 * pair.left.shape[0] and np.ptp(u) > 0.4 * pair.left.shape[1]


def test_sgbm_refuses_what_it_cannot_match(pair):
    with pytest.raises(ValueError, match="uint8"):
        match(pair.left.astype(np.float32), pair.right, (4, 173))
    with pytest.raises(ValueError, match="odd"):
        match(pair.left, pair.right, (4, 173), SgbmConfig(block=4))


def test_the_sgbm_service_passes_the_stereo_contract():
    report = conform.run("stereo", start="sgbm", robot="conform_sgbm", startup_s=60, step_s=30,
                         cwd=str(REPO))  # fmt: skip
    print(report.table())
    assert report.passed, report.failed
    assert report.implementation.startswith("sgbm: ")
    assert report.figures["hypotheses_per_frame"] == 2500
    assert "stops on SIGTERM" in [c.name for c in report.checks]


def test_a_graph_chooses_sgbm_by_its_command(tmp_path):
    from stereogrid.cli.main import graph_problems
    from stereogrid.runtime import graph

    spec = json5.loads((REPO / "deploy" / "local.json5").read_text())
    stereo = next(s for s in spec["services"] if s["id"] == "stereo")
    stereo["command"] = ["stereogrid", "stereo-sgbm"]
    stereo["config"] = {"sgbm": {"budget": 4000}, "in_order": True}
    path = tmp_path / "sgbm.json5"
    path.write_text(json.dumps(spec))
    assert graph_problems(graph.load(path)) == []
    stereo["config"] = {"sgbm": {"budgte": 4000}}
    path.write_text(json.dumps(spec))
    problems = graph_problems(graph.load(path))
    assert any("budgte" in p for p in problems), problems
