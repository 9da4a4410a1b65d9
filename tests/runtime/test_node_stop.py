"""A stop signal that comes while a node warms up (a cold numba cache) ends it at once, cleanly."""

import signal
import subprocess
import sys
import textwrap
import time

NODE = textwrap.dedent(
    """
    import logging, sys, time
    logging.basicConfig(level=logging.INFO)
    from stereogrid.runtime.node import Node, NodeConfig

    class Slow(Node):
        service = "slow"

        def warm_up(self):
            print("warming", flush=True)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # Python bytecode, as numba's compiler runs
                sum(range(1000))

        def start(self):
            print("started", flush=True)

    sys.exit(Slow(NodeConfig()).run())
    """
)


def test_a_stop_during_warm_up_exits_zero_within_a_second():
    proc = subprocess.Popen(
        [sys.executable, "-c", NODE], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "warming"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert took < 2.0, took
    assert "started" not in out  # no session was opened, nothing declared
    assert "stopped during its warm-up" in err
