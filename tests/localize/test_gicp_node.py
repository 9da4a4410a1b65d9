"""The second localize implementation: small_gicp on the map's occupied cells keeps the localize
contract (`stereogrid conform localize`), run on a thread beside the kit over loopback."""

from __future__ import annotations

import threading

from stereogrid.cli import conform
from stereogrid.localize.gicp_node import GicpLocalizeNode
from stereogrid.runtime import bus
from stereogrid.runtime.node import NodeConfig


def test_the_gicp_localize_service_passes_the_localize_contract():
    port = bus.free_port()
    session = bus.open_session(bus.loopback(port, listen=True))
    robot = "conform_gicp"
    node = GicpLocalizeNode(NodeConfig(robot=robot, bus=bus.loopback(port, listen=False),
                                       status_period_s=0.5))  # fmt: skip
    thread = threading.Thread(target=node.run, kwargs={"install_signals": False}, daemon=True)
    thread.start()
    try:
        report = conform.run("localize", session, robot=robot, startup_s=60, step_s=30)
    finally:
        node.request_stop()
        thread.join(20)
        session.close()
    print(report.table())
    assert report.passed, report.failed
    # on the office's exact depth it lands within a few centimetres of the truth
    assert report.figures["max_position_error_m"] < 0.1
    assert node.counters.rejected >= 3 and node.frames_done >= 4
    assert not thread.is_alive()
