"""Every command, given what an operator gets wrong, says so in one line: never a traceback.

Each case runs one real `stereogrid` command line in its own process (forked from one that imported
the services once: tests/cli/command_forks.py) against real files, a real port held by another
socket, a real graph file and real certificates. It must exit non-zero, print no traceback, and
end with one line naming what is wrong. The parser's own command tables are the list of commands:
one without a case here fails `test_every_command_has_a_mistake_case`.
"""

from __future__ import annotations

import datetime
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from stereogrid.runtime import bus, routers, security
from tests.conftest import REPO, wait_until

STEREOGRID = str(Path(sys.executable).with_name("stereogrid"))

UNREACHABLE = "tcp/127.0.0.1:1"  # nothing listens on port 1

# (command, its arguments, a fragment of the one line that must end its output). Placeholders:
# {missing} a path that does not exist, {blocked} a path under a regular file (no folder can be
# made there, even as root), {held} a tcp endpoint another socket listens on, {tmp} a scratch
# folder, {junk_mcap} / {junk_grid} files of the wrong kind, {typo_graph} a graph with a misspelt
# setting, {expired_graph} a two-host graph whose base certificate has expired (and
# {uncertified_graph} one whose certificates are missing), {held_graph} a graph whose router port
# is {held}.
CASES: list[tuple[str, str, str]] = [
    ("demo", "--frames 99", "--frames: 99 is out of range"),
    ("demo", "--graph {missing}.json5", "does not exist"),
    ("record", "{blocked}/bus.mcap --listen tcp/127.0.0.1:0", "is a file"),
    ("record", "{tmp}/r.mcap --listen {held}", "is already in use"),
    ("replay", "{missing}.mcap", "does not exist; check the path"),
    ("replay", "{junk_mcap} --wait 0", "is not an MCAP file"),
    ("export-foxglove", "{missing}.mcap {tmp}/f.mcap", "is not a file"),
    ("export-foxglove", "{junk_mcap} {tmp}/f.mcap", "is not an MCAP file"),
    ("run", "{typo_graph} --run-dir {tmp}/run", "unknown setting 'rate_hzz'"),
    ("run", "{held_graph} --run-dir {tmp}/run2 --duration 5", "is already in use"),
    ("run", "{expired_graph} --host base --run-dir {tmp}/run3", "base.pem expired on"),
    ("run", "{uncertified_graph} --host base --run-dir {tmp}/run4", "stereogrid certs init"),
    ("run", "{missing}.json5", "does not exist"),
    ("validate", "{typo_graph}", "unknown setting 'rate_hzz'"),
    ("status", f"--connect {UNREACHABLE}", f"nothing answers at {UNREACHABLE}"),
    ("status", f"--mode client --connect {UNREACHABLE}", f"nothing answers at {UNREACHABLE}"),
    ("bench deploy", "--frames 0", "--frames: 0 is out of range"),
    ("bench bus", "--count 0", "--count: 0 is out of range"),
    ("bench soak", "--minutes 0", "--minutes: 0 is out of range"),
    ("bench camera", "--source video:{missing}.avi", "needs its calibration, calib=PATH"),
    ("bench sim", "--width -1", "too small"),
    ("bench calibrate", "--repeat 0", "--repeat: 0 is out of range"),
    ("bench stereo", "--repeat 0", "--repeat: 0 is out of range"),
    ("bench rays", "--rays -1", "rays >= 1"),
    ("bench sparse", "--rays 0", "rays >= 100"),
    ("bench window", "--route 30 --margin 12", "window margin_m must lie in"),
    ("bench localize", "--repeats 0", "--repeats: 0 is out of range"),
    ("bench planner", "--paths -1", "--paths: -1 is out of range"),
    ("bench pipeline", "--count 0", "--count: 0 is out of range"),
    ("eval sim", "--seed -5", "--seed: -5 is out of range"),
    ("eval calibrate", "--noise -1", "noise"),
    ("eval stereo", "--left {missing}.png --right {missing}.png", "go together"),
    (
        "eval stereo",
        "--left {missing}.png --right {missing}.png --gt {missing}.pfm",
        "does not exist",
    ),
    ("eval localize", "kitti:{missing} --skip-office", "KITTI folder is missing"),
    ("eval planner", "--paths 0", "--paths: 0 is out of range"),
    ("eval map", "--seed -5", "--seed: -5 is out of range"),
    ("eval floor", "--cell 0", "--cell: 0 is out of range"),
    ("eval heldout", "kitti:{missing}", "KITTI folder is missing"),
    ("certs init", "{blocked}/certs", "is a file"),
    ("conform", f"grid --mode client --connect {UNREACHABLE}", "nothing answers at"),
    ("fuzz", "grid --cases -1", "--cases -1"),
    ("sim", "office --frames 1 --quiet --out {blocked}/sim", "is a file"),
    ("sim", "office --frames -3 --quiet --out {tmp}/sim", "--frames: -3 is out of range"),
    ("camera", "--source kitti:{missing}", "KITTI folder is missing"),
    ("camera", "--listen {held}", "is already in use"),
    (
        "camera",
        "--source 'video:{missing}.avi?calib={missing}.yaml'",
        "calibration file is missing",
    ),
    ("calibrate flatfish", "{missing}.png --distance 1 --spacing 0.1", "image file is missing"),
    ("calibrate target", "--left '{missing}*.png' --right '{missing}*.png'", "no"),
    ("calibrate import", "kitti {missing}.txt", "calibration file is missing"),
    ("calibrate rectify", "{missing}.json {missing}.png", "calibration file is missing"),
    ("calibrate node", "--zenoh {missing}.json5", "does not exist"),
    ("stereo", "--listen {held}", "is already in use"),
    ("stereo-sgbm", "--connect nonsense", "bad endpoint 'nonsense'"),
    ("grid", "--set bogus=1", "unknown setting 'bogus'"),
    ("grid", "--listen {held}", "is already in use"),
    ("grid-octomap", "--zenoh {missing}.json5", "does not exist"),
    ("grid-export", "{missing}.sggrid --out {tmp}/export", "does not exist"),
    ("grid-export", "{junk_grid} --out {tmp}/export", "not a stereogrid grid checkpoint"),
    ("grid-model", "--out {blocked}/model", "is a file"),
    ("localize", "--map {junk_grid}", "not a stereogrid grid checkpoint"),
    ("localize-gicp", "--map {missing}.sggrid", "does not exist"),
    ("plan", "--goal abc", "--goal 'abc'"),
    ("plan", f"--goal 1,2 --start 0,0 --mode client --connect {UNREACHABLE}", "nothing answers"),
    ("check-path", "--path 'x;y'", "path point 0 'x'"),
    ("check-path", "--path '0,0;1,1' --rpc-timeout 1", "is robot1's planner running"),
    ("navigate", "--set bogus=1", "unknown setting 'bogus'"),
    ("planner", "--listen {held}", "is already in use"),
    ("ab", "{missing}.mcap --swap stereo=ours --swap stereo=sgbm", "does not exist"),
    (
        "ab",
        "{junk_mcap} --graph {repo}/deploy/local.json5 --swap stereo=ours --swap stereo=sgbm",
        "is not a readable MCAP bus log",
    ),
    ("map", "kitti:{missing} --out {tmp}/map", "KITTI folder is missing"),
    ("map", "sim:office --frames 1 --quiet --no-rerun --out {blocked}/map", "is a file"),
]


