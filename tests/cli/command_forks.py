"""A `stereogrid` that starts once and forks a fresh process for each command line it is given.

Importing every service (numba, OpenCV, SciPy) takes seconds; a test that runs fifty command lines
would spend minutes on it. This process imports them once (`stereogrid.cli.main.build_parser()`),
then, for each JSON request on stdin, forks: the child runs `stereogrid.cli.main.main(argv)` as the
console script would (its exit status, its own stdout and stderr, an uncaught exception printed as
Python prints one) and the parent answers one JSON line: rc, stdout, stderr, seconds. Nothing here
opens a zenoh session, so each child starts one of its own from nothing.

Requests: {"argv": [...], "timeout": S, "cwd": DIR, "env": {...}}, or {"list": true} for the
command lines the parser knows ("eval map", "calibrate flatfish", ...).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import tempfile
import time
import traceback


def leaf_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> list[str]:
    """Every runnable command line's words, from the parser's own sub-command tables."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += leaf_commands(sub, (*prefix, name))
    return found or [" ".join(prefix)]


def _child(argv: list[str], out_path: str, err_path: str, cwd: str, env: dict) -> None:
    from stereogrid.cli.main import main

    code = 1
    try:
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        for fd, path in ((1, out_path), (2, err_path)):
            target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(target, fd)
            os.close(target)
        sys.stdout = open(1, "w", closefd=False, buffering=1)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False, buffering=1)  # noqa: SIM115
        os.chdir(cwd)
        os.environ.update(env)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        logging.root.handlers.clear()  # the command's setup_logging writes to this stderr
        code = main(argv)
    except SystemExit as exc:  # what the interpreter does with one at the top
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(int(code) & 0xFF)


def run(request: dict) -> dict:
    with tempfile.TemporaryDirectory(prefix="sg-fork-") as tmp:
        out_path, err_path = os.path.join(tmp, "out"), os.path.join(tmp, "err")
        t0 = time.monotonic()
        pid = os.fork()
        if pid == 0:
            _child(
                request["argv"], out_path, err_path, request.get("cwd", "."), request.get("env", {})
            )
        deadline = t0 + float(request.get("timeout", 60))
        status = None
        while status is None:
            done, raw = os.waitpid(pid, os.WNOHANG)
            if done:
                status = raw
            elif time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                status = -1
            else:
                time.sleep(0.02)
        rc = 124 if status == -1 else os.waitstatus_to_exitcode(status)
        with open(out_path, errors="replace") as f_out, open(err_path, errors="replace") as f_err:
            return {
                "rc": rc,
                "stdout": f_out.read(),
                "stderr": f_err.read(),
                "seconds": time.monotonic() - t0,
            }


def serve() -> None:
    from stereogrid.cli.main import build_parser

    parser = build_parser()  # imports every service once, before any fork
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        listing = request.get("list")
        answer = {"commands": leaf_commands(parser)} if listing else run(request)
        print(json.dumps(answer), flush=True)


if __name__ == "__main__":
    serve()
