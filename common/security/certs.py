"""The run's certificates: one CA, and per role a certificate and key that name the role.

    python launch.py certs --out DIR [--robot rov0 ...] [--host NAME_OR_IP ...]

writes ``DIR/ca.pem`` (and its key, ``DIR/ca.key``, kept to sign more later: keep it off
the robot), and for every role of every robot ``DIR/<role>.pem`` and ``DIR/<role>.key``
(the robot ``rov0``; another robot's in ``DIR/<robot>/``). A certificate's common name is
``<role>.<robot>.dmpc``: the router's access rules (``common.security.access``) match it,
so a certificate gives exactly its role's keys of its robot. The router's certificate
names the hosts the others reach it at (``--host``; localhost and 127.0.0.1 always), as
TLS checks them. ECDSA P-256 keys, valid for ``--days`` (365).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.bus.keys import check_robot

#: roles that hold a certificate beside the run's processes: the router (launch.py's
#: session, or a fleet's ``launch.py router``), launch.py on a fleet's router, a joining
#: host's supervisor (``launch.py join``) and an operator's tools (``launch.py goto``)
EXTRA_ROLES = ("router", "launch", "supervisor", "operator")
DEFAULT_ROBOT = "rov0"
SUFFIX = "dmpc"


def cert_roles() -> tuple[str, ...]:
    """Every role that gets a certificate."""
    from common.bus.keys import ROLES

    return tuple(ROLES) + EXTRA_ROLES


def common_name(role: str, robot: str = DEFAULT_ROBOT) -> str:
    """The certificate's common name of ``role`` of ``robot`` (what the access rules match)."""
    return f"{role}.{robot}.{SUFFIX}"


def robot_dir(out: Path, robot: str) -> Path:
    """Where a robot's role certificates are: ``DIR`` for rov0, ``DIR/<robot>`` otherwise."""
    return out if robot == DEFAULT_ROBOT else out / robot


def role_files(out: str | Path, role: str, robot: str = DEFAULT_ROBOT) -> tuple[Path, Path]:
    """(certificate, key) of a role."""
    d = robot_dir(Path(out), robot)
    return d / f"{role}.pem", d / f"{role}.key"


def _key_pem(key) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write(path: Path, data: bytes, private: bool) -> None:
    """Atomically, a private key readable by its owner only."""
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_name(f".{path.name}.{os.getpid()}.part")
    fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(part, path)


def _names(hosts) -> list:
    out: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def san_names(cert) -> list[str]:
    """The host names and IP addresses a certificate names (its subject alternative names)."""
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return []
    return [*sans.get_values_for_type(x509.DNSName)] + [
        str(a) for a in sans.get_values_for_type(x509.IPAddress)
    ]


def names_host(cert, host: str) -> bool:
    """Whether TLS takes ``cert`` as the certificate of ``host`` (a name or an IP address):
    an IP address must be among its IP names, a host name among its DNS names (case aside;
    ``*.example.org`` names one label in its place), as a client checks it."""
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        ip = None
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    if ip is not None:
        return ip in sans.get_values_for_type(x509.IPAddress)
    host = host.lower().rstrip(".")
    for name in sans.get_values_for_type(x509.DNSName):
        name = name.lower().rstrip(".")
        if name == host:
            return True
        if name.startswith("*.") and "." in host and host.split(".", 1)[1] == name[2:]:
            return True
    return False


def check_host(host: str) -> str:
    """A host name or IP address for the router's certificate (one-line ValueError)."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    labels = host.split(".")
    ok = 0 < len(host) <= 253 and all(
        0 < len(x) <= 63 and x.replace("-", "").isalnum() and not x.startswith("-") for x in labels
    )
    if not ok:
        raise ValueError(f"invalid --host {host!r}: expected a host name or an IP address")
    return host


def load_ca(out: Path):
    """The CA (certificate, key) in ``out``, or None if there is none yet."""
    cert, key = out / "ca.pem", out / "ca.key"
    if not (cert.is_file() and key.is_file()):
        return None
    try:
        return (
            x509.load_pem_x509_certificate(cert.read_bytes()),
            serialization.load_pem_private_key(key.read_bytes(), None),
        )
    except (ValueError, TypeError) as exc:
        raise ValueError(f"cannot read the CA in {out}: {exc}") from None


def write_certs(out: str | Path, robots=(DEFAULT_ROBOT,), hosts=(), days: int = 365) -> list[Path]:
    """The CA (reused if ``out`` has one, so that robots can be added later) and every
    role's certificate and key of each robot; returns the files written."""
    out = Path(out)
    robots = [check_robot(r) for r in robots]
    hosts = [check_host(h) for h in hosts]
    now = dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)
    written = []
    ca = load_ca(out)
    if ca is None:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{SUFFIX} run CA")])
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )  # fmt: skip
            .sign(ca_key, hashes.SHA256())
        )
        _write(out / "ca.key", _key_pem(ca_key), private=True)
        _write(out / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [out / "ca.pem", out / "ca.key"]
    else:
        ca_cert, ca_key = ca
    for robot in robots:
        for role in cert_roles():
            key = ec.generate_private_key(ec.SECP256R1())
            cn = common_name(role, robot)
            sans = [x509.DNSName(cn)] + (_names(hosts) if role == "router" else [])
            cert = (
                x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
                .issuer_name(ca_cert.subject)
                .public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(start)
                .not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(
                    x509.ExtendedKeyUsage(
                        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                    ),
                    critical=False,
                )
                .sign(ca_key, hashes.SHA256())
            )
            pem, keyfile = role_files(out, role, robot)
            _write(keyfile, _key_pem(key), private=True)
            _write(pem, cert.public_bytes(serialization.Encoding.PEM), private=False)
            written += [pem, keyfile]
    return written


def certs_parser():
    from common.process.cli import Parser, int_in

    ap = Parser(
        prog="launch.py certs",
        description="Write the run's CA and a certificate and key for every role, for "
        "'launch.py --secure DIR' (mutual TLS and access rules). Reuses DIR's CA if it has "
        "one, so that robots or hosts can be added later.",
    )
    ap.add_argument("--out", required=True, metavar="DIR", help="where to write them")
    ap.add_argument(
        "--robot",
        action="append",
        default=[],
        metavar="NAME",
        help=f"a robot to write the roles of (repeatable; default {DEFAULT_ROBOT}); another "
        "robot's files go to DIR/<robot>/",
    )
    ap.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_IP",
        help="a name or address the router is reached at, put in its certificate "
        "(repeatable; localhost and 127.0.0.1 always)",
    )
    ap.add_argument("--days", type=int_in(1, 3650), default=365, help="validity (default 365)")
    return ap


def certs(args) -> int:
    robots = args.robot or [DEFAULT_ROBOT]
    try:
        files = write_certs(args.out, robots, args.host, args.days)
    except OSError as exc:
        raise ValueError(f"cannot write to {args.out}: {exc.strerror or exc}") from None
    keys = sum(f.suffix == ".key" for f in files)
    print(
        f"launch.py certs: {len(files)} files in {args.out} ({keys} keys, private to their "
        f"owner): the CA and {len(cert_roles())} roles of {', '.join(robots)}; the router's "
        f"certificate names localhost, 127.0.0.1{''.join(', ' + h for h in args.host)}"
    )
    return 0
