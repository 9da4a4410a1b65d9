"""`stereogrid bench soak`: the robot + base deployment for a long run, watched minute by minute.

The shipped graph runs as `stereogrid demo` runs it (two supervisors, their routers linked over
mutual TLS, on loopback here so that this process can listen at the base), the camera looping over
the office route at a fixed rate until the soak ends. Every `sample_s` each process of both hosts
(the two runners, which hold the routers, and every service, found through the supervisors'
pids.json) is sampled for its resident memory, open file descriptors and threads; a client at the
base's router takes every GridUpdate (capture -> base grid latency) and every NodeStatus (frames
published, drops, restarts).

Growth is measured against the first sample after the warm-up (two minutes, or a third of a short
soak): numba's caches, zenoh's buffers and the map's first touch of its pages belong to the start,
not to a leak. A process's `rss_growth` is its largest resident size after the warm-up over its
size at the warm-up's end, minus 1.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereogrid.cli import deployment


@dataclass
class _Sample:
    t: float
    rss: int
    fds: int
    threads: int


@dataclass
class _Watch:
    """What the client at the base hears: grid updates and the latest status of every node."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    updates: list[tuple[float, float]] = field(default_factory=list)  # (t, latency ms)
    frames_folded: int = 0
    statuses: dict = field(default_factory=dict)  # (service, node) -> NodeStatus
    log_path: Path | None = None  # the base recorder's file


def _processes(out: Path, procs: dict) -> dict[str, int]:
    """name -> pid of every process of both hosts (a restarted service: its new pid)."""
    pids = {f"{host}/runner": p.pid for host, p in procs.items()}
    for host in procs:
        try:
            table = json.loads((out / host / "pids.json").read_text())
        except (OSError, ValueError):
            continue
        for service, entry in table.items():
            if entry.get("pid"):
                pids[f"{host}/{service}"] = int(entry["pid"])
    return pids


def _sample(pids: dict[str, int], t: float, into: dict[str, list[_Sample]]) -> None:
    import psutil

    for name, pid in pids.items():
        try:
            p = psutil.Process(pid)
            with p.oneshot():
                s = _Sample(t, p.memory_info().rss, p.num_fds(), p.num_threads())
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
        into.setdefault(name, []).append(s)


def _listen(session, watch: _Watch, robot: str):
    from stereogrid.messages import codec
    from stereogrid.messages.codec import MessageError
    from stereogrid.runtime import bus, keys
    from stereogrid.v1 import grid_pb2, status_pb2

    def on_update(sample) -> None:
        try:
            msg = codec.decode(grid_pb2.GridUpdate, sample.payload.to_bytes(), None)
        except MessageError:
            return
        now = time.time_ns()
        with watch.lock:
            watch.frames_folded += 1
            if msg.frame_published_ns and now > msg.frame_published_ns:
                watch.updates.append((time.monotonic(), (now - msg.frame_published_ns) * 1e-6))

    def on_status(sample) -> None:
        try:
            msg = codec.decode(status_pb2.NodeStatus, sample.payload.to_bytes(), None)
        except MessageError:
            return
        with watch.lock:
            watch.statuses[(msg.service, msg.node_id)] = msg

    return [
        bus.RawSubscriber(session, keys.topic(robot, "grid", "updates"), on_update),
        bus.RawSubscriber(session, keys.status_all(robot), on_status),
    ]


def _counts(watch: _Watch) -> dict:
    """Frames the camera published, drops counted by any node, restarts by either supervisor."""
    with watch.lock:
        statuses = list(watch.statuses.values())
        folded = watch.frames_folded
    camera = [s for s in statuses if s.service == "camera"]
    return {
        "published": int(sum(s.processed for s in camera)),
        "folded": folded,
        "dropped": int(sum(s.dropped for s in statuses)),
        "rejected": int(sum(s.rejected for s in statuses)),
        "restarts": int(
            sum(s.metrics.get("restarts", 0.0) for s in statuses if s.service == "host")
        ),
    }


