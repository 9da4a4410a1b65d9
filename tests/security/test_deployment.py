"""A secured robot + base deployment on loopback: what must flow does, and four intruders on the
base's TLS endpoint get nothing through. Real routers, real certificates, no mocks."""

from __future__ import annotations

import threading

import pytest
import zenoh

from stereogrid.cli import main as cli
from stereogrid.runtime import keys, security
from stereogrid.runtime.bus import Latched, open_session
from stereogrid.runtime.intrusion import IntruderReport, intruder_config
from stereogrid.v1 import status_pb2
from tests.security.intruders import (
    ALIVE,
    BASE_PROCEDURE,
    EVIDENCE,
    ROBOT,
    start_deployment,
    wait_for,
    write_dictionary,
)
from tests.security.intruders import intruder_report as report_for

ROBOT_PROCEDURE = keys.procedure(ROBOT, "calibrate", "calibrate")
BASE_TOKEN = keys.liveliness(ROBOT, "grid", "grid_1")
ROBOT_TOKEN = keys.liveliness(ROBOT, "stereo", "stereo_1")


@pytest.fixture(scope="module")
def certs_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("certs")
    security.init_certs(folder, ["robot", "base", "intruder"])
    return folder


@pytest.fixture(scope="module")
def deployment(certs_dir):
    dep = start_deployment(certs_dir)
    # What each host's services offer: a procedure and a liveliness token on each side.
    statuses = []
    for session, service in ((dep.base, "grid"), (dep.robot, "stereo")):
        latched = Latched(session, keys.topic(ROBOT, service, "status"), status_pb2.NodeStatus)
        latched.put(
            status_pb2.NodeStatus(
                service=service, node_id=f"{service}_1", state=status_pb2.NODE_STATE_RUNNING
            )
        )
        statuses.append(latched)
    held = [
        dep.base.declare_queryable(BASE_PROCEDURE, lambda q: q.reply(q.key_expr, b"path clear")),
        dep.robot.declare_queryable(ROBOT_PROCEDURE, lambda q: q.reply(q.key_expr, b"calibrated")),
        dep.base.liveliness().declare_token(BASE_TOKEN),
        dep.robot.liveliness().declare_token(ROBOT_TOKEN),
    ]
    yield dep
    for entity in held:
        entity.undeclare()
    for latched in statuses:
        latched.close()
    dep.close()


def _collect(session, key):
    got, lock = [], threading.Lock()

    def on_sample(sample):
        with lock:
            got.append(sample.payload.to_bytes())

    return got, session.declare_subscriber(key, on_sample)


def _publish_until(publisher, payload: bytes, got: list, timeout: float = 10.0) -> None:
    """Put until the subscriber has one: zenoh reports a match slightly before data flows."""

    def delivered():
        publisher.put(payload)
        return payload in got

    wait_for(delivered, timeout, f"{payload!r} did not arrive")


def _replies(session, key) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=3.0) if r.ok is not None]


def _alive(session) -> set[str]:
    return {str(r.ok.key_expr) for r in session.liveliness().get(ALIVE, timeout=2.0) if r.ok}


def test_robot_evidence_reaches_the_base(deployment):
    got, sub = _collect(deployment.base, EVIDENCE)
    pub = deployment.robot.declare_publisher(EVIDENCE)
    try:
        _publish_until(pub, b"evidence 0", got)
        for i in range(1, 6):
            pub.put(b"evidence %d" % i)
        wait_for(lambda: len(set(got)) >= 6, 5, "the evidence did not all arrive")
    finally:
        pub.undeclare()
        sub.undeclare()


def test_procedures_answer_across_the_link_both_ways(deployment):
    assert wait_for(lambda: _replies(deployment.robot, BASE_PROCEDURE), 10, "no reply") == [
        b"path clear"
    ]
    assert _replies(deployment.base, ROBOT_PROCEDURE) == [b"calibrated"]


