"""The recorder node's settings: the file, the keys, how often it flushes and how it compresses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from annotated_types import Gt

from stereogrid.runtime import keys


@dataclass
class RecorderConfig:
    output: str = "out/bus.mcap"
    key_expr: str = keys.ALL
    # A chunk is closed at least this often, bounding what a SIGKILL can lose.
    flush_period_s: Annotated[float, Gt(0)] = 1.0
    chunk_size: Annotated[int, Gt(0)] = 4 * 1024 * 1024
    compression: Literal["zstd", "lz4", "none"] = "zstd"
