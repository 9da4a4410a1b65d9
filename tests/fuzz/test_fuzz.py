"""`stereogrid fuzz` against our four services, each started as a subprocess on a loopback bus:
40 hostile cases each (the kinds that once found a defect among them); after every case the
service is alive, has counted the rejection and holds the state it held before."""

from __future__ import annotations

import pytest

from stereogrid.cli import fuzz
from stereogrid.cli.fuzz.services import CAMPAIGNS
from tests.conftest import REPO


@pytest.mark.parametrize("service", fuzz.SERVICES)
def test_our_service_survives_the_campaign(service):
    report = fuzz.run(service, cases=40, seed=1, cwd=str(REPO))
    print(report.table())
    s = report.summary()
    assert s["failed"] == [], s["failed"]
    assert s["crashes"] == 0 and s["state_changes"] == 0
    assert s["cases"] == 40 and s["kinds"] >= 25
    assert 0 < s["slowest_reject_ms"] < 10_000
    ran = {r.kind for r in report.results}
    assert set(CAMPAIGNS[service].regressions) <= ran  # the defects found stay checked


def test_every_campaign_has_25_kinds_and_its_regressions_exist():
    from stereogrid.cli.fuzz.campaign import Campaign

    for service, cls in CAMPAIGNS.items():
        names = [k for k, _ in cls.kinds(_Bare(cls))]
        assert len(set(names)) == len(names) >= 25, service
        assert set(cls.regressions) <= set(names), service
        assert issubclass(cls, Campaign)


class _Bare:
    """Enough of a prepared campaign for kinds() to list its cases (nothing is sent)."""

    def __new__(cls, campaign_cls):
        obj = object.__new__(campaign_cls)
        obj.session, obj.robot, obj.proc, obj.step_s = None, "r", None, 1.0
        obj.other_robot = "r_not_served"
        obj.map_msg = None
        obj.calib_msg = None
        return obj


def test_a_planner_that_validates_nothing_is_found_out():
    import sys

    broken = [sys.executable, str(REPO / "tests" / "fuzz" / "broken_planner.py")]
    report = fuzz.run(
        "planner", cases=20, seed=2, command=broken, cwd=str(REPO), startup_s=30, step_s=0.5
    )
    print(report.table())
    s = report.summary()
    assert not report.passed and s["crashes"] == 0
    assert s["state_changes"] > 0  # malformed maps that parse became its map
    failed = "\n".join(s["failed"])
    assert "internal error" in failed  # a request that does not parse: not a bad_request
    assert "expected >=" in failed  # rejections it never counted
    # what it does keep, the campaign finds kept: another robot's map never reaches it
    kept = {r.kind for r in report.results if r.passed}
    assert "map: another robot's key" in kept or "map: another robot's key" not in {
        r.kind for r in report.results
    }
    assert "FAILED" in report.table().splitlines()[-1]
