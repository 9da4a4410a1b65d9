"""Operator mistakes as one line: what is wrong and what to do, never a traceback.

`stereogrid` (cli/main.py) hands every exception a command raises to `describe`. A kind an
operator causes (a value out of range, a missing or unreadable file, a folder that cannot be
written, a full disk, a port another process holds, an endpoint nothing answers on) becomes
`stereogrid CMD: error: WHAT; WHAT TO DO` and exit code 2. Anything else is a bug and keeps its
traceback, as does everything under `stereogrid --debug` or STEREOGRID_DEBUG=1.
"""

from __future__ import annotations

import errno
import os

DEBUG_ENV = "STEREOGRID_DEBUG"
EXIT_CODE = 2


def debug_wanted(argv: list[str]) -> bool:
    return "--debug" in argv or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def _path(exc: OSError) -> str:
    return str(exc.filename) if exc.filename is not None else ""


def _first_file_above(path: str) -> str:
    """The nearest existing ancestor of path that is a file (why a folder cannot be made there)."""
    p = os.path.abspath(path)
    while True:
        if os.path.isfile(p):
            return p
        parent = os.path.dirname(p)
        if parent == p:
            return ""
        p = parent


def _os_error(exc: OSError) -> str:
    path = _path(exc)
    what = exc.strerror or str(exc)
    code = exc.errno
    if code == errno.ENOSPC or code == errno.EDQUOT:
        where = f" writing {path}" if path else ""
        return f"no space left on the device{where}; free some space or write to another disk"
    if code == errno.EADDRINUSE:
        return (
            f"address already in use ({exc}); another `stereogrid run` or node may hold the "
            "port: stop it (`stereogrid status` lists the graphs running here) or use another"
        )
    if code in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH, errno.ETIMEDOUT):
        return f"{what}; check the address, and that the other end is running"
    if isinstance(exc, FileNotFoundError):
        if not path:  # raised with a sentence of our own
            text = str(exc)
            return text if "; " in text else f"{text}; check the path"
        return f"{path} does not exist; check the path"
    if isinstance(exc, NotADirectoryError) or (
        isinstance(exc, FileExistsError) and path and os.path.isfile(path)
    ):
        blocker = _first_file_above(path) if path else ""
        if blocker and blocker != os.path.abspath(path):
            return f"cannot write {path}: {blocker} is a file, not a folder; choose another folder"
        return f"{path} is a file where a folder is needed; choose another output folder"
    if isinstance(exc, IsADirectoryError):
        return f"{path} is a folder, not a file; give a file's path"
    if isinstance(exc, PermissionError) or code in (errno.EACCES, errno.EPERM):
        return f"{path or exc}: permission denied; choose a path this user can read and write"
    if code == errno.EROFS:
        return f"cannot write {path}: the filesystem is read-only; choose another output folder"
    return f"{what}{f' ({path})' if path else ''}; check the path and the device"


def describe(exc: BaseException, command: str) -> str | None:
    """The one line for an operator mistake ('WHAT; WHAT TO DO'), None for a bug."""
    from stereogrid.runtime.bus import BusError, RpcError

    if isinstance(exc, BusError):
        return str(exc)
    if isinstance(exc, RpcError):
        if exc.code == "timeout":
            return (
                f"{exc.message}: is the service running and reachable? `stereogrid status` "
                "lists the live ones"
            )
        return f"{exc}; the service refused the request"
    if isinstance(exc, OSError):
        return _os_error(exc)
    if isinstance(exc, ValueError):
        text = str(exc) or type(exc).__name__
        if "; " in text or " --" in text:  # it says what to do already
            return text
        return f"{text}; see `stereogrid {command} --help`"
    try:
        import zenoh
    except ImportError:  # pragma: no cover - zenoh is a dependency of the runtime
        return None
    if isinstance(exc, zenoh.ZError):
        reason = str(exc).split(" at /")[0]
        return f"zenoh: {reason}; check the bus settings (--zenoh, --listen, --connect)"
    return None


def command_name(args) -> str:
    """The words that name the command run (`eval map`, `calibrate flatfish`, `certs init`)."""
    words = [getattr(args, "command", "") or ""]
    for attr in ("stage", "calibrate_command", "certs_command"):
        value = getattr(args, attr, None)
        if isinstance(value, str) and value:
            words.append(value)
            break
    return " ".join(w for w in words if w)