class Forks:
    """The fork server (tests/cli/command_forks.py): one request, one answer, in order."""

    def __init__(self):
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "tests" / "cli" / "command_forks.py")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        assert json.loads(self.proc.stdout.readline()) == {"ready": True}

    def ask(self, request: dict) -> dict:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def forks():
    server = Forks()
    yield server
    server.close()


@pytest.fixture(scope="module")
def held_port():
    """A port another process's socket listens on (as a running graph's router would)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def _graph(path: Path, data: dict) -> str:
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture(scope="module")
def places(tmp_path_factory, held_port) -> dict[str, str]:
    tmp = tmp_path_factory.mktemp("mistakes")
    (tmp / "a_file").write_text("a regular file, where a folder would be needed\n")
    (tmp / "junk.mcap").write_bytes(b"this is not an MCAP file at all\n")
    (tmp / "junk.sggrid").write_bytes(b"nor is this a grid checkpoint\n")
    from stereogrid.runtime.config import read_json5

    local = read_json5(REPO / "deploy" / "local.json5")
    for service in local["services"]:
        if service["id"] == "camera":
            service["config"]["rate_hzz"] = service["config"].pop("rate_hz")
    local["zenoh"]["router"] = f"tcp/127.0.0.1:{bus.free_port()}"
    certs = tmp / "certs"
    security.init_certs(certs, ["robot", "base"])
    past = datetime.datetime.now(datetime.UTC) - datetime.timedelta(days=10)
    security.issue_host_cert(certs, "base", days=3, not_before=past)
    sleeper = {"id": "sleeper", "command": ["sleep", "30"], "host": "base"}
    two_hosts = {
        "name": "expired",
        "robot": "robot1",
        "hosts": {
            "robot": {"router": f"tcp/127.0.0.1:{bus.free_port()}", "connect": "base"},
            "base": {
                "router": f"tcp/127.0.0.1:{bus.free_port()}",
                "listen": f"tls/127.0.0.1:{bus.free_port()}",
            },
        },
        "link": {"certs": str(certs)},
        "services": [sleeper],
    }
    held = {
        "name": "held",
        "robot": "robot1",
        "zenoh": {"router": f"tcp/127.0.0.1:{held_port}"},
        "services": [{"id": "sleeper", "command": ["sleep", "30"]}],
    }
    return {
        "tmp": str(tmp),
        "repo": str(REPO),
        "missing": str(tmp / "no_such_thing"),
        "blocked": str(tmp / "a_file"),
        "held": f"tcp/127.0.0.1:{held_port}",
        "junk_mcap": str(tmp / "junk.mcap"),
        "junk_grid": str(tmp / "junk.sggrid"),
        "typo_graph": _graph(tmp / "typo.json5", local),
        "expired_graph": _graph(tmp / "expired.json5", two_hosts),
        "held_graph": _graph(tmp / "held.json5", held),
        "uncertified_graph": _graph(
            tmp / "uncertified.json5", {**two_hosts, "link": {"certs": str(tmp / "no_certs")}}
        ),
    }


def test_every_command_has_a_mistake_case(forks):
    commands = set(forks.ask({"list": True})["commands"])
    covered = {command for command, _, _ in CASES}
    assert commands - covered == set(), "commands without an operator-mistake case"
    assert covered - commands == set(), "cases for commands the parser does not list"


def _final_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else ""


@pytest.mark.parametrize(
    ("command", "arguments", "expected"),
    CASES,
    ids=[f"{c}: {a.split()[0]}" for c, a, _ in CASES],
)
def test_a_mistake_is_one_line_not_a_traceback(forks, places, command, arguments, expected):
    import shlex

    argv = command.split() + shlex.split(arguments.format(**places))
    got = forks.ask({"argv": argv, "timeout": 90, "cwd": places["tmp"]})
    shown = f"stereogrid {shlex.join(argv)} -> exit {got['rc']} in {got['seconds']:.1f} s\n"
    shown += f"stdout: {got['stdout'][-1500:]}\nstderr: {got['stderr'][-3000:]}"
    assert got["rc"] not in (0, 124), shown
    assert "Traceback" not in got["stderr"] + got["stdout"], shown
    # the error is the last thing said (validate's verdict is its output, on stdout)
    final = _final_line(got["stderr"]) or _final_line(got["stdout"])
    assert expected in final, shown


def test_debug_keeps_the_traceback(forks, places):
    argv = ["--debug", "replay", places["missing"] + ".mcap"]
    got = forks.ask({"argv": argv, "timeout": 60, "cwd": places["tmp"]})
    assert got["rc"] != 0 and "Traceback" in got["stderr"], got
    got = forks.ask(
        {
            "argv": argv[1:],
            "timeout": 60,
            "cwd": places["tmp"],
            "env": {"STEREOGRID_DEBUG": "1"},
        }
    )
    assert got["rc"] != 0 and "Traceback" in got["stderr"], got


def test_a_second_run_of_a_running_graph_names_the_first(forks, tmp_path):
    """The issue's case: `stereogrid run GRAPH` while one runs. The second says which run holds
    the router port (from the routers `stereogrid run` registers here) and the first goes on."""
    endpoint = f"tcp/127.0.0.1:{bus.free_port()}"
    graph = _graph(
        tmp_path / "twice.json5",
        {
            "name": "twice",
            "robot": "robot1",
            "zenoh": {"router": endpoint},
            "services": [{"id": "sleeper", "command": ["sleep", "60"]}],
        },
    )
    first = subprocess.Popen(
        [STEREOGRID, "run", graph, "--run-dir", str(tmp_path / "run1")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_until(
            lambda: any(r.endpoint == endpoint and r.pid == first.pid for r in routers.running()),
            timeout=30,
        )
        argv = ["run", graph, "--run-dir", str(tmp_path / "run2")]
        got = forks.ask({"argv": argv, "timeout": 60, "cwd": str(tmp_path)})
        assert got["rc"] == 2 and "Traceback" not in got["stderr"], got
        assert _final_line(got["stderr"]) == (
            f"stereogrid run: error: {endpoint} is held by the `stereogrid run` of graph twice "
            f"(host localhost, pid {first.pid}); stop that one first (Ctrl-C where it runs), or "
            "give this graph another router port"
        )
        time.sleep(0.5)
        assert first.poll() is None  # the first run is untouched
    finally:
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=30)
    assert first.returncode == 0, err[-2000:]
