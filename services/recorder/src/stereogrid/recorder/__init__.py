"""stereogrid recorder service: bus ⇄ MCAP."""

from stereogrid.recorder.node import RecorderConfig, RecorderNode, ReplayResult, replay

__all__ = ["RecorderConfig", "RecorderNode", "ReplayResult", "replay"]
