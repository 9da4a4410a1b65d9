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


def test_the_signal_handler_takes_no_lock_the_interrupted_wait_may_hold():
    """A signal lands on the main thread, perhaps inside wake.wait() with the Event's lock held:
    the handler must return at once (Event.set there deadlocked a recorder on SIGTERM)."""
    import threading

    from stereogrid.runtime.node import Node, NodeConfig

    node = Node(NodeConfig())
    done = threading.Event()

    def interrupted_wait():
        with node.wake._cond, node.stop_event._cond:  # the locks an interrupted wait holds
            node.request_stop(signal.SIGTERM, None)
        done.set()

    t = threading.Thread(target=interrupted_wait, daemon=True)
    t.start()
    assert done.wait(5), "the signal handler blocked on a lock its own thread holds"
    assert node._signalled and not node.stop_event.is_set()  # the loop sets the events
    node.request_stop()  # called as a function, it sets them
    assert node.stop_event.is_set() and node.wake.is_set()


def test_a_signal_stop_is_set_without_locks_and_waits_by_polling():
    import threading

    from stereogrid.runtime.signals import SignalStop

    stop = SignalStop()
    t0 = time.monotonic()
    assert stop.wait(0.05) is False and time.monotonic() - t0 >= 0.05
    threading.Timer(0.05, stop.set, args=(signal.SIGTERM, None)).start()
    assert stop.wait(5) is True and stop.is_set()
