"""The recorder node's settings: the file, the keys, how often it flushes and how it compresses."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from annotated_types import Gt, Lt

from stereogrid.runtime import keys

# Foxglove's views show a grid cell from this probability: the grid's default occupied threshold.
OCCUPIED = 0.7


@dataclass
class RecorderConfig:
    output: str = "out/bus.mcap"
    key_expr: str = keys.ALL
    # A chunk is closed at least this often, bounding what a SIGKILL can lose.
    flush_period_s: Annotated[float, Gt(0)] = 1.0
    chunk_size: Annotated[int, Gt(0)] = 4 * 1024 * 1024
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    # Foxglove's well-known schemas beside ours (images, point clouds, poses, paths: see
    # recorder/foxglove.py), so that Foxglove shows the log as a scene; costs the recorder the
    # decoding of each frame, evidence and snapshot it records.
    foxglove: bool = False
    foxglove_occupied: Annotated[float, Gt(0), Lt(1)] = OCCUPIED  # a grid cell shown from this p
    # Keys ending in a "{service}/{output}" named here are recorded at most once per so many
    # seconds (e.g. {"grid/snapshot": 5.0}: whole maps four times a second are most of a log's
    # bytes, and the map is the evidence and poses folded, which the log holds in full).
    min_period_s: dict[str, Annotated[float, Gt(0)]] = field(default_factory=dict)

    def validate(self) -> None:
        for suffix in self.min_period_s:
            parts = suffix.split("/")
            if len(parts) != 2 or not all(parts):
                raise ValueError(
                    f"min_period_s: {suffix!r} is not a 'service/output' pair (e.g. 'grid/snapshot')"
                )
