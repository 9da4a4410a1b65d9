"""A deployment's certificates and the zenoh settings that secure its routers.

Each host (`robot`, `base`) runs its own zenoh router; the host's services reach it over plain tcp
on loopback, and the robot's router reaches the base's over mutual TLS. This module makes the CA and
the host certificates (`init_certs`), checks them before a router starts (`load_certs`), and turns
them into zenoh settings: mutual TLS (`tls_settings`), access control by certificate common name
(`acl_settings`) and, optionally, user/password authentication (`usrpwd_settings`).

Every settings function returns `{"zenoh/config/path": json value}`, ready for `BusConfig(extra=...)`.
Pure functions: no zenoh session is opened here.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from stereogrid.runtime import keys

CA_CERT = "ca.pem"
CA_KEY = "ca.key"
INIT_HINT = "stereogrid certs init DIR --robot ROBOT_HOST --base BASE_HOST"
# A host name is its certificate's common name, a DNS name in it and a file name.
_HOST = re.compile(r"^[a-z0-9](?:[a-z0-9-]*[a-z0-9])?$")


class SecurityError(ValueError):
    """Certificates that are missing, expired, not yet valid or not signed by the CA; or settings
    that cannot be built from the arguments. The message says which file and what to do."""


@dataclass(frozen=True)
class HostCerts:
    """One host's TLS material: the deployment's CA, the host's certificate and its private key."""

    ca: Path
    cert: Path
    key: Path


# ---------------------------------------------------------------- certificates


def _check_host(host: str) -> str:
    if not isinstance(host, str) or not _HOST.match(host):
        raise SecurityError(
            f"host name {host!r} cannot name a certificate: use lower-case letters, digits and "
            "'-' (it becomes the certificate's common name and its file name)"
        )
    return host


def _write(path: Path, data: bytes, *, private: bool) -> None:
    # A private key is created 0600 from the start, never readable by others even for a moment.
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if private:
        os.chmod(path, 0o600)  # O_CREAT's mode does not apply to a file that already existed


def _private_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    # PKCS#8: one of the key encodings zenoh's TLS link reads (it also reads PKCS#1 and SEC1).
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _validity(days: int, not_before: datetime.datetime | None):
    if days < 1:
        raise SecurityError(f"days must be at least 1, not {days}")
    start = not_before or datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=5)
    return start, start + datetime.timedelta(days=days)


def _make_ca(directory: Path, days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "stereogrid deployment CA")])
    start, end = _validity(days, None)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        # path length 0: the CA signs host certificates only, never another CA
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    _write(directory / CA_CERT, cert.public_bytes(serialization.Encoding.PEM), private=False)
    _write(directory / CA_KEY, _private_pem(key), private=True)
    return cert, key


def _load_ca(directory: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = _read_cert(directory / CA_CERT)
    path = directory / CA_KEY
    if not path.exists():
        raise SecurityError(
            f"{path} does not exist: the CA's key is needed to sign a host; {_fix()}"
        )
    try:
        key = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except ValueError as exc:
        raise SecurityError(f"{path} is not a PEM private key ({exc}); {_fix()}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey) or key.public_key() != cert.public_key():
        raise SecurityError(f"{path} is not the key of {directory / CA_CERT}; {_fix()}")
    return cert, key


def issue_host_cert(
    directory: str | os.PathLike,
    host: str,
    *,
    days: int = 365,
    dns_names: Sequence[str] = ("localhost",),
    ip_addresses: Sequence[str] = ("127.0.0.1",),
    not_before: datetime.datetime | None = None,
) -> HostCerts:
    """Sign a key and certificate for `host` with the CA in `directory` (DIR/{host}.pem and .key).

    The common name is the host name, which is what the routers' access control matches. The
    subject alternative names are the host name, `dns_names` and `ip_addresses`: a router that
    connects to `tls/ADDRESS:PORT` checks that ADDRESS is one of them. `not_before` (UTC, default
    now) lets a test make a certificate that is already expired or not yet valid.
    """
    directory = Path(directory)
    _check_host(host)
    ca_cert, ca_key = _load_ca(directory)
    try:
        ips = [ipaddress.ip_address(a) for a in ip_addresses]
    except ValueError as exc:
        raise SecurityError(f"--ip: {exc}") from None
    names = list(dict.fromkeys([host, *dns_names]))
    for name in names:
        if not name or not re.match(r"^[A-Za-z0-9.-]+$", name):
            raise SecurityError(f"DNS name {name!r} is not a host name (letters, digits, '.', '-')")
    key = ec.generate_private_key(ec.SECP256R1())
    start, end = _validity(days, not_before)
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        # A router is a TLS server when it listens and a TLS client when it connects.
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName(n) for n in names] + [x509.IPAddress(ip) for ip in ips]
            ),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    certs = HostCerts(directory / CA_CERT, directory / f"{host}.pem", directory / f"{host}.key")
    _write(certs.key, _private_pem(key), private=True)
    _write(certs.cert, cert.public_bytes(serialization.Encoding.PEM), private=False)
    return certs


