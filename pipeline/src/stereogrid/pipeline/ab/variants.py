"""Variants of an A/B replay: `--swap stereo=sgbm` is one variant (the graph with that service's
implementation swapped), `--swap stereo=sgbm,grid=octomap` one with two swapped; every service
not named runs the log's graph's own (ours). Variants are labelled a, b, c ... in order.

Which services run: the graph file's mapping chain (stereo -> grid), and localize where a variant
swaps it. A replay that swaps stereo in any variant runs stereo and grid from the log's frames;
one that swaps only the grid runs the grid from the log's recorded evidence, the rest of the
graph being literally the recorded one; one that swaps localize runs stereo, grid and localize
from the log's frames (localize against the grid's live snapshots), each variant's stereo and
grid the same.
"""

from __future__ import annotations

import string
from dataclasses import dataclass, field
from pathlib import Path

from stereogrid.runtime import graph as graph_mod
from stereogrid.runtime import impls

from .log import ABError

CHAIN = ("stereo", "grid")  # the mapping stages an A/B replay runs, in order
SWAPPABLE = (*CHAIN, "localize")  # localize runs beside the chain, against the grid's snapshots
LABELS = string.ascii_lowercase


@dataclass
class Variant:
    label: str  # a, b, c ...
    impls: dict[str, str] = field(default_factory=dict)  # service -> implementation

    @property
    def robot(self) -> str:
        return f"ab_{self.label}"

    def impl(self, service: str) -> str:
        return self.impls.get(service, "ours")

    def describe(self) -> str:
        shown = [*CHAIN, *(["localize"] if "localize" in self.impls else [])]
        return ", ".join(f"{s}={self.impl(s)}" for s in shown)


def parse_swaps(swaps: list[str]) -> list[Variant]:
    """--swap values -> variants; ABError with a sentence for a wrong one."""
    if len(swaps) < 2:
        raise ABError(f"an A/B replay needs at least two --swap variants, got {len(swaps)} "
                      "(e.g. --swap stereo=ours --swap stereo=sgbm)")  # fmt: skip
    if len(swaps) > len(LABELS):
        raise ABError(f"at most {len(LABELS)} variants")
    out = []
    for i, text in enumerate(swaps):
        chosen: dict[str, str] = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            service, eq, impl = part.partition("=")
            if not eq or not service or not impl:
                raise ABError(f"--swap {text!r}: expected SERVICE=IMPL[,SERVICE=IMPL]")
            if service not in SWAPPABLE:
                raise ABError(f"--swap {text!r}: the A/B replay swaps {', '.join(CHAIN)} or "
                              f"localize, not {service!r}")  # fmt: skip
            try:
                impls.command_for(service, impl)
            except ValueError as exc:
                raise ABError(f"--swap {text!r}: {exc}") from None
            if service in chosen:
                raise ABError(f"--swap {text!r}: {service} is named twice")
            chosen[service] = impl
        if not chosen:
            raise ABError(f"--swap {text!r}: names no service")
        out.append(Variant(LABELS[i], chosen))
    return out


def stages_to_run(variants: list[Variant], has_evidence: bool) -> tuple[str, ...]:
    """The chain's stages every variant runs (the first swapped stage onward; the stage before
    it is replayed from the log); a localize swap runs the whole chain and localize beside it."""
    swapped = {s for v in variants for s in v.impls}
    if "localize" in swapped:
        return (*CHAIN, "localize")
    if "stereo" in swapped or not has_evidence:
        return CHAIN
    return ("grid",)


def service_configs(graph_path: str | Path) -> dict[str, dict]:
    """Each chain service's config table from the graph file (its base graphs applied)."""
    try:
        g = graph_mod.load(graph_path)
    except graph_mod.GraphError as exc:
        raise ABError(f"--graph: {exc}") from None
    configs = {s.id: dict(s.config) for s in g.services}
    missing = [s for s in CHAIN if s not in configs]
    if missing:
        raise ABError(
            f"--graph {graph_path}: no {', '.join(missing)} service to take settings from"
        )
    return configs


def localize_config(configs: dict[str, dict]) -> dict:
    """The localize service's settings: the graph's localize service's where it has one; else
    the localize defaults with the local grids thrown by the grid's sensor model constants (as
    deploy/robot_base.json5 sets them: a wider local smear than the map's pulls registrations
    forward, services/localize/README.md "The loop")."""
    if "localize" in configs:
        return dict(configs["localize"])
    from stereogrid.grid import SensorModelConfig

    known = set(SensorModelConfig.__dataclass_fields__)
    model = {k: v for k, v in (configs["grid"].get("model") or {}).items() if k in known}
    return {"model": model, "queue_size": 64}
