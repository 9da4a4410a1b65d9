"""The versioned key space: topics, procedures and liveliness tokens.

    sg/@v1/{robot}/{service}/{output}         topics
    sg/@v1/{robot}/{service}/@rpc/{name}      procedures
    sg/@v1/{robot}/{service}/@alive/{node}    liveliness tokens

Every key in the project is built here; nothing concatenates keys by hand.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "sg/@v1"
ALL = f"{PREFIX}/**"
_CHUNK = re.compile(r"^[a-z0-9]+(?:_[a-z0-9]+)*$")


class KeySpaceError(ValueError):
    """A key chunk that is not snake_case, or a key outside the stereogrid key space."""


def _chunk(value: str, what: str) -> str:
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise KeySpaceError(
            f"{what} {value!r} is not a snake_case key chunk ([a-z0-9] words joined by '_')"
        )
    return value


def topic(robot: str, service: str, output: str) -> str:
    return (
        f"{PREFIX}/{_chunk(robot, 'robot')}/{_chunk(service, 'service')}/{_chunk(output, 'output')}"
    )


def procedure(robot: str, service: str, name: str) -> str:
    return f"{PREFIX}/{_chunk(robot, 'robot')}/{_chunk(service, 'service')}/@rpc/{_chunk(name, 'procedure')}"


def liveliness(robot: str, service: str, node_id: str) -> str:
    return f"{PREFIX}/{_chunk(robot, 'robot')}/{_chunk(service, 'service')}/@alive/{_chunk(node_id, 'node id')}"


def liveliness_all(robot: str = "*") -> str:
    robot_part = robot if robot == "*" else _chunk(robot, "robot")
    return f"{PREFIX}/{robot_part}/*/@alive/*"


def service_topics(robot: str = "*", service: str = "*") -> str:
    """Selector for every output of a service (or of every service with '*')."""
    robot_part = robot if robot == "*" else _chunk(robot, "robot")
    service_part = service if service == "*" else _chunk(service, "service")
    return f"{PREFIX}/{robot_part}/{service_part}/*"


@dataclass(frozen=True)
class Key:
    robot: str
    service: str
    kind: str  # "topic", "rpc" or "alive"
    name: str

    @property
    def service_node(self) -> tuple[str, str]:
        """(service, node id) of a liveliness key."""
        return (self.service, self.name)

    def __str__(self) -> str:
        if self.kind == "topic":
            return topic(self.robot, self.service, self.name)
        if self.kind == "rpc":
            return procedure(self.robot, self.service, self.name)
        return liveliness(self.robot, self.service, self.name)


def parse(key: str) -> Key:
    """Split a concrete key back into its parts; raise KeySpaceError for keys outside the space."""
    parts = str(key).split("/")
    if len(parts) < 5 or "/".join(parts[:2]) != PREFIX:
        raise KeySpaceError(f"{key!r} is not a stereogrid key ({PREFIX}/robot/service/...)")
    robot, service, rest = parts[2], parts[3], parts[4:]
    _chunk(robot, "robot")
    _chunk(service, "service")
    if len(rest) == 1:
        return Key(robot, service, "topic", _chunk(rest[0], "output"))
    if len(rest) == 2 and rest[0] in ("@rpc", "@alive"):
        return Key(robot, service, "rpc" if rest[0] == "@rpc" else "alive", _chunk(rest[1], "name"))
    raise KeySpaceError(f"{key!r} has an unknown shape after the service chunk")


def status_all(robot: str = "*") -> str:
    """Selector for every node's NodeStatus topic."""
    robot_part = robot if robot == "*" else _chunk(robot, "robot")
    return f"{PREFIX}/{robot_part}/*/status"
