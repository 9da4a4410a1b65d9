"""A node's `simd` setting: --simd (or a graph's `simd`) reaches stereogrid.simd.configure()
before the node warms up (compiles its kernels)."""

from __future__ import annotations

import json
import sys
import time

import pytest

from stereogrid import simd
from stereogrid.runtime import graph
from stereogrid.runtime.cli_common import add_node_args, node_config
from stereogrid.runtime.node import Node, NodeConfig
from stereogrid.runtime.recording import RecordingConfig


class _Seen(Exception):
    pass


class _Probe(Node):
    service = "probe"

    def warm_up(self) -> None:
        raise _Seen(simd.mode())


@pytest.fixture
def restore_simd():
    before = simd.mode()
    yield
    simd.configure(before)


@pytest.mark.parametrize("mode", simd.MODES)
def test_the_node_applies_its_simd_setting_before_warm_up(mode, restore_simd):
    simd.configure("off" if mode == "auto" else "auto")
    node = _Probe(NodeConfig(simd=mode, rerun=RecordingConfig(sink="off")))
    with pytest.raises(_Seen) as seen:
        node.run(install_signals=False)
    assert seen.value.args == (mode,)


def test_unset_the_node_leaves_the_switch_alone(restore_simd):
    simd.configure("off")
    with pytest.raises(_Seen) as seen:
        _Probe(NodeConfig(rerun=RecordingConfig(sink="off"))).run(install_signals=False)
    assert seen.value.args == ("off",)


def test_the_command_line_flag_is_the_node_setting():
    import argparse

    p = argparse.ArgumentParser()
    add_node_args(p)
    assert node_config(p.parse_args(["--simd", "off"])).simd == "off"
    assert node_config(p.parse_args([])).simd == ""
    with pytest.raises(SystemExit):
        p.parse_args(["--simd", "avx9"])


def test_a_graphs_simd_reaches_each_node_as_its_flag(tmp_path):
    argv = tmp_path / "argv.json"
    script = f"import json, sys; open({str(argv)!r}, 'w').write(json.dumps(sys.argv[1:]))"
    path = tmp_path / "g.json5"
    path.write_text(
        json.dumps(
            {
                "name": "t",
                "robot": "robot1",
                "simd": "off",
                "services": [{"id": "probe", "command": [sys.executable, "-c", script]}],
            }
        )
    )
    g = graph.load(path)
    assert g.simd == "off"
    sup = graph.Supervisor(g, run_dir=tmp_path / "run")
    sup.start()
    try:
        deadline = time.monotonic() + 30
        while not argv.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sup.stop()
    assert json.loads(argv.read_text()) == ["--simd", "off"]


def test_a_graph_refuses_an_unknown_simd_mode(tmp_path):
    path = tmp_path / "g.json5"
    path.write_text(json.dumps({"name": "t", "simd": "fast", "services": []}))
    with pytest.raises(graph.GraphError, match="simd is 'fast'; expected one of auto, off"):
        graph.load(path)
