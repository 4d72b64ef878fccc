"""A small network of Linux network namespaces: real hosts, real links, real faults.

Layout (one switch, a star of links)::

    <prefix>-sw   namespace holding the bridge ``br0`` (the switch)
    <prefix>-h<k> host k: interface ``eth0`` with address <subnet>.<k+1>, the other end ``v<k>``
                  of its veth pair plugged into ``br0``

With sites (``site_of``: a site per host, None for the backbone), ``<prefix>-sw`` is the
backbone and every site gets a gateway namespace::

    <prefix>-r<s> site s: the bridge ``br0`` of its LAN (address <LAN s>.1, where LAN s is the
                  subnet shifted by s + 1 blocks: 10.77.1.0/24 for site 0 of 10.77.0.0/24) with
                  its hosts' ``v<k>`` plugged in, and the uplink ``up0`` to the backbone (the
                  other end ``u<s>`` in the backbone's ``br0``)

Backbone hosts (None) get the subnet's addresses in host order, the site gateways the next
ones. Nothing forwards IP between a LAN and the backbone: whatever crosses runs through a
process in the gateway namespace (a Zenoh router, `orchestrator.sites`).

Addresses exist only inside these namespaces (nothing is added to the caller's namespace), so
traffic between hosts never leaves the machine. Faults act on a host's link:

- loss: nftables in the host's namespace, ``numgen random mod 100 < P drop`` on ``eth0`` in both
  directions (``tc netem`` is not in every kernel; this is);
- cut: nftables plain ``drop`` on ``eth0`` — a silent cut: TCP connections stay open and only the
  Zenoh lease notices;
- down: ``ip link set v<k> down`` on the switch side — the host loses carrier.

A site's uplink is a `Host` too (``Site.uplink``: interface ``up0``, port ``u<s>`` on the
backbone), so the same three faults cut a whole site off.

:class:`NetnsLab` is a context manager that deletes every namespace it made, also when building
the network or the body of the ``with`` fails. Requires root, ``ip`` (iproute2) and ``nft``.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

NETNS_DIR = Path("/run/netns")
FAULT_TABLE = "rsfault"
COMMAND_TIMEOUT_S = 60.0  # an ip/nft command answers in ms; bounded all the same


class NetnsError(RuntimeError):
    """A namespace, link or nftables command failed (message includes the command's stderr)."""


def netns_unavailable_reason() -> str | None:
    """Why network namespaces cannot be used here (None when they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (run as root or in CI as root)"
    for tool, package in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            return f"'{tool}' not found: install {package} (apt-get install {package})"
    probe = f"rsprobe-{os.getpid()}"
    try:
        _run(["ip", "netns", "add", probe])
        _run(["ip", "netns", "exec", probe, "nft", "list", "ruleset"])
    except NetnsError as exc:
        return f"cannot create a network namespace with nftables here: {exc}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True, check=False)
    return None


def _run(argv: Sequence[str], stdin: str | None = None, timeout: float = COMMAND_TIMEOUT_S) -> str:
    try:
        proc = subprocess.run(list(argv), input=stdin, capture_output=True, text=True, check=False,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        raise NetnsError(f"{' '.join(argv)}: no answer within {timeout:g} s") from None
    if proc.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: {proc.stderr.strip() or f'exit {proc.returncode}'}")
    return proc.stdout


def loss_ruleset(percent: float, interface: str = "eth0") -> str:
    """nftables script: drop each packet in and out of ``interface`` with probability percent/100.

    ``percent`` is rounded to an integer (nft's ``numgen random mod 100``); 100 is a plain drop
    (a cut); 0 removes the rules.
    """
    p = round(float(percent))
    if not 0 <= p <= 100:
        raise NetnsError(f"loss {percent}%: give a percentage between 0 and 100")
    # 'add' then 'delete' makes the script work whether or not the table exists (one transaction)
    head = f"add table inet {FAULT_TABLE}\ndelete table inet {FAULT_TABLE}\n"
    if p == 0:
        return head
    match = "drop" if p == 100 else f"numgen random mod 100 < {p} drop"
    return head + (
        f"table inet {FAULT_TABLE} {{\n"
        f"  chain in {{ type filter hook input priority 0; policy accept;\n"
        f'    iifname "{interface}" {match}\n  }}\n'
        f"  chain out {{ type filter hook output priority 0; policy accept;\n"
        f'    oifname "{interface}" {match}\n  }}\n'
        f"}}\n"
    )


@dataclass(frozen=True)
class Host:
    """One namespace on a switch: ``netns`` name, ``address`` of its ``interface``, the
    ``port`` (other end of its veth pair) in the bridge of namespace ``switch``."""

    index: int
    netns: str
    address: str
    port: str
    switch: str = ""
    interface: str = "eth0"
    site: int | None = None

    def endpoint(self, port: int, proto: str = "tcp") -> str:
        """A Zenoh endpoint on this host, e.g. ``tcp/10.77.0.1:7447``."""
        return f"{proto}/{self.address}:{port}"


@dataclass(frozen=True)
class Site:
    """A site's gateway namespace ``netns``: its LAN bridge at ``lan_address`` and its
    ``uplink`` to the backbone (a `Host` for the fault methods)."""

    index: int
    netns: str
    lan_address: str
    uplink: Host

    def endpoint(self, port: int, proto: str = "tcp") -> str:
        """A Zenoh endpoint on the site's LAN, e.g. ``tcp/10.77.1.1:7447``."""
        return f"{proto}/{self.lan_address}:{port}"


def _addresses(net: ipaddress.IPv4Network | ipaddress.IPv6Network, count: int,
               where: str) -> list[str]:
    """The first ``count`` host addresses of ``net`` (.1, .2, ...)."""
    if count > min(net.num_addresses - 2, 250):
        raise NetnsError(f"{count} addresses do not fit in {net} ({where})")
    return [str(net.network_address + k + 1) for k in range(count)]


class NetnsLab:
    """``n_hosts`` namespaces joined by a bridge in its own namespace, or spread over sites
    with a gateway each on a backbone bridge (see the module docstring).

    Use as ``with NetnsLab(3) as lab: lab.popen(lab.hosts[0], [...])``; on exit every namespace
    made (switch, gateways and hosts) is deleted, which also removes their veth pairs and nft
    rules.
    """

    def __init__(self, n_hosts: int, prefix: str | None = None,
                 subnet: str = "10.77.0.0/24",
                 site_of: Sequence[int | None] | None = None) -> None:
        net = ipaddress.ip_network(subnet)
        if n_hosts < 1:
            raise NetnsError("a lab needs at least one host")
        site_of = [None] * n_hosts if site_of is None else list(site_of)
        if len(site_of) != n_hosts or any(s is not None and s < 0 for s in site_of):
            raise NetnsError(f"site_of needs one site (>= 0, or None) per host, got {site_of}")
        n_sites = max((s + 1 for s in site_of if s is not None), default=0)
        self.prefix = prefix or f"rsnet{os.getpid()}"
        self.prefixlen = net.prefixlen
        self.switch = f"{self.prefix}-sw"
        backbone = [k for k, s in enumerate(site_of) if s is None]
        wan = iter(_addresses(net, len(backbone) + n_sites, "the backbone"))
        where: dict[int, tuple[str, str]] = {k: (self.switch, next(wan)) for k in backbone}
        self.sites: list[Site] = []
        for s in range(n_sites):
            lan = ipaddress.ip_network(
                (int(net.network_address) + (s + 1) * net.num_addresses, net.prefixlen))
            members = [k for k, site in enumerate(site_of) if site == s]
            addrs = _addresses(lan, len(members) + 1, f"the LAN of site {s}")
            gateway = f"{self.prefix}-r{s}"
            where |= {k: (gateway, a) for k, a in zip(members, addrs[1:], strict=True)}
            self.sites.append(Site(s, gateway, addrs[0], Host(
                s, gateway, next(wan), f"u{s}", self.switch, "up0", s)))
        self.hosts = [Host(k, f"{self.prefix}-h{k}", where[k][1], f"v{k}", where[k][0],
                           site=site_of[k]) for k in range(n_hosts)]
        self._made: list[str] = []

    @classmethod
    def attach(cls, prefix: str, n_hosts: int, subnet: str = "10.77.0.0/24",
               site_of: Sequence[int | None] | None = None) -> NetnsLab:
        """The lab another process built with this ``prefix``: same names and addresses; this
        object owns nothing (closing it deletes nothing)."""
        lab = cls(n_hosts, prefix=prefix, subnet=subnet, site_of=site_of)
        missing = [ns for ns in [*(h.netns for h in lab.hosts), *(s.netns for s in lab.sites)]
                   if not (NETNS_DIR / ns).exists()]
        if missing:
            raise NetnsError(f"no such network namespaces: {', '.join(missing)}")
        return lab

    # -- life cycle -------------------------------------------------------------------------------

    def __enter__(self) -> NetnsLab:
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _add_netns(self, name: str) -> None:
        if (NETNS_DIR / name).exists():
            raise NetnsError(f"network namespace {name!r} already exists; remove it with "
                             f"'ip netns del {name}' or use another prefix")
        _run(["ip", "netns", "add", name])
        self._made.append(name)
        self.ip(name, "link", "set", "lo", "up")

    def _bridge(self, netns: str, address: str | None = None) -> None:
        self.ip(netns, "link", "add", "br0", "type", "bridge")
        if address is not None:
            self.ip(netns, "addr", "add", f"{address}/{self.prefixlen}", "dev", "br0")
        self.ip(netns, "link", "set", "br0", "up")

    def _plug(self, h: Host) -> None:
        """A veth pair from ``h.interface`` in its namespace to ``h.port`` in its switch's br0."""
        self.ip(h.switch, "link", "add", h.port, "type", "veth", "peer", "name", h.interface,
                "netns", h.netns)
        self.ip(h.switch, "link", "set", h.port, "master", "br0", "up")
        self.ip(h.netns, "addr", "add", f"{h.address}/{self.prefixlen}", "dev", h.interface)
        self.ip(h.netns, "link", "set", h.interface, "up")

    def _build(self) -> None:
        self._add_netns(self.switch)
        self._bridge(self.switch)
        for site in self.sites:
            self._add_netns(site.netns)
            self._bridge(site.netns, site.lan_address)
            self._plug(site.uplink)
        for h in self.hosts:
            self._add_netns(h.netns)
            self._plug(h)

    def close(self) -> None:
        """Delete every namespace this lab made (idempotent; keeps going past errors)."""
        errors = []
        while self._made:
            name = self._made.pop()
            proc = subprocess.run(["ip", "netns", "del", name], capture_output=True, text=True,
                                  check=False)
            if proc.returncode != 0 and (NETNS_DIR / name).exists():
                errors.append(f"{name}: {proc.stderr.strip()}")
        if errors:
            raise NetnsError("could not delete namespaces: " + "; ".join(errors))

    @property
    def namespaces(self) -> list[str]:
        """The namespaces that currently exist because of this lab."""
        return list(self._made)

    # -- running things ---------------------------------------------------------------------------

    @staticmethod
    def exec_argv(host: Host | str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the host's namespace (``ip netns exec`` execs it: same pid)."""
        ns = host.netns if isinstance(host, Host) else host
        return ["ip", "netns", "exec", ns, *argv]

    def ip(self, netns: str, *args: str) -> str:
        return _run(["ip", "-n", netns, *args])

    def run(self, host: Host | str, argv: Sequence[str],
            **kwargs: Any) -> subprocess.CompletedProcess:
        """Run ``argv`` to completion inside the host's namespace."""
        kwargs.setdefault("capture_output", True)
        kwargs.setdefault("text", True)
        return subprocess.run(self.exec_argv(host, argv), check=False, **kwargs)

    def popen(self, host: Host | str, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        """Start ``argv`` inside the host's namespace; the caller owns (and must end) it."""
        return subprocess.Popen(self.exec_argv(host, argv), **kwargs)

    # -- faults -----------------------------------------------------------------------------------

    def set_loss(self, host: Host, percent: float) -> None:
        """Random loss of ``percent`` % of packets each way on the host's link (0 restores)."""
        _run(self.exec_argv(host, ["nft", "-f", "-"]),
             stdin=loss_ruleset(percent, host.interface))

    def cut(self, host: Host) -> None:
        """Silently drop everything on the host's link (nftables ``drop``)."""
        self.set_loss(host, 100)

    def restore(self, host: Host) -> None:
        """Undo :meth:`set_loss` / :meth:`cut` and bring the link up again."""
        self.set_loss(host, 0)
        self.ip(host.switch, "link", "set", host.port, "up")

    def link_down(self, host: Host) -> None:
        """Take the switch side of the host's link down (``ip link set v<k> down``)."""
        self.ip(host.switch, "link", "set", host.port, "down")

    def rules(self, host: Host) -> str:
        """The host's nftables ruleset (for logs and tests)."""
        return _run(self.exec_argv(host, ["nft", "list", "ruleset"]))


def stale_namespaces(prefix: str = "rsnet") -> list[str]:
    """Namespaces named ``<prefix><pid>-…`` whose creating process no longer runs."""
    if not NETNS_DIR.is_dir():
        return []
    stale = []
    for p in NETNS_DIR.iterdir():
        head = p.name.split("-", 1)[0]
        pid = head[len(prefix):]
        if head.startswith(prefix) and pid.isdigit() and not Path(f"/proc/{pid}").exists():
            stale.append(p.name)
    return sorted(stale)


def remove_stale_namespaces(prefix: str = "rsnet") -> list[str]:
    """Delete the namespaces left by crashed labs; returns their names."""
    names = stale_namespaces(prefix)
    for name in names:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)
    return names
