"""Mutual TLS for a session of a secure run (``--secure DIR``).

Every link is TLS and both ends show a certificate of the run's CA: the router (launch.py)
listens with ``DIR/router.pem``; every other process connects with its role's certificate
(``DIR/<role>.pem``, for another robot ``DIR/<robot>/<role>.pem``), which the router's
access rules (``common.security.access``) turn into what it may publish and read. A
process without a certificate of the CA cannot connect.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path

from common.security.certs import DEFAULT_ROBOT, common_name, names_host, role_files, san_names

#: listen hosts that are every address of the host: no one name to check
WILDCARD_HOSTS = ("0.0.0.0", "::", "")


@dataclass(frozen=True)
class Secure:
    """The certificates of one session of a secure run: ``role`` of ``robot`` in ``dir``."""

    dir: str
    role: str
    robot: str = DEFAULT_ROBOT

    def files(self) -> tuple[Path, Path, Path]:
        """(CA, certificate, key), each checked to exist (one-line ValueError)."""
        ca = Path(self.dir) / "ca.pem"
        cert, key = role_files(self.dir, self.role, self.robot)
        robot = "" if self.robot == DEFAULT_ROBOT else f" --robot {self.robot}"
        for f in (ca, cert, key):
            if not f.is_file():
                raise ValueError(
                    f"--secure {self.dir}: no {f} (write them with 'python launch.py certs "
                    f"--out {self.dir}{robot}')"
                )
        return ca, cert, key

    def certs_cmd(self, hosts=()) -> str:
        """The command that writes this directory's certificates again (the CA kept)."""
        robot = "" if self.robot == DEFAULT_ROBOT else f" --robot {self.robot}"
        return f"python launch.py certs --out {self.dir}{robot}" + "".join(
            f" --host {h}" for h in hosts
        )

    def check(self, hosts=(), now: dt.datetime | None = None) -> None:
        """Everything a TLS handshake will check of this role's files, before a process
        starts: each there and readable, the certificate and the CA valid now, the
        certificate signed by the CA, named for the role, with the key that goes with it,
        and (the router) naming every one of ``hosts``, the hosts it is reached at. A
        one-line ValueError that says which file is wrong and how to put it right."""
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import serialization

        ca_path, cert_path, key_path = self.files()
        now = now or dt.datetime.now(dt.UTC)
        where = f"--secure {self.dir}"

        def read(path: Path) -> bytes:
            try:
                return path.read_bytes()
            except OSError as exc:
                raise ValueError(f"{where}: cannot read {path}: {exc.strerror or exc}") from None

        def load_cert(path: Path):
            try:
                cert = x509.load_pem_x509_certificate(read(path))
            except ValueError:
                raise ValueError(f"{where}: {path} is not a PEM certificate") from None
            if now > cert.not_valid_after_utc:
                renew = (
                    f"a new CA and certificates: move {self.dir}/ca.* away, then"
                    if path == ca_path
                    else "new certificates, where ca.key is:"
                )
                raise ValueError(
                    f"{where}: {path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC; "
                    f"write {renew} {self.certs_cmd()} --host HOST ... (every host the router "
                    "is reached at)"
                )
            if now < cert.not_valid_before_utc:
                raise ValueError(
                    f"{where}: {path} is not valid before "
                    f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (is this host's clock right?)"
                )
            return cert

        ca = load_cert(ca_path)
        cert = load_cert(cert_path)
        try:
            cert.verify_directly_issued_by(ca)
        except (ValueError, TypeError, InvalidSignature):
            raise ValueError(
                f"{where}: {cert_path} is not signed by the CA {ca_path} (certificates of "
                "two 'launch.py certs' CAs?): copy ca.pem and the certificates from one "
                "certificate directory"
            ) from None
        cn = [a.value for a in cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)]
        want = common_name(self.role, self.robot)
        if cn != [want]:
            raise ValueError(
                f"{where}: {cert_path} is the certificate of {', '.join(cn) or 'no one'}, not "
                f"of {want} (the access rules go by it): copy the right file there"
            )
        try:
            key = serialization.load_pem_private_key(read(key_path), None)
        except (ValueError, TypeError):
            raise ValueError(f"{where}: {key_path} is not an unencrypted PEM private key") from None
        der, spki = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
        if key.public_key().public_bytes(der, spki) != cert.public_key().public_bytes(der, spki):
            raise ValueError(
                f"{where}: {key_path} is not the key of {cert_path}: copy both from one "
                "'launch.py certs' run"
            )
        missing = [h for h in dict.fromkeys(hosts) if not names_host(cert, h)]
        if missing:
            keep = [n for n in san_names(cert) if n not in (want, "localhost", "127.0.0.1")]
            raise ValueError(
                f"{where}: the router's certificate {cert_path} does not name "
                f"{', '.join(missing)} (it names {', '.join(san_names(cert)) or 'no host'}), "
                f"where it is reached (--listen), so TLS would refuse every connection; "
                f"write it again with that host: {self.certs_cmd([*keep, *missing])}"
            )

    def apply(self, conf, listening: bool, access: dict | None = None) -> None:
        """Put TLS (and, for the router, ``access``) into the Zenoh config ``conf``."""
        ca, cert, key = self.files()
        tls = "transport/link/tls/"
        conf.insert_json5(tls + "root_ca_certificate", json.dumps(str(ca)))
        conf.insert_json5(tls + "enable_mtls", "true")
        side = "listen" if listening else "connect"
        conf.insert_json5(f"{tls}{side}_certificate", json.dumps(str(cert)))
        conf.insert_json5(f"{tls}{side}_private_key", json.dumps(str(key)))
        if access is not None:
            conf.insert_json5("access_control", json.dumps(access))


def check_secure_endpoints(endpoints) -> None:
    """Every endpoint of a secure run is TLS (one-line ValueError)."""
    for ep in endpoints:
        if not str(ep).startswith("tls/"):
            raise ValueError(
                f"--secure: endpoint {ep} is not TLS; use tls/HOST:PORT (e.g. tls/0.0.0.0:7447)"
            )


def endpoint_host(ep: str) -> str:
    """The host of an endpoint (``tls/10.0.0.1:7447``, ``tls/[::1]:7447?iface=lo``)."""
    addr = str(ep).partition("/")[2].split("?", 1)[0].split("#", 1)[0]
    host = addr.rpartition(":")[0] if ":" in addr else addr
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def router_hosts(listen, connect_to: str | None = None) -> list[str]:
    """The hosts a router's certificate must name: every ``listen`` endpoint's (but a
    wildcard: 0.0.0.0, [::]) and the host its own processes connect to (``connect_to``)."""
    eps = list(listen) + ([connect_to] if connect_to else [])
    hosts = [endpoint_host(ep) for ep in eps]
    return list(dict.fromkeys(h for h in hosts if h not in WILDCARD_HOSTS))