def test_liveliness_is_seen_on_both_hosts(deployment):
    both = {BASE_TOKEN, ROBOT_TOKEN}
    assert wait_for(lambda: both <= _alive(deployment.robot), 10, "robot misses a token")
    assert wait_for(lambda: both <= _alive(deployment.base), 10, "base misses a token")


@pytest.mark.parametrize("starts_on", ["robot", "base"])
def test_a_new_service_on_either_host_is_announced_on_the_other(deployment, starts_on):
    service = "camera" if starts_on == "robot" else "localize"
    starter = deployment.robot if starts_on == "robot" else deployment.base
    watcher = deployment.base if starts_on == "robot" else deployment.robot
    token_key = keys.liveliness(ROBOT, service, f"{service}_2")
    seen = []
    # history: the token also if it crosses before the subscriber's interest does (a loaded host)
    sub = watcher.liveliness().declare_subscriber(ALIVE, seen.append, history=True)
    try:
        token = starter.liveliness().declare_token(token_key)
        wait_for(lambda: any(str(s.key_expr) == token_key for s in seen), 10, "no token")
        token.undeclare()
        wait_for(lambda: any(s.kind == zenoh.SampleKind.DELETE for s in seen), 10, "no end")
    finally:
        sub.undeclare()


@pytest.mark.parametrize("host", ["base", "robot"])
def test_status_on_either_host_lists_both_hosts_services(deployment, capsys, host):
    """`stereogrid status` as a client of one host's router: both hosts' tokens and latched
    NodeStatus cross the link. (A client, because a peer reaches the same host's services only
    directly, and these do not listen: see intruders.py.)"""
    endpoint = deployment.base_local if host == "base" else deployment.robot_local
    argv = ["status", "--mode", "client", "--connect", endpoint]

    def both_running():
        cli.main([*argv, "--timeout", "2"])
        rows = capsys.readouterr().out.splitlines()
        # columns: robot, host, service, node, state, ...
        running = {row.split()[2] for row in rows if row.split()[4:5] == ["running"]}
        return {"grid", "stereo"} <= running

    wait_for(both_running, 15, f"status on the {host} did not list both services running")


@pytest.mark.parametrize("route", ["robot_router", "robot_certificate"])
def test_the_robot_cannot_publish_for_a_base_service(deployment, certs_dir, route):
    """The robot is let in by name, but speaks only for the robot host's services: checked by the
    robot's router on the way out, and by the base's on the way in (a session holding the robot's
    certificate on the base's endpoint, as a compromised robot router would)."""
    forger_session = deployment.robot
    if route == "robot_certificate":
        robot = security.load_certs(certs_dir, "robot")
        forger_session = open_session(intruder_config(deployment.link, ca=robot.ca, cert=robot))
    forged_key = keys.topic(ROBOT, "localize", "pose")
    forged, forged_sub = _collect(deployment.base, forged_key)
    got, sub = _collect(deployment.base, EVIDENCE)
    forger = forger_session.declare_publisher(forged_key)
    honest = forger_session.declare_publisher(EVIDENCE)
    try:
        _publish_until(honest, b"control", got)  # the same session's allowed puts get through
        for _ in range(20):
            forger.put(b"forged pose")
            honest.put(b"control")
        wait_for(lambda: got.count(b"control") >= 10, 5, "the control stopped arriving")
        assert forged == []
    finally:
        for entity in (forger, honest, sub, forged_sub):
            entity.undeclare()
        if forger_session is not deployment.robot:
            forger_session.close()


def _assert_refused(report: IntruderReport, *, connects: bool) -> None:
    # The controls ran in the same window: legitimate traffic on the same keys got through.
    assert report.control_writes_received > 0, report
    assert report.control_reads > 0, report
    assert report.writes_attempted > 0 or not report.connected, report
    assert report.connected is connects, report
    assert report.unauthorised_writes_accepted == 0, report
    assert report.unauthorised_reads == 0, report


