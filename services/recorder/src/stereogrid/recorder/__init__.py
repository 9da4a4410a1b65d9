"""stereogrid recorder service: bus ⇄ MCAP."""

from stereogrid.recorder.config import RecorderConfig
from stereogrid.recorder.node import RecorderNode, ReplayResult, replay

__all__ = ["RecorderConfig", "RecorderNode", "ReplayResult", "replay"]
