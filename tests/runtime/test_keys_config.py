from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

import pytest
from annotated_types import Ge, Gt, Interval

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
    rate_hz: Annotated[float, Ge(0)] = 10.0
    names: list[str] = field(default_factory=lambda: ["a"])
    probability: Annotated[float, Interval(ge=0, le=1)] = 0.5


@dataclass
class Outer:
    robot: str = "robot1"
    count: Annotated[int, Gt(0)] = 3
    enabled: bool = False
    mode: Literal["auto", "off"] = "auto"
    inner: Inner = field(default_factory=Inner)
    lo: float = 0.0
    hi: float = 1.0

    def validate(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"need lo < hi, got {self.lo} and {self.hi}")


def test_defaults_then_file_then_command_line(tmp_path):
    path = tmp_path / "c.json5"
    path.write_text("{ count: 5, inner: { rate_hz: 2 } }  // comments are fine")
    resolved = config.resolve(Outer(), path, ["inner.rate_hz=7.5", "enabled=true", "robot=r2"])
    assert resolved == Outer(robot="r2", count=5, enabled=True, inner=Inner(rate_hz=7.5))
    out = config.write_resolved({"service": resolved}, tmp_path / "resolved.json")
    assert '"rate_hz": 7.5' in out.read_text()


def test_config_errors_say_what_is_wrong(tmp_path):
    with pytest.raises(config.ConfigError, match="unknown setting 'cuont'"):
        config.resolve(Outer(), None, ["cuont=3"])
    with pytest.raises(config.ConfigError, match="count: expected an integer, got 'many'"):
        config.resolve(Outer(), None, ["count=many"])
    with pytest.raises(config.ConfigError, match="does not exist"):
        config.resolve(Outer(), tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ count: ")
    with pytest.raises(config.ConfigError, match="not valid json5"):
        config.resolve(Outer(), bad)


def test_an_unknown_key_names_the_known_ones_and_the_nearest(tmp_path):
    with pytest.raises(config.ConfigError) as err:
        config.resolve(Outer(), {"inner": {"rate_hzz": 3}}, where="service camera")
    text = str(err.value)
    assert "service camera: unknown setting 'inner.rate_hzz'" in text
    assert "did you mean 'rate_hz'?" in text
    assert "known: names, probability, rate_hz" in text
    with pytest.raises(config.ConfigError) as err:
        config.resolve(Outer(), {"zzz": 1})
    assert "did you mean" not in str(err.value)  # nothing near: no guess


@pytest.mark.parametrize(
    ("override", "says"),
    [
        ("count=0", "count is 0, out of bounds: it must be > 0"),
        ("inner.rate_hz=-1", "inner.rate_hz is -1, out of bounds: it must be >= 0"),
        ("inner.probability=1.5", "inner.probability is 1.5, out of bounds: it must be <= 1"),
        ("mode=fast", "mode is 'fast'; expected one of 'auto' or 'off'"),
        ('count="3"', "count: expected an integer, got '3'"),  # strict: no strings for numbers
        ("count=2.5", "count: expected an integer, got 2.5"),
        ("count=true", "count: expected an integer, got True"),
        ("enabled=1", "enabled: expected true or false, got 1"),
        ("inner.names=[1]", "inner.names[0]: expected a string, got 1"),
        ("inner.rate_hz=NaN", "inner.rate_hz is not a finite number"),
        ("hi=-1", "need lo < hi, got 0.0 and -1.0"),  # the config's own validate() runs last
    ],
)
def test_a_value_out_of_bounds_or_of_the_wrong_type_is_refused_with_the_bound(override, says):
    with pytest.raises(config.ConfigError) as err:
        config.resolve(Outer(), None, [override])
    assert f"--set {override}: {says}" in str(err.value)


def test_an_integer_is_a_number_and_bad_defaults_are_caught():
    assert config.resolve(Outer(), {"inner": {"rate_hz": 3}}).inner.rate_hz == 3.0
    with pytest.raises(config.ConfigError, match="defaults: count is -1, out of bounds"):
        config.resolve(Outer(count=-1))