def init_certs(
    directory: str | os.PathLike,
    hosts: Iterable[str],
    *,
    days: int = 365,
    dns_names: Sequence[str] = ("localhost",),
    ip_addresses: Sequence[str] = ("127.0.0.1",),
    force: bool = False,
) -> dict[str, HostCerts]:
    """Make a CA (DIR/ca.pem, DIR/ca.key) and, for each host, a key and a certificate it signed.

    Keys are EC P-256 (accepted by zenoh's rustls), stored PKCS#8 and chmod 600. An existing CA is
    kept unless `force`: a new CA would orphan every certificate already handed to a host.
    """
    directory = Path(directory)
    hosts = list(hosts)
    if not hosts:
        raise SecurityError("no hosts given: name at least the robot and the base")
    for host in hosts:
        _check_host(host)
    if len(set(hosts)) != len(hosts):
        raise SecurityError(f"host names repeat: {hosts}")
    existing = [p for p in (directory / CA_CERT, directory / CA_KEY) if p.exists()]
    if existing and not force:
        raise SecurityError(
            f"{existing[0]} already exists: a new CA would invalidate the host certificates it "
            "signed; pass force=True (--force) to replace it, or use another directory"
        )
    directory.mkdir(parents=True, exist_ok=True)
    _make_ca(directory, days)
    return {
        host: issue_host_cert(
            directory, host, days=days, dns_names=dns_names, ip_addresses=ip_addresses
        )
        for host in hosts
    }


def _fix() -> str:
    return f"make the deployment's certificates with `{INIT_HINT}`"


def _read_cert(path: Path) -> x509.Certificate:
    if not path.exists():
        raise SecurityError(f"{path} does not exist; {_fix()}")
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except ValueError as exc:
        raise SecurityError(f"{path} is not a PEM certificate ({exc}); {_fix()}") from None


def _check_validity(path: Path, cert: x509.Certificate, now: datetime.datetime) -> None:
    if now < cert.not_valid_before_utc:
        raise SecurityError(
            f"{path} is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (now "
            f"{now:%Y-%m-%d %H:%M}): check this host's clock, or {_fix().replace('make', 'remake')}"
        )
    if now > cert.not_valid_after_utc:
        raise SecurityError(
            f"{path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC; renew it: "
            f"{_fix().replace('make', 'remake')} --force (and hand each host its new files)"
        )


