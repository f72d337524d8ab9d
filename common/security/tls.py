"""Mutual TLS for a session of a secure run (``--secure DIR``).

Every link is TLS and both ends show a certificate of the run's CA: the router (launch.py)
listens with ``DIR/router.pem``; every other process connects with its role's certificate
(``DIR/<role>.pem``, for another robot ``DIR/<robot>/<role>.pem``), which the router's
access rules (``common.security.access``) turn into what it may publish and read. A
process without a certificate of the CA cannot connect.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from common.security.certs import DEFAULT_ROBOT, role_files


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
