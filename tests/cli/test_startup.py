"""The stereogrid command starts fast: a command imports only the service that provides it."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from stereogrid.cli import main

HEAVY = ("numba", "cv2", "scipy", "skimage", "rerun")


def registered(module_name: str) -> tuple[set[str], set[str]]:
    """(top-level commands, 'bench X'/'eval X' stages) that one plugin adds."""
    base = main.build_parser(())
    full = main.build_parser((module_name,))

    def commands(parser):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        out = set(sub.choices)
        for group in ("bench", "eval"):
            inner = next(
                a for a in sub.choices[group]._actions if isinstance(a, argparse._SubParsersAction)
            )
            out |= {f"{group} {stage}" for stage in inner.choices}
        return out

    added = commands(full) - commands(base)
    return {c for c in added if " " not in c}, {c for c in added if " " in c}


@pytest.mark.parametrize("module_name", main.PLUGIN_MODULES)
def test_the_command_table_matches_what_each_plugin_registers(module_name):
    try:
        commands, stages = registered(module_name)
    except ModuleNotFoundError:
        pytest.fail(f"{module_name} is listed in PLUGIN_MODULES but is not installed")
    assert set(main.PLUGIN_COMMANDS.get(module_name, ())) == commands
    assert set(main.PLUGIN_STAGES.get(module_name, ())) == stages


def test_core_commands_import_no_service():
    code = (
        "import sys; from stereogrid.cli import main; "
        "main.build_parser(main.plugins_for(['record', 'x.mcap'])); "
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    assert main.plugins_for(["status", "--connect", "tcp/127.0.0.1:7447"]) == ()
    assert main.plugins_for(["bench", "bus", "--json"]) == ()
    assert main.plugins_for(["--help"]) is None


def test_every_bench_names_the_kernels_path_and_the_cpu():
    """bench bus (the one bench in the cli package) carries simd.describe() in its JSON, set once
    for every bench by the command line."""
    import json
    import subprocess
    import sys

    from stereogrid import simd

    out = subprocess.run(
        [sys.executable, "-m", "stereogrid.cli.main", "bench", "bus", "--json", "--count", "20",
         "--no-shm"],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["simd"] == simd.path() and result["cpu"] == simd.cpu()
    assert result["received"] == 20