def load_certs(
    directory: str | os.PathLike, host: str, *, now: datetime.datetime | None = None
) -> HostCerts:
    """A host's certificate files, checked: present, within their validity, the host's certificate
    signed by the CA and its key the certificate's key. SecurityError names what is wrong."""
    directory = Path(directory)
    _check_host(host)
    now = now or datetime.datetime.now(datetime.UTC)
    certs = HostCerts(directory / CA_CERT, directory / f"{host}.pem", directory / f"{host}.key")
    ca = _read_cert(certs.ca)
    cert = _read_cert(certs.cert)
    if not certs.key.exists():
        raise SecurityError(f"{certs.key} does not exist; {_fix()}")
    _check_validity(certs.ca, ca, now)
    _check_validity(certs.cert, cert, now)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise SecurityError(
            f"{certs.cert} is not signed by the CA in {certs.ca}: the two come from different "
            f"`certs init` runs; copy both from the same run, or {_fix().replace('make', 'remake')}"
        ) from None
    common_names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if [a.value for a in common_names] != [host]:
        raise SecurityError(
            f"{certs.cert} names {[a.value for a in common_names]}, not host {host!r}; {_fix()}"
        )
    try:
        key = serialization.load_pem_private_key(certs.key.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise SecurityError(f"{certs.key} is not an unencrypted PEM private key ({exc})") from None
    if key.public_key() != cert.public_key():
        raise SecurityError(f"{certs.key} is not the key of {certs.cert}; {_fix()}")
    return certs


# ---------------------------------------------------------------- zenoh settings

TLS = "transport/link/tls"


def tls_settings(certs: HostCerts, *, verify_name_on_connect: bool = True) -> dict[str, object]:
    """Mutual TLS for a router: it presents its host certificate when it listens and when it
    connects, and accepts only peers whose certificate the deployment's CA signed.

    With verify_name_on_connect (the default) a router that connects to `tls/ADDRESS:PORT` also
    checks that ADDRESS (an IP or a DNS name) is among the server certificate's subject
    alternative names: give `certs init` the base's address with --ip or --dns. Turn it off only
    where the address cannot be known in advance; the CA check still applies.
    """
    return {
        f"{TLS}/root_ca_certificate": str(certs.ca),
        f"{TLS}/listen_certificate": str(certs.cert),
        f"{TLS}/listen_private_key": str(certs.key),
        f"{TLS}/connect_certificate": str(certs.cert),
        f"{TLS}/connect_private_key": str(certs.key),
        f"{TLS}/enable_mtls": True,
        f"{TLS}/verify_name_on_connect": bool(verify_name_on_connect),
    }


def usrpwd_settings(
    user: str, password: str, dictionary_file: str | os.PathLike | None = None
) -> dict[str, object]:
    """User/password authentication (`transport/auth/usrpwd`).

    `user` and `password` are what this session presents when it connects. `dictionary_file`
    (lines `user:password`) is what a listening router accepts. zenoh then asks for credentials on
    every link of that router, its local tcp ones too: each local service needs its own line in
    the dictionary and these settings in its config.
    """
    if not user or not password or ":" in user:
        raise SecurityError("usrpwd needs a user (without ':') and a non-empty password")
    settings: dict[str, object] = {
        "transport/auth/usrpwd/user": user,
        "transport/auth/usrpwd/password": password,
    }
    if dictionary_file is not None:
        path = Path(dictionary_file)
        if not path.exists():
            raise SecurityError(f"usrpwd dictionary {path} does not exist (lines user:password)")
        settings["transport/auth/usrpwd/dictionary_file"] = str(path)
    return settings


ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
# What a side says for its own services: data, answers, and the declarations behind them. Each is
# needed across the link (measured: without any one of them a test in tests/security fails), but
# delete, which no service sends yet; it is a service's own key, like put.
_SPEAKS = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
# What a side asks of the other: interest in data, questions, interest in who is alive.
# Not the liveliness questions (declare_liveliness_subscriber, liveliness_query): each router
# keeps every token it is told of and answers them itself (measured: status and liveliness
# subscribers work across the link without them).
_ASKS_DATA = ["declare_subscriber", "query"]
# the backlogs of publishers (their heartbeats are subscribed to, their caches queried), and the
# tokens of subscribers that recover from them
_BACKLOGS = f"{keys.PREFIX}/*/*/*/@adv/**"  # a late joiner asks `{topic}/@adv/**`
_RECOVERING = f"{keys.PREFIX}/*/*/*/@adv/sub/**"


def service_key_exprs(robot: str, services: Iterable[str]) -> list[str]:
    """Every key the given services of `robot` own: topics, procedures and liveliness tokens.

    Spelled out one by one: '@rpc' and '@alive' are verbatim chunks, which no '*' or '**' matches;
    so is '@adv', under which a topic's publisher with a backlog (zenoh's advanced publisher)
    keeps its liveliness token, its heartbeat and the queryable of its cache.
    """
    exprs = []
    for service in services:
        topic = keys.topic(robot, service, "x").rsplit("/", 1)[0]  # validates both chunks
        exprs += [f"{topic}/*", f"{topic}/@rpc/*", f"{topic}/@alive/*", f"{topic}/*/@adv/**"]
    return exprs


def _procedures(exprs: list[str]) -> list[str]:
    return [e for e in exprs if "/@rpc/" in e]


def _everything() -> list[str]:
    # Every key a local service may use. zenoh's ACL allows a message when an allowed key
    # expression *includes* its key, and '**' includes no '@' chunk: hence the verbatim forms.
    return [
        "**",
        f"{keys.PREFIX}/**",
        f"{keys.PREFIX}/*/*/@rpc/*",
        f"{keys.PREFIX}/*/*/@alive/*",
        f"{keys.PREFIX}/*/*/*/@adv/**",
    ]


def acl_settings(
    *,
    robot: str,
    peer_cn: str,
    local_services: Sequence[str],
    peer_services: Sequence[str],
    role: Literal["robot", "base"],
    local_keys: Sequence[str] = (),
    peer_keys: Sequence[str] = (),
) -> dict[str, object]:
    """zenoh access control for THIS host's router (`{"access_control": table}`).

    `local_keys` and `peer_keys` are single keys each side speaks on besides its services' (each
    host runner's own status and liveliness token).

    - Default deny: a face that matches no subject (another certificate, no certificate, any
      non-tcp link) may send and receive nothing.
    - `local`: this host's own services, connected over tcp on the loopback interface (both
      conditions must hold), may do anything.
    - `peer`: the other host's router, known by its certificate's common name `peer_cn`, may
      speak (put, delete, reply, declare queryables and liveliness tokens) only for
      `peer_services`' keys, and ask (subscribe, query) about the whole key space, including
      `local_services`' procedures. This router speaks over the link only for
      `local_services`. Subscriptions and queries may name wildcards (`stereogrid status` asks
      `sg/@v1/*/*/status`); what comes back is checked key by key, so a wide question gets only
      the answers the other side may give.

    `role` says which side this router is ("robot" or "base"); the rules are the same shape on both,
    with the services swapped, and the ids carry the role for zenoh's logs.
    """
    if role not in ("robot", "base"):
        raise SecurityError(f"role {role!r}: expected 'robot' or 'base'")
    _check_host(peer_cn)
    local_services, peer_services = list(local_services), list(peer_services)
    overlap = set(local_services) & set(peer_services)
    if overlap:
        raise SecurityError(
            f"services {sorted(overlap)} are on both hosts: each service runs on one host"
        )
    if not local_services and not peer_services:
        raise SecurityError("no services on either host")
    mine = service_key_exprs(robot, local_services) + list(local_keys)
    theirs = service_key_exprs(robot, peer_services) + list(peer_keys)
    prefix = keys.PREFIX
    rules: list[dict[str, object]] = [
        {
            "id": f"{role}_local_all",
            "messages": ALL_MESSAGES,
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": _everything(),
        }
    ]

    def rule(name: str, flow: str, messages: list[str], exprs: list[str]) -> None:
        if exprs:  # zenoh refuses a rule with no key expression
            rules.append(
                {
                    "id": f"{role}_{name}",
                    "messages": messages,
                    "flows": [flow],
                    "permission": "allow",
                    "key_exprs": exprs,
                }
            )

    rule("peer_speaks_in", "ingress", _SPEAKS, theirs)
    rule("we_speak_out", "egress", _SPEAKS, mine)
    # Questions travel both ways: each side's subscribers and queries reach the other's router,
    # and a procedure is asked on its own '@rpc' key.
    rule("peer_asks_in", "ingress", _ASKS_DATA, [f"{prefix}/**", *_procedures(mine), _BACKLOGS])
    rule("we_ask_out", "egress", _ASKS_DATA, [f"{prefix}/**", *_procedures(theirs), _BACKLOGS])
    # a subscriber that recovers from a backlog announces itself under the publisher's topic
    rule("recovering_subscribers", "ingress", ["liveliness_token"], [_RECOVERING])
    rule("we_recover", "egress", ["liveliness_token"], [_RECOVERING])
    peer_rules = [r["id"] for r in rules[1:]]
    return {
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": [
                {"id": f"{role}_local", "link_protocols": ["tcp"], "interfaces": ["lo"]},
                {"id": f"{role}_peer", "cert_common_names": [peer_cn], "link_protocols": ["tls"]},
            ],
            "policies": [
                {
                    "id": f"{role}_local",
                    "rules": [f"{role}_local_all"],
                    "subjects": [f"{role}_local"],
                },
                {"id": f"{role}_peer", "rules": peer_rules, "subjects": [f"{role}_peer"]},
            ],
        }
    }
