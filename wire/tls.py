"""Mutual TLS for a swarm: a private CA, a router certificate and one client certificate per
member (common name = the member's user name), made with the ``openssl`` command line.

Unlike password login (`wire.trust`), TLS also encrypts. The router lists on ``tls/HOST:PORT``
and admits only clients whose certificate the swarm's CA signed; the access-control rules are
those of `wire.trust.swarm_access_control`, with subjects matched by ``cert_common_names``.
Files (under ``<root>/tls``, keys mode 0600)::

    ca.pem ca.key                      the swarm's CA (keep ca.key to add members later)
    router.pem router.key router.json5 the router's certificate and Zenoh config (TLS + ACL)
    members/<user>.pem .key .json5     each member's certificate and Zenoh config

Use: ``python -m rigidswarm.wire.router --zenoh-config ROOT/tls/router.json5 --listen tls/0.0.0.0:7447``
and ``rigidswarm agent ... --zenoh-config ROOT/tls/members/agent-3.json5 --connect
tls/ROUTER:7447``. Certificates are X.509 v3 with the router's names and addresses as subject
alternative names (an IP address needs an ``IP:`` entry to verify).
"""

from __future__ import annotations

import ipaddress
import json
import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rigidswarm.wire.trust import TrustError, member_users, swarm_access_control

TLS_DIR = "tls"
ROUTER_NAMES = ("127.0.0.1", "localhost", "router")


def _openssl(*args: str, cwd: Path) -> None:
    if shutil.which("openssl") is None:
        raise TrustError("the 'openssl' command is needed for TLS certificates: install openssl")
    try:
        proc = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True,
                              check=False, timeout=120)  # a key takes < 1 s: bounded all the same
    except subprocess.TimeoutExpired:
        raise TrustError(f"openssl {args[0]} did not finish within 120 s") from None
    if proc.returncode != 0:
        raise TrustError(f"openssl {args[0]} failed: {proc.stderr.strip()[-400:]}")


def _san(names: Sequence[str]) -> str:
    out = []
    for name in names:
        try:
            ipaddress.ip_address(name)
            out.append(f"IP:{name}")
        except ValueError:
            out.append(f"DNS:{name}")
    return ",".join(out)


def _issue(d: Path, stem: str, common_name: str, names: Sequence[str], days: int,
           ca_dir: Path) -> None:
    """``d/stem.pem`` / ``d/stem.key``: an EC P-256 certificate for ``common_name`` signed by
    the CA in ``ca_dir``, for server and client use, ``names`` as subject alternative names."""
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", f"{stem}.key", "-out", f"{stem}.csr", "-subj", f"/CN={common_name}",
             cwd=d)
    ext = d / f"{stem}.ext"
    ext.write_text(f"basicConstraints=CA:FALSE\nsubjectAltName={_san(names)}\n"
                   "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    ca, ca_key = (str((ca_dir / f).resolve()) for f in ("ca.pem", "ca.key"))
    _openssl("x509", "-req", "-in", f"{stem}.csr", "-CA", ca, "-CAkey", ca_key,
             "-CAcreateserial", "-out", f"{stem}.pem", "-days", str(days), "-extfile", ext.name,
             cwd=d)
    (d / f"{stem}.csr").unlink()
    ext.unlink()
    os.chmod(d / f"{stem}.key", 0o600)


@dataclass(frozen=True)
class SwarmTLS:
    """The TLS folder of a swarm (see the module docstring)."""

    root: Path

    @property
    def ca(self) -> Path:
        return self.root / "ca.pem"

    @property
    def router_config_file(self) -> Path:
        return self.root / "router.json5"

    def member_config_file(self, user: str) -> Path:
        return self.root / "members" / f"{user}.json5"


def tls_client_config(ca: Path, cert: Path, key: Path) -> dict:
    return {"transport": {"link": {"tls": {
        "root_ca_certificate": str(ca), "connect_certificate": str(cert),
        "connect_private_key": str(key), "enable_mtls": True}}}}


def tls_router_config(ca: Path, cert: Path, key: Path, access_control: dict | None) -> dict:
    cfg: dict = {"transport": {"link": {"tls": {
        "root_ca_certificate": str(ca), "listen_certificate": str(cert),
        "listen_private_key": str(key), "enable_mtls": True}}}}
    if access_control is not None:
        cfg["access_control"] = access_control
    return cfg


def write_swarm_tls(root: str | os.PathLike[str], swarm: str, n_agents: int,
                    router_names: Sequence[str] = ROUTER_NAMES, days: int = 365,
                    seen_from: str | os.PathLike[str] | None = None) -> SwarmTLS:
    """A fresh CA and certificates for the router and every member under ``root/tls``.

    ``router_names``: the addresses and host names clients use to reach the router (each
    becomes a subject alternative name). ``seen_from``: where the processes will see ``root``
    (e.g. ``/trust`` in a container) — the paths written into the Zenoh configs.
    """
    d = Path(root) / TLS_DIR
    (d / "members").mkdir(parents=True, exist_ok=True)
    base = (Path(seen_from) if seen_from is not None else Path(root).resolve()) / TLS_DIR
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days),
             "-subj", f"/CN=rigidswarm {swarm} CA", cwd=d)
    os.chmod(d / "ca.key", 0o600)
    _issue(d, "router", "router", router_names, days, d)
    acl = swarm_access_control(swarm, n_agents, subject="cert_common_names")
    router = tls_router_config(base / "ca.pem", base / "router.pem", base / "router.key", acl)
    (d / "router.json5").write_text(json.dumps(router, indent=1) + "\n")
    for user in member_users(n_agents):
        _issue(d / "members", user, user, [user], days, d)
        cfg = tls_client_config(base / "ca.pem", base / "members" / f"{user}.pem",
                                base / "members" / f"{user}.key")
        (d / "members" / f"{user}.json5").write_text(json.dumps(cfg, indent=1) + "\n")
    return SwarmTLS(d)