def _growth(series: list[_Sample], after: float) -> dict:
    late = [s for s in series if s.t >= after]
    if not late:
        return {}
    base = late[0]
    out = {
        "rss_mb_at_warm": base.rss / 2**20,
        "rss_mb_max": max(s.rss for s in late) / 2**20,
        "rss_mb_end": late[-1].rss / 2**20,
        "rss_growth": max(s.rss for s in late) / max(base.rss, 1) - 1.0,
        "fds": [min(s.fds for s in late), max(s.fds for s in late)],
        "threads": [min(s.threads for s in late), max(s.threads for s in late)],
        # the resident size at each whole minute (the last sample before it), for a plot
        "rss_mb_by_minute": [
            round(max((s for s in series if s.t <= m), key=lambda s: s.t).rss / 2**20, 1)
            for m in range(1, int(series[-1].t) + 1)
            if any(s.t <= m for s in series)
        ],
    }
    return out


def soak(
    out: Path,
    *,
    minutes: float,
    rate_hz: float,
    sample_s: float = 10.0,
    warmup_min: float | None = None,
    startup_timeout_s: float = 300.0,
    rerun: bool = True,
    progress=None,
) -> dict:
    """Run the deployment for `minutes` (after it is up) and report its figures."""
    from stereogrid.runtime import graph as g
    from stereogrid.runtime.bus import BusConfig, open_session

    if not minutes > 0:
        raise ValueError(f"--minutes {minutes}: must be more than 0")
    if not rate_hz > 0:
        raise ValueError(f"--rate {rate_hz}: must be more than 0 (a soak runs at a fixed rate)")
    warm = min(2.0, minutes / 3) if warmup_min is None else warmup_min
    samples: dict[str, list[_Sample]] = {}
    minutes_rows: list[dict] = []
    watch = _Watch()
    problems: list[str] = []
    with deployment.deployed(
        out,
        frames=0,
        rate_hz=rate_hz,
        use_netns=False,
        loop=True,
        checkpoint_period_s=5.0,
        rerun=rerun,
    ) as d:
        robot = g.load(d.graph).robot
        watch.log_path = out / "bus.mcap"
        session = open_session(
            BusConfig(
                mode="client",
                connect=[f"tcp/127.0.0.1:{d.ports['base']}"],
                listen=[],
                multicast_scouting=False,
            )
        )
        subs = _listen(session, watch, robot)
        try:
            # the soak's clock starts with the first pair in the base's grid: start-up (the
            # camera's preload, numba's caches) is not part of it
            deadline = time.monotonic() + startup_timeout_s
            while watch.frames_folded == 0 and time.monotonic() < deadline:
                if any(p.poll() is not None for p in d.procs.values()):
                    break
                time.sleep(0.25)
            if watch.frames_folded == 0:
                problems.append(f"no pair reached the base's grid in {startup_timeout_s:.0f} s")
            t0 = time.monotonic()
            end = t0 + minutes * 60.0
            next_sample = t0
            minute_start, counts_before = t0, _counts(watch)
            while True:
                now = time.monotonic()
                for host, p in d.procs.items():
                    if p.poll() is not None:
                        problems.append(f"the {host} runner exited with {p.returncode}")
                if problems or now >= end:  # a runner gone, or the time is up
                    break
                if now >= next_sample:
                    _sample(_processes(out, d.procs), (now - t0) / 60.0, samples)
                    next_sample += sample_s
                if now - minute_start >= 60.0:
                    row = _minute(watch, samples, minute_start, now, counts_before, t0)
                    minutes_rows.append(row)
                    minute_start, counts_before = now, _counts(watch)
                if progress is not None:
                    progress(now - t0)
                time.sleep(0.5)
            if time.monotonic() - minute_start > 1.0:  # the last part-minute
                minutes_rows.append(_minute(watch, samples, minute_start, time.monotonic(),
                                            counts_before, t0))  # fmt: skip
        finally:
            for sub in subs:
                sub.close()
            session.close()
    return _report(out, d.run, samples, minutes_rows, watch, warm, rate_hz, minutes, problems)


def _minute(watch: _Watch, samples, start: float, now: float, before: dict, t0: float) -> dict:
    with watch.lock:
        lat = [ms for t, ms in watch.updates if start <= t < now + 1e-9]
    counts = _counts(watch)
    rss = sum(s[-1].rss for s in samples.values() if s) / 2**20
    log_path = watch.log_path
    log_mb = log_path.stat().st_size / 2**20 if log_path and log_path.exists() else 0.0
    row = {
        "t_end_min": round((now - t0) / 60.0, 3),
        "published": counts["published"] - before["published"],
        "folded": counts["folded"] - before["folded"],
        "dropped": counts["dropped"] - before["dropped"],
        "rss_mb_total": round(rss, 1),
        "log_mb": round(log_mb, 1),  # the base's recording so far
    }
    if lat:
        row["latency_p50_ms"] = round(float(np.percentile(lat, 50)), 1)
        row["latency_p99_ms"] = round(float(np.percentile(lat, 99)), 1)
    return row


