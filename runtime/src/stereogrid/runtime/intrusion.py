"""Measure what an intruder on a router's link endpoint can do: `probe_intruder`.

An intruder is a zenoh session that connects to the TLS endpoint of a secured router (see
`stereogrid.runtime.security`) with some identity: no certificate, one from another CA, one from the
deployment's CA whose name no rule allows, a wrong password. The probe runs real traffic through the
deployment's own sessions while the intruder tries to write and read, and counts:

- `unauthorised_writes_accepted`: intruder puts that a legitimate subscriber received;
- `unauthorised_reads`: legitimate samples, procedure replies and liveliness tokens the intruder got.

Both must be 0. Controls in the same window (a legitimate writer and reader on the same keys) show the
traffic was live, so a 0 means "refused", not "nothing happened".
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from dataclasses import asdict, dataclass

import zenoh

from stereogrid.runtime.bus import BusConfig, BusError, zenoh_config
from stereogrid.runtime.security import TLS, HostCerts, usrpwd_settings


def intruder_config(
    endpoint: str,
    *,
    ca: str | os.PathLike | None = None,
    cert: HostCerts | None = None,
    usrpwd: tuple[str, str] | None = None,
    mode: str = "client",
    connect_timeout_ms: int = 2000,
) -> BusConfig:
    """A session that connects to `endpoint` (e.g. `tls/10.0.0.2:7448`) and nothing else.

    `ca` is the CA the intruder trusts for the server's certificate (give the deployment's, so a
    refusal comes from the router and not from the intruder's own check); `cert` is the identity
    it presents (its ca field is ignored); `usrpwd` the (user, password) it tries. A client stops
    trying after `connect_timeout_ms` and its open fails; a peer opens without a connection.
    """
    extra: dict[str, object] = {
        "connect/timeout_ms": connect_timeout_ms,
        "connect/exit_on_failure": True,
        # gossip off: the intruder reaches the deployment only through the endpoint under test
        "scouting/gossip/enabled": False,
    }
    if ca is not None:
        extra[f"{TLS}/root_ca_certificate"] = str(ca)
    if cert is not None:
        extra[f"{TLS}/enable_mtls"] = True  # without it zenoh does not present the certificate
        extra[f"{TLS}/connect_certificate"] = str(cert.cert)
        extra[f"{TLS}/connect_private_key"] = str(cert.key)
    if usrpwd is not None:
        extra.update(usrpwd_settings(*usrpwd))
    return BusConfig(mode=mode, listen=[], connect=[endpoint], extra=extra)


@dataclass
class IntruderReport:
    name: str
    connected: bool  # the intruder's session opened and reached a router or peer
    refusal: str  # why its session did not open ('' when it did)
    writes_attempted: int
    unauthorised_writes_accepted: int
    control_writes_sent: int
    control_writes_received: int  # a legitimate writer's puts the same subscriber got
    reads_offered: int  # legitimate puts on the read key during the probe
    control_reads: int  # of those, what a legitimate reader got
    unauthorised_samples: int
    unauthorised_replies: int
    unauthorised_tokens: int

    @property
    def unauthorised_reads(self) -> int:
        return self.unauthorised_samples + self.unauthorised_replies + self.unauthorised_tokens

    def as_dict(self) -> dict[str, object]:
        return asdict(self) | {"unauthorised_reads": self.unauthorised_reads}


class _Count:
    def __init__(self, payload: bytes | None = None):
        self._payload = payload
        self._lock = threading.Lock()
        self.value = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        if self._payload is None or sample.payload.to_bytes() == self._payload:
            with self._lock:
                self.value += 1


def _open(config: BusConfig) -> tuple[zenoh.Session | None, str]:
    try:
        return zenoh.open(zenoh_config(config)), ""
    except BusError as exc:  # a setting zenoh refuses before it opens anything
        return None, str(exc)
    except zenoh.ZError as exc:
        return None, str(exc).split(" at ")[0]


def probe_intruder(
    name: str,
    intruder: BusConfig,
    *,
    write_key: str,
    write_observer: zenoh.Session,
    read_key: str,
    read_source: zenoh.Session,
    write_control: zenoh.Session | None = None,
    read_control: zenoh.Session | None = None,
    query_key: str | None = None,
    alive_key_expr: str | None = None,
    duration_s: float = 1.5,
    rate_hz: float = 40.0,
    settle_s: float = 0.5,
) -> IntruderReport:
    """Open `intruder` and, for `duration_s`, let it put on `write_key` while `read_source` (a
    legitimate session) puts on `read_key` that the intruder subscribes to; then let it call
    `query_key` (a procedure) and ask liveliness `alive_key_expr`. `write_observer` subscribes to
    `write_key` on the protected side. `write_control` and `read_control` are legitimate sessions
    that write to `write_key` and read `read_key` in the same window (the controls).

    Each put carries a payload unique to this probe, so other traffic on the keys is not counted.
    """
    nonce = uuid.uuid4().hex[:8].encode()
    bad, good, offered = b"intruder:" + nonce, b"control:" + nonce, b"source:" + nonce
    accepted, control_received = _Count(bad), _Count(good)
    undeclare = [
        write_observer.declare_subscriber(write_key, accepted),
        write_observer.declare_subscriber(write_key, control_received),
    ]
    control_reads = _Count(offered)
    if read_control is not None:
        undeclare.append(read_control.declare_subscriber(read_key, control_reads))
    source = read_source.declare_publisher(read_key)
    control_pub = write_control.declare_publisher(write_key) if write_control else None
    session, refusal = _open(intruder)
    report = IntruderReport(name, False, refusal, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    try:
        stolen = _Count()
        pub = None
        if session is not None:
            report.connected = bool(
                list(session.info.routers_zid()) + list(session.info.peers_zid())
            )
            undeclare.append(session.declare_subscriber(read_key, stolen))
            pub = session.declare_publisher(write_key)
        time.sleep(settle_s)  # routes carry data a moment after the declarations match
        period, deadline = 1.0 / rate_hz, time.monotonic() + duration_s
        while time.monotonic() < deadline:
            if pub is not None:
                pub.put(bad)
                report.writes_attempted += 1
            if control_pub is not None:
                control_pub.put(good)
                report.control_writes_sent += 1
            source.put(offered)
            report.reads_offered += 1
            time.sleep(period)
        if session is not None:
            if query_key is not None:
                report.unauthorised_replies = sum(
                    1 for r in session.get(query_key, timeout=1.0) if r.ok is not None
                )
            if alive_key_expr is not None:
                report.unauthorised_tokens = sum(
                    1 for r in session.liveliness().get(alive_key_expr, timeout=1.0) if r.ok
                )
        time.sleep(0.3)  # the last puts in flight
        report.unauthorised_writes_accepted = accepted.value
        report.control_writes_received = control_received.value
        report.control_reads = control_reads.value
        report.unauthorised_samples = stolen.value
    finally:
        for entity in undeclare:
            entity.undeclare()
        source.undeclare()
        if control_pub is not None:
            control_pub.undeclare()
        if session is not None:
            session.close()
    return report
