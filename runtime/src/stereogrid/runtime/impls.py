"""The implementations each swappable service has, by name: the command that runs each one.

A graph service may name one (`{id: "stereo", impl: "sgbm"}`) instead of giving a command; the
A/B replay (`stereogrid ab --swap stereo=sgbm`) takes its variants from here. "ours" is the
implementation in this repository's service package; the others are the second implementations
behind the same contract (proto/contracts/).
"""

from __future__ import annotations

IMPLEMENTATIONS: dict[str, dict[str, list[str]]] = {
    "stereo": {
        "ours": ["stereogrid", "stereo"],
        "sgbm": ["stereogrid", "stereo-sgbm"],
    },
    "grid": {
        "ours": ["stereogrid", "grid"],
        "octomap": ["stereogrid", "grid-octomap"],
    },
    "localize": {
        "ours": ["stereogrid", "localize"],
        "gicp": ["stereogrid", "localize-gicp"],
    },
    "planner": {
        "ours": ["stereogrid", "planner"],
    },
}


def command_for(service: str, impl: str) -> list[str]:
    """The command of `impl` of `service`; a ValueError naming the known ones otherwise."""
    known = IMPLEMENTATIONS.get(service)
    if known is None:
        raise ValueError(
            f"service {service!r} has no known implementations (services with some: "
            f"{', '.join(IMPLEMENTATIONS)})"
        )
    if impl not in known:
        raise ValueError(
            f"{service}: implementation {impl!r} is unknown (known: {', '.join(known)})"
        )
    return list(known[impl])