def test_the_probe_sees_a_legitimate_identity_through(deployment, certs_dir):
    """The probe's counters can count: the robot's own certificate on the same endpoint gets its
    evidence through (so the zeros below are refusals, not a blind probe)."""
    robot = security.load_certs(certs_dir, "robot")
    report = report_for(
        deployment, "robot", intruder_config(deployment.link, ca=robot.ca, cert=robot)
    )
    assert report.connected, report
    assert report.unauthorised_writes_accepted > 0, report


def test_an_intruder_without_a_certificate_gets_no_session(deployment, certs_dir):
    intruder = intruder_config(deployment.link, ca=certs_dir / "ca.pem")
    report = report_for(deployment, "no certificate", intruder)
    assert report.refusal, report
    _assert_refused(report, connects=False)


def test_an_intruder_with_another_cas_certificate_gets_no_session(deployment, certs_dir, tmp_path):
    # The robot's own name, from a CA of the intruder's making.
    forged = security.init_certs(tmp_path, ["robot"])["robot"]
    intruder = intruder_config(deployment.link, ca=certs_dir / "ca.pem", cert=forged)
    report = report_for(deployment, "another CA", intruder)
    assert report.refusal, report
    _assert_refused(report, connects=False)


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_an_intruder_with_an_unlisted_name_connects_but_gets_nothing(deployment, certs_dir, mode):
    unlisted = security.load_certs(certs_dir, "intruder")  # signed by our CA, CN "intruder"
    intruder = intruder_config(deployment.link, ca=unlisted.ca, cert=unlisted, mode=mode)
    report = report_for(deployment, f"unlisted name ({mode})", intruder)
    _assert_refused(report, connects=True)


def test_an_intruder_with_a_wrong_password_is_refused(certs_dir, tmp_path):
    dep = start_deployment(certs_dir, dictionary=write_dictionary(tmp_path / "users.txt"))
    try:
        robot = security.load_certs(certs_dir, "robot")
        # The robot's certificate and user name, a guessed password: the password is what fails.
        wrong = intruder_config(dep.link, ca=robot.ca, cert=robot, usrpwd=("robot", "guess"))
        report = report_for(dep, "wrong password", wrong)
        assert report.refusal, report
        _assert_refused(report, connects=False)
        right = intruder_config(dep.link, ca=robot.ca, cert=robot, usrpwd=dep.usrpwd["robot"])
        control = report_for(dep, "right password", right)
        assert control.connected and control.unauthorised_writes_accepted > 0, control
    finally:
        dep.close()


def test_a_late_subscriber_at_the_base_gets_the_robots_backlog_through_the_acl(deployment):
    """Evidence with a backlog (zenoh's advanced publisher: tokens, heartbeat and cache under the
    topic's `@adv` keys) reaches a base subscriber that joins late: the rules let its history
    query and the cache's replies cross, and the local faces carry the `@adv` keys too."""
    from stereogrid.runtime.bus import Publisher, Subscriber

    key = keys.topic(ROBOT, "stereo", "evidence")
    pub = Publisher(deployment.robot, key, status_pb2.NodeStatus, backlog=20)
    sub = None
    try:
        for i in range(8):
            pub.put(status_pb2.NodeStatus(received=i))

        # "Late" means the publisher is already known at the base: its token has crossed the link
        # (on a loaded host that takes longer than declaring the subscriber does).
        def publisher_seen_at_base():
            return list(deployment.base.liveliness().get(f"{key}/@adv/**", timeout=1.0))

        wait_for(publisher_seen_at_base, 10, "the publisher's token did not reach the base")
        sub = Subscriber(deployment.base, key, status_pb2.NodeStatus, recover=True, queue_size=64)
        got = []

        def all_eight():
            while (item := sub.get(timeout=0.05)) is not None:
                got.append(item.message.received)
            return len(got) >= 8

        wait_for(all_eight, 10, f"the backlog did not cross the link (got {got})")
        assert got == list(range(8))
    finally:
        if sub is not None:
            sub.close()
        pub.close()
