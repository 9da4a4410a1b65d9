"""The deployment's certificates and the zenoh settings built from them, without a network."""

from __future__ import annotations

import datetime
import json
import stat

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from stereogrid.cli import main as cli
from stereogrid.runtime import security
from stereogrid.runtime.security import SecurityError

NOW = datetime.datetime.now(datetime.UTC)


def test_init_certs_writes_a_ca_and_host_certificates_it_signed(tmp_path):
    written = security.init_certs(
        tmp_path, ["robot", "base"], dns_names=["base.lan"], ip_addresses=["127.0.0.1", "10.1.2.3"]
    )
    assert set(written) == {"robot", "base"}
    for host, certs in written.items():
        assert certs == security.load_certs(tmp_path, host)
        cert = x509.load_pem_x509_certificate(certs.cert.read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == host
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == [host, "base.lan"]
        assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == [
            "127.0.0.1",
            "10.1.2.3",
        ]
        assert stat.S_IMODE(certs.key.stat().st_mode) == 0o600
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600


def test_init_certs_refuses_to_replace_a_ca_unless_forced(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    before = (tmp_path / "ca.pem").read_bytes()
    with pytest.raises(SecurityError, match=r"ca\.pem already exists.*force"):
        security.init_certs(tmp_path, ["robot", "base"])
    assert (tmp_path / "ca.pem").read_bytes() == before
    security.init_certs(tmp_path, ["robot", "base"], force=True)
    assert (tmp_path / "ca.pem").read_bytes() != before


def test_init_certs_refuses_bad_host_names(tmp_path):
    with pytest.raises(SecurityError, match="cannot name a certificate"):
        security.init_certs(tmp_path, ["robot", "../base"])
    with pytest.raises(SecurityError, match="repeat"):
        security.init_certs(tmp_path, ["robot", "robot"])
    assert not (tmp_path / "ca.pem").exists()


def test_load_certs_names_a_missing_file_and_the_command_that_makes_it(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    (tmp_path / "base.key").unlink()
    with pytest.raises(SecurityError, match=r"base\.key does not exist.*stereogrid certs init"):
        security.load_certs(tmp_path, "base")
    with pytest.raises(SecurityError, match=r"ghost\.pem does not exist"):
        security.load_certs(tmp_path, "ghost")


def test_load_certs_refuses_an_expired_certificate(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    security.issue_host_cert(
        tmp_path, "robot", days=3, not_before=NOW - datetime.timedelta(days=10)
    )
    with pytest.raises(SecurityError, match=r"robot\.pem expired on .*--force"):
        security.load_certs(tmp_path, "robot")
    security.load_certs(tmp_path, "base")  # the other host is untouched


def test_load_certs_refuses_a_certificate_not_yet_valid(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    security.issue_host_cert(tmp_path, "robot", not_before=NOW + datetime.timedelta(days=2))
    with pytest.raises(SecurityError, match=r"robot\.pem is not valid before .*clock"):
        security.load_certs(tmp_path, "robot")


def test_load_certs_refuses_a_certificate_from_another_ca(tmp_path):
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    security.init_certs(ours, ["robot", "base"])
    security.init_certs(theirs, ["robot"])
    for suffix in (".pem", ".key"):
        (ours / f"robot{suffix}").write_bytes((theirs / f"robot{suffix}").read_bytes())
    with pytest.raises(SecurityError, match=r"robot\.pem is not signed by the CA in .*ca\.pem"):
        security.load_certs(ours, "robot")


def test_load_certs_refuses_a_key_that_is_not_the_certificates(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    (tmp_path / "robot.key").write_bytes((tmp_path / "base.key").read_bytes())
    with pytest.raises(SecurityError, match=r"robot\.key is not the key of .*robot\.pem"):
        security.load_certs(tmp_path, "robot")


def test_a_forced_new_ca_orphans_the_old_host_certificates(tmp_path):
    security.init_certs(tmp_path, ["robot", "base"])
    old = (tmp_path / "robot.pem").read_bytes()
    security.init_certs(tmp_path, ["base"], force=True)
    (tmp_path / "robot.pem").write_bytes(old)
    with pytest.raises(SecurityError, match="not signed by the CA"):
        security.load_certs(tmp_path, "robot")


def _zenoh_accepts(settings: dict[str, object]) -> None:
    conf = zenoh.Config()
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))  # zenoh refuses unknown keys and bad shapes


def test_every_settings_table_is_accepted_by_zenoh(tmp_path):
    certs = security.init_certs(tmp_path, ["robot", "base"])["base"]
    dictionary = tmp_path / "users.txt"
    dictionary.write_text("robot:secret\n")
    _zenoh_accepts(security.tls_settings(certs))
    _zenoh_accepts(security.usrpwd_settings("base", "secret", dictionary))
    _zenoh_accepts(
        security.acl_settings(
            robot="robot1",
            peer_cn="robot",
            local_services=["grid", "localize", "planner", "recorder"],
            peer_services=["camera", "calibrate", "stereo"],
            role="base",
        )
    )


def test_acl_lets_the_peer_speak_only_for_its_own_services():
    acl = security.acl_settings(
        robot="robot1",
        peer_cn="robot",
        local_services=["grid", "planner"],
        peer_services=["camera", "stereo"],
        role="base",
    )["access_control"]
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    speaks_in = rules["base_peer_speaks_in"]
    assert speaks_in["flows"] == ["ingress"] and "put" in speaks_in["messages"]
    assert speaks_in["key_exprs"] == [
        "sg/@v1/robot1/camera/*",
        "sg/@v1/robot1/camera/@rpc/*",
        "sg/@v1/robot1/camera/@alive/*",
        "sg/@v1/robot1/camera/*/@adv/**",
        "sg/@v1/robot1/stereo/*",
        "sg/@v1/robot1/stereo/@rpc/*",
        "sg/@v1/robot1/stereo/@alive/*",
        "sg/@v1/robot1/stereo/*/@adv/**",
    ]
    assert all("/grid/" not in e and "/planner/" not in e for e in speaks_in["key_exprs"])
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["base_peer"]["cert_common_names"] == ["robot"]
    assert subjects["base_local"] == {
        "id": "base_local",
        "link_protocols": ["tcp"],
        "interfaces": ["lo"],
    }


def test_acl_and_usrpwd_refuse_bad_arguments(tmp_path):
    with pytest.raises(SecurityError, match="role"):
        security.acl_settings(
            robot="robot1", peer_cn="base", local_services=["camera"], peer_services=[], role="x"
        )
    with pytest.raises(SecurityError, match=r"\['grid'\] are on both hosts"):
        security.acl_settings(
            robot="robot1",
            peer_cn="base",
            local_services=["camera", "grid"],
            peer_services=["grid"],
            role="robot",
        )
    with pytest.raises(ValueError, match="snake_case"):
        security.acl_settings(
            robot="Robot 1",
            peer_cn="base",
            local_services=["camera"],
            peer_services=[],
            role="robot",
        )
    with pytest.raises(SecurityError, match="does not exist"):
        security.usrpwd_settings("robot", "secret", tmp_path / "missing.txt")
    with pytest.raises(SecurityError, match="password"):
        security.usrpwd_settings("robot", "")


def test_certs_init_command_writes_and_refuses_to_overwrite(tmp_path, capsys):
    folder = tmp_path / "certs"
    argv = [
        "certs",
        "init",
        str(folder),
        "--robot",
        "rover",
        "--base",
        "station",
        "--ip",
        "10.0.0.2",
    ]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    for name in ("ca.pem", "ca.key", "rover.pem", "rover.key", "station.pem", "station.key"):
        assert str(folder / name) in out
    san = x509.load_pem_x509_certificate((folder / "station.pem").read_bytes()).extensions
    ips = san.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in ips.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "10.0.0.2"]
    assert cli.main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert cli.main([*argv, "--force"]) == 0
    security.load_certs(folder, "rover")
