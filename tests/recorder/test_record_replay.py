"""The recorder on a real bus and real MCAP files: record, replay byte for byte, survive SIGKILL."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from stereogrid.runtime import bus, keys, recording
from stereogrid.runtime.mcap_log import read_bus_log
from tests.conftest import REPO, wait_until
from tests.recorder.publisher_process import expected_messages

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))


def start_recorder(
    port: int, path: Path, flush: float = 1.0, extra: list[str] = ()
) -> subprocess.Popen:
    proc = subprocess.Popen(
        [
            STEREOGRID,
            "record",
            str(path),
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--mode",
            "peer",
            "--flush-period",
            str(flush),
            "--robot",
            "robot1",
            *extra,
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    with bus.open_session(bus.loopback(port, listen=False)) as probe:
        wait_until(
            lambda: bus.alive_keys(probe, keys.liveliness_all("robot1"), timeout=0.3), timeout=20
        )
    return proc


def stop_recorder(rec: subprocess.Popen, timeout: float = 30.0) -> int:
    """SIGTERM, then its exit code; its stderr is read meanwhile (a full pipe would block its
    logging), and on a timeout it is killed and the test fails with what it last logged."""
    rec.send_signal(signal.SIGTERM)
    try:
        _, err = rec.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        rec.kill()
        _, err = rec.communicate()
        raise AssertionError(
            f"the recorder did not stop in {timeout:g} s:\n{err[-3000:]}"
        ) from None
    return rec.returncode


def publish_from_another_process(port: int, n: int, period: float = 0.002) -> None:
    subprocess.run(
        [
            sys.executable,
            str(REPO / "tests" / "recorder" / "publisher_process.py"),
            str(port),
            str(n),
            str(period),
        ],
        check=True,
        timeout=60,
        cwd=REPO,
    )


def replay(path: Path, port: int, *options: str) -> None:
    subprocess.run(
        [
            STEREOGRID,
            "replay",
            str(path),
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--wait",
            "1.0",
            *options,
        ],
        check=True,
        timeout=60,
    )


def recorded(path: Path, prefix: str = "sg/@v1/robot1/") -> list:
    # The recorder also records NodeStatus; keep the test's own keys.
    return [m for m in read_bus_log(path) if m.key.startswith(prefix) and "/recorder/" not in m.key]


def test_record_then_replay_byte_for_byte(tmp_path, bus_port):
    path = tmp_path / "bus.mcap"
    n = 30
    rec = start_recorder(bus_port, path)
    publish_from_another_process(bus_port, n)
    assert stop_recorder(rec) == 0
    expected = expected_messages(n)
    got = recorded(path)
    assert [(m.key, m.payload) for m in got] == [(k, p) for k, _, p in expected]
    assert [m.schema for m in got] == [c.DESCRIPTOR.full_name for _, c, _ in expected]
    assert all(m.publish_time_ns > 0 and m.log_time_ns >= m.publish_time_ns - 10**9 for m in got)

    # Replay into a fresh listener and compare what arrives.
    port2 = bus.free_port()
    received = []
    with bus.open_session(bus.loopback(port2, listen=True)) as listener:
        sub = bus.RawSubscriber(
            listener,
            "sg/@v1/robot1/*/*",
            lambda s: received.append(
                (str(s.key_expr), s.payload.to_bytes(), bus.split_encoding(s.encoding)[1])
            ),
        )
        replay(path, port2, "--fast", "--keys", "sg/@v1/robot1/**")
        wait_until(lambda: len([r for r in received if "/recorder/" not in r[0]]) == n, timeout=10)
        received = [r for r in received if "/recorder/" not in r[0]]
        sub.close()
    by_key = {}
    for key, payload, schema in received:
        by_key.setdefault(key, []).append((payload, schema))
    for key in {k for k, _, _ in expected}:
        assert by_key[key] == [(p, c.DESCRIPTOR.full_name) for k, c, p in expected if k == key]


def test_replay_keeps_the_recorded_spacing(tmp_path, bus_port):
    path = tmp_path / "bus.mcap"
    rec = start_recorder(bus_port, path)
    publish_from_another_process(bus_port, 6, period=0.2)
    assert stop_recorder(rec) == 0
    span = lambda ts: (max(ts) - min(ts)) * 1e-9  # noqa: E731
    recorded_span = span([m.log_time_ns for m in recorded(path)])
    assert recorded_span > 0.9
    port2 = bus.free_port()
    arrivals = []
    with bus.open_session(bus.loopback(port2, listen=True)) as listener:
        bus.RawSubscriber(
            listener, "sg/@v1/robot1/test/*", lambda s: arrivals.append(time.monotonic_ns())
        )
        replay(path, port2, "--rate", "2", "--keys", "sg/@v1/robot1/test/*")
        wait_until(lambda: len(arrivals) == 4, timeout=5)
    # The test keys' messages spanned frames 1..5 of the recording: at rate 2 they take half as long.
    test_span = span([m.log_time_ns for m in recorded(path) if "/test/" in m.key])
    assert span(arrivals) == pytest.approx(test_span / 2, abs=0.12)


def test_sigkill_leaves_a_readable_prefix(tmp_path, bus_port):
    path = tmp_path / "killed.mcap"
    rec = start_recorder(bus_port, path, flush=0.2)
    publish_from_another_process(bus_port, 12)
    time.sleep(1.0)  # several flush periods
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    got = recorded(path)
    assert [m.payload for m in got] == [p for _, _, p in expected_messages(12)]


def test_files_pass_rerun_mcap_check_and_convert(tmp_path, bus_port):
    path = tmp_path / "bus.mcap"
    rec = start_recorder(bus_port, path)
    publish_from_another_process(bus_port, 9)
    assert stop_recorder(rec) == 0
    check = subprocess.run(
        [recording.rerun_cli(), "mcap", "check", str(path)], capture_output=True, text=True
    )
    assert check.returncode == 0, check.stderr
    assert "PROBLEM" not in check.stdout and "sg/@v1/robot1/camera/frames" in check.stdout
    rrd = tmp_path / "bus.rrd"
    convert = subprocess.run(
        [recording.rerun_cli(), "mcap", "convert", str(path), "-o", str(rrd)],
        capture_output=True,
        text=True,
    )
    assert convert.returncode == 0, convert.stderr
    assert recording.verify_rrd(rrd).returncode == 0


def test_a_throttled_key_is_recorded_at_most_once_per_period(tmp_path, bus_port):
    """min_period_s {'grid/snapshot': 1}: 30 snapshots over ~0.6 s give one or two; every other
    key is recorded in full."""
    path = tmp_path / "bus.mcap"
    rec = start_recorder(bus_port, path, extra=["--set", 'min_period_s={"grid/snapshot": 1.0}'])
    snapshot, update = keys.topic("robot1", "grid", "snapshot"), keys.topic("robot1", "grid", "x")
    with bus.open_session(bus.loopback(bus_port, listen=False)) as s:
        pubs = [s.declare_publisher(k) for k in (snapshot, update)]
        time.sleep(0.5)
        for i in range(30):
            for p in pubs:
                p.put(bytes([i]))
            time.sleep(0.02)
        time.sleep(0.5)
    assert stop_recorder(rec) == 0
    got = recorded(path)
    snaps = [m for m in got if m.key == snapshot]
    assert 1 <= len(snaps) <= 2 and snaps[0].payload == bytes([0]), [m.payload for m in snaps]
    assert [m.payload for m in got if m.key == update] == [bytes([i]) for i in range(30)]


def test_a_throttle_that_names_no_service_output_is_refused(tmp_path):
    out = subprocess.run(
        [STEREOGRID, "record", str(tmp_path / "x.mcap"), "--set", 'min_period_s={"snapshot": 1}'],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0 and "not a 'service/output' pair" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
