"""Disks and files: the recorder on a nearly full filesystem, and truncated logs replayed.

A real 2 MB tmpfs (mounted here: the test needs root), a real recorder process, real zenoh
sessions on loopback. When the disk fills, the recorder stops recording and says why in its
NodeStatus, stays up and keeps reporting; the publisher and another subscriber go on as before; the
file holds every message up to its last whole chunk, read by mcap's own reader and by ours (which
says where it stops). `stereogrid replay` of such a file replays that prefix and says where it
stopped.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import NonSeekingReader

from stereogrid.runtime import bus, keys
from stereogrid.runtime.mcap_log import BusLogWriter, read_bus_log
from stereogrid.v1 import status_pb2
from tests.conftest import wait_until

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))
DISK = "2m"
BLOB = "sg/@v1/robot1/test/blob"


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MB tmpfs, unmounted afterwards."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK}", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.fail(f"cannot mount a {DISK} tmpfs at {mount} (root needed): {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _payload(i: int) -> bytes:
    # incompressible, numbered: 30 kB each, so some 65 fill the disk
    return i.to_bytes(4, "little") + os.urandom(30_000)


def _status(session) -> status_pb2.NodeStatus | None:
    got = bus.fetch_latest(
        session, keys.topic("robot1", "recorder", "status"), status_pb2.NodeStatus, timeout=0.5
    )
    return next(iter(got.values()), None)


def test_a_full_disk_stops_the_recording_not_the_recorder(small_disk, tmp_path, bus_port):
    path = small_disk / "bus.mcap"
    # the publisher listens; the recorder and another subscriber (the rest of the graph) dial it
    publisher_side = bus.open_session(bus.loopback(bus_port, listen=True))
    other = bus.open_session(bus.loopback(bus_port, listen=False))
    rec = subprocess.Popen(
        [
            STEREOGRID, "record", str(path), "--mode", "peer",
            "--listen", "tcp/127.0.0.1:0", "--connect", f"tcp/127.0.0.1:{bus_port}",
            "--flush-period", "0.1", "--set", 'compression="none"', "--set", "chunk_size=65536",
            "--resolved-config", str(tmp_path / "recorder.json"),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    err_lines: list[str] = []
    reader = threading.Thread(target=lambda: err_lines.extend(rec.stderr), daemon=True)
    reader.start()
    heard: list[int] = []
    bus.RawSubscriber(
        other, BLOB, lambda s: heard.append(int.from_bytes(s.payload.to_bytes()[:4], "little"))
    )
    pub = publisher_side.declare_publisher(BLOB, congestion_control=zenoh.CongestionControl.BLOCK)
    sent: list[bytes] = []
    try:
        wait_until(
            lambda: bus.alive_keys(publisher_side, keys.liveliness_all("robot1"), timeout=0.3),
            timeout=30,
        )
        time.sleep(0.3)  # the recorder's subscription reaches the publisher

        def publish(n: int) -> float:
            t0 = time.monotonic()
            for _ in range(n):
                sent.append(_payload(len(sent)))
                pub.put(sent[-1])
                time.sleep(0.01)
            return time.monotonic() - t0

        publish(120)  # 3.6 MB into 2 MB
        status = wait_until(
            lambda: (s := _status(publisher_side)) and "no space left" in s.last_error and s,
            timeout=20,
        )
        assert status.state == status_pb2.NODE_STATE_RUNNING
        assert status.metrics["recording"] == 0.0
        assert "recording stopped: writing" in status.last_error
        assert "stereogrid replay" in status.last_error  # what to do with what is left

        # the rest of the graph goes on: the same pace, every message reaches the other subscriber
        before = len(heard)
        assert publish(40) < 40 * 0.01 + 3.0
        wait_until(lambda: len(heard) >= before + 40, timeout=10)
        assert heard == list(range(len(sent)))
        # the recorder stays up and reports: it counts what it can no longer write as dropped
        later = wait_until(
            lambda: (s := _status(publisher_side)) and s.dropped > status.dropped and s, timeout=10
        )
        assert rec.poll() is None
        assert later.received >= 150 and later.uptime_s > status.uptime_s
    finally:
        pub.undeclare()
        rec.send_signal(signal.SIGTERM)
        code = rec.wait(timeout=30)
        reader.join(timeout=5)
        other.close()
        publisher_side.close()
    log_text = "".join(err_lines)
    assert code == 0, log_text[-3000:]
    assert "Traceback" not in log_text, log_text[-3000:]

    # the file: its whole chunks, no summary; mcap's own reader iterates them
    ours_ended = []
    ours = [
        m.payload for m in read_bus_log(path, on_ended_early=ours_ended.append) if m.key == BLOB
    ]
    theirs = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == BLOB:
                    theirs.append(message.data)
        except Exception as exc:  # the end of what was written: a cut record
            assert "EndOfFile" in type(exc).__name__ or isinstance(exc, EOFError | ValueError), exc
    assert ours == theirs == sent[: len(ours)]
    assert len(ours) * 30_000 > 1_000_000  # most of the disk: whole chunks, not a lost file
    assert len(ours) <= status.metrics["messages_written"]
    assert len(ours_ended) == 1 and ours_ended[0].messages >= len(ours)
    assert ours_ended[0].offset <= path.stat().st_size


def test_replay_of_a_truncated_log_replays_its_prefix_and_says_where_it_stopped(tmp_path):
    path = tmp_path / "cut.mcap"
    payloads = [_payload(i)[:2000] for i in range(40)]
    with BusLogWriter(path, chunk_size=4096, compression="none") as writer:
        for i, payload in enumerate(payloads):
            writer.write(BLOB, "", payload, 10**9 + i * 10**6, 10**9 + i * 10**6)
            if i % 5 == 4:
                writer.flush()  # a chunk every five messages
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) * 6 // 10])  # cut inside the data section
    kept = [m.payload for m in read_bus_log(path)]
    assert 0 < len(kept) < 40 and kept == payloads[: len(kept)]

    port = bus.free_port()
    arrived: list[bytes] = []
    with bus.open_session(bus.loopback(port, listen=True)) as listener:
        bus.RawSubscriber(listener, BLOB, lambda s: arrived.append(s.payload.to_bytes()))
        done = subprocess.run(
            [STEREOGRID, "replay", str(path), "--fast", "--wait", "1.0",
             "--connect", f"tcp/127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        wait_until(lambda: len(arrived) == len(kept), timeout=10)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert arrived == kept
    assert f"replayed {len(kept)} messages" in done.stdout
    stopped = next(line for line in done.stdout.splitlines() if line.startswith("stopped early"))
    assert "ends early at byte " in stopped and f"of {path.stat().st_size}" in stopped
    assert f"{len(kept)} messages before it" in stopped