def _log_rate(rows: list[dict]) -> float:
    """MB a minute the base's recording grows by, from the first row's end to the last's."""
    if len(rows) < 2:
        return rows[0]["log_mb"] / max(rows[0]["t_end_min"], 1e-9) if rows else float("nan")
    a, b = rows[0], rows[-1]
    return (b["log_mb"] - a["log_mb"]) / max(b["t_end_min"] - a["t_end_min"], 1e-9)


def _report(out, run, samples, rows, watch, warm, rate_hz, minutes, problems) -> dict:
    per_process = {name: _growth(s, warm) for name, s in sorted(samples.items())}
    per_process = {k: v for k, v in per_process.items() if v}
    worst = max(per_process, key=lambda k: per_process[k]["rss_growth"], default="")
    counts = _counts(watch)
    with watch.lock:
        lat = [ms for _, ms in watch.updates]
    flat = {
        what: all(v[what][1] - v[what][0] <= slack for v in per_process.values())
        for what, slack in (("fds", 4), ("threads", 4))
    }
    # sustained: the grid keeps up (no more than 5 s of frames in flight at the end) and the
    # latency does not climb (the last minute's p50 within twice the first warm minute's)
    warm_rows = [r for r in rows if r["t_end_min"] > warm and "latency_p50_ms" in r] or rows
    keeps_up = counts["published"] - counts["folded"] <= max(2, 5 * rate_hz)
    steady = (
        len(warm_rows) < 2
        or warm_rows[-1].get("latency_p50_ms", 0) <= 2 * warm_rows[0].get("latency_p50_ms", 0) + 50
    )
    result = {
        "minutes": minutes,
        "sustained": bool(keeps_up and steady and counts["dropped"] == 0),
        "rate_hz": rate_hz,
        "link": run.link_kind,
        "warmup_min": warm,
        "processes": len(per_process),
        "rss_growth_max": per_process[worst]["rss_growth"] if worst else float("nan"),
        "rss_growth_worst": worst,
        "rss_mb_total_end": rows[-1]["rss_mb_total"] if rows else float("nan"),
        "log_mb_per_min": _log_rate(rows),
        "published": counts["published"],
        "folded": counts["folded"],
        # published frames the base's grid never folded (those in flight at the end included)
        "unfolded": max(0, counts["published"] - counts["folded"]),
        "dropped": counts["dropped"],
        "rejected": counts["rejected"],
        "restarts": counts["restarts"],
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat else float("nan"),
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat else float("nan"),
        "fds_flat": flat["fds"],
        "threads_flat": flat["threads"],
        "per_minute": rows,
        "per_process": per_process,
        "problems": problems + run.problems,
    }
    (out / "soak.json").write_text(json.dumps(result, indent=1))
    return result


def bench_main(args) -> int:
    from tqdm import tqdm

    from stereogrid.runtime import cli_common

    total = float(args.minutes) * 60.0
    bar = tqdm(total=round(total), desc="soak", unit="s", disable=getattr(args, "json", False))
    result = soak(
        Path(args.out),
        minutes=float(args.minutes),
        rate_hz=float(args.rate),
        sample_s=float(args.sample_s),
        rerun=not args.no_rerun,
        progress=lambda t: bar.update(max(0, min(round(t), bar.total) - bar.n)),
    )
    bar.close()
    if not getattr(args, "json", False):
        for row in result["per_minute"]:
            print(
                f"minute {row['t_end_min']:6.2f}  published {row['published']:4d}  folded "
                f"{row['folded']:4d}  dropped {row['dropped']:3d}  latency p50 "
                f"{row.get('latency_p50_ms', float('nan')):7.0f} ms  p99 "
                f"{row.get('latency_p99_ms', float('nan')):7.0f} ms  rss {row['rss_mb_total']:.0f} MB  "
                f"log {row['log_mb']:.0f} MB"
            )
    cli_common.print_json({k: v for k, v in result.items() if k != "per_process"} | {
        "per_process": {k: round(v["rss_growth"], 4) for k, v in result["per_process"].items()}
    })  # fmt: skip
    return 1 if result["problems"] else 0
