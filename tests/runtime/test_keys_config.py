from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from stereogrid.runtime import config, keys


def test_keys_follow_the_versioned_space():
    assert keys.topic("robot1", "camera", "frames") == "sg/@v1/robot1/camera/frames"
    assert keys.procedure("robot1", "grid", "snapshot") == "sg/@v1/robot1/grid/@rpc/snapshot"
    assert keys.liveliness("robot1", "grid", "grid_1") == "sg/@v1/robot1/grid/@alive/grid_1"
    parsed = keys.parse("sg/@v1/robot1/grid/@rpc/snapshot")
    assert (parsed.robot, parsed.service, parsed.kind, parsed.name) == (
        "robot1",
        "grid",
        "rpc",
        "snapshot",
    )
    assert str(parsed) == "sg/@v1/robot1/grid/@rpc/snapshot"


@pytest.mark.parametrize("bad", ["Camera", "cam/era", "", "_x", "x_", "a__b", "frames/"])
def test_bad_chunks_are_refused(bad):
    with pytest.raises(keys.KeySpaceError, match="snake_case"):
        keys.topic("robot1", bad, "frames")


def test_parse_refuses_foreign_keys():
    with pytest.raises(keys.KeySpaceError, match="not a stereogrid key"):
        keys.parse("other/robot1/camera/frames")


@dataclass
class Inner:
    rate_hz: float = 10.0
    names: list[str] = field(default_factory=lambda: ["a"])


@dataclass
class Outer:
    robot: str = "robot1"
    count: int = 3
    enabled: bool = False
    inner: Inner = field(default_factory=Inner)


def test_defaults_then_file_then_command_line(tmp_path):
    path = tmp_path / "c.json5"
    path.write_text("{ count: 5, inner: { rate_hz: 2 } }  // comments are fine")
    resolved = config.resolve(Outer(), path, ["inner.rate_hz=7.5", "enabled=true", "robot=r2"])
    assert resolved == Outer(robot="r2", count=5, enabled=True, inner=Inner(rate_hz=7.5))
    out = config.write_resolved({"service": resolved}, tmp_path / "resolved.json")
    assert '"rate_hz": 7.5' in out.read_text()


def test_config_errors_say_what_is_wrong(tmp_path):
    with pytest.raises(config.ConfigError, match="unknown field 'cuont'"):
        config.resolve(Outer(), None, ["cuont=3"])
    with pytest.raises(config.ConfigError, match="count: expected an integer, got 'many'"):
        config.resolve(Outer(), None, ["count=many"])
    with pytest.raises(config.ConfigError, match="does not exist"):
        config.resolve(Outer(), tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ count: ")
    with pytest.raises(config.ConfigError, match="not valid json5"):
        config.resolve(Outer(), bad)
