"""Sites for `rigidswarm netns`: a Zenoh router per site, routers linked router to router.

A run with S sites places its processes like this (namespaces of `orchestrator.netns`)::

    backbone (bridge)  ── hub: the orchestrator and its hosted router, the designer
       │   │   │
      up0 up0 up0      ── site s's gateway namespace runs router s (``python -m
       │   │   │          rigidswarm.wire.router``), listening on its LAN and on its uplink
     LAN0 LAN1 LAN2    ── the agents of site s, clients of router s only

Every site router connects to the hub's router; with ``topology = "mesh"`` (the default) it
also connects to every site router of a lower index, so the routers form a full mesh and
traffic between two sites goes straight from one site's router to the other's (Zenoh routers
route among themselves by link state); with ``"star"`` everything between sites goes through
the hub. Nothing routes IP between a LAN and the backbone: what crosses a site's uplink is
what its Zenoh router forwards.

Agents are assigned to sites as regions of the formation: sorted along its principal axis
(`assign_sites`) and cut into S strips of nearly equal size, so a site is a contiguous part of
the formation and only the links across a strip boundary cross an uplink.

This module is pure (no namespaces, no processes): the plan, the ``[netns]`` scenario table
and the ``--net`` fault specs, shared by the CLI and the scenario validator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

TOPOLOGIES = ("mesh", "star")
NET_KINDS = ("loss", "cut", "down", "restore")
NETNS_KEYS = ("sites", "topology", "net")
ROUTER_PORT = 7447
SITE_PREFIX = "site"  # a fault target "site1": site 1's uplink
MAX_SITES = 32


class NetSpecError(ValueError):
    """A ``[netns]`` value or a ``--net`` spec that cannot be used (the message says why)."""


@dataclass(frozen=True)
class NetFault:
    """A fault on real links at simulated time ``t``: on agent ``agent``'s link, on site
    ``site``'s uplink, or (both None) on every agent's link."""

    t: float
    kind: str
    agent: int | None = None
    percent: float | None = None
    site: int | None = None

    def describe(self) -> str:
        who = ("every agent's link" if self.agent is None and self.site is None else
               f"agent {self.agent}'s link" if self.site is None else f"site {self.site}'s uplink")
        what = f"{self.percent:g} % loss" if self.kind == "loss" else self.kind
        return f"{what} on {who} (t = {self.t:g})"


def _target(text: str, n_agents: int, n_sites: int) -> tuple[int | None, int | None]:
    """``I`` (agent I) or ``siteS`` (site S's uplink) → (agent, site)."""
    if text.startswith(SITE_PREFIX):
        s = int(text[len(SITE_PREFIX):])
        if n_sites == 0:
            raise NetSpecError(f"{text!r}: this run has no sites; add --sites S (or [netns] "
                               "sites = S) or name an agent")
        if not 0 <= s < n_sites:
            raise NetSpecError(f"site {s} is not in 0..{n_sites - 1}")
        return None, s
    i = int(text)
    if not 0 <= i < n_agents:
        raise NetSpecError(f"agent {i} is not in 0..{n_agents - 1}")
    return i, None


def parse_net_fault(text: str, n_agents: int, n_sites: int = 0) -> NetFault:
    """``T:loss:P[:X]``, ``T:cut:X``, ``T:down:X``, ``T:restore:X`` with X an agent id I or
    ``siteS`` (site S's uplink); raises NetSpecError naming the problem."""
    parts = text.split(":")
    usage = ("write T:loss:P[:X], T:cut:X, T:down:X or T:restore:X with X an agent id or "
             "siteS, e.g. 120:cut:4 or 120:cut:site1")
    try:
        t, kind = float(parts[0]), parts[1]
        if kind not in NET_KINDS or not math.isfinite(t) or t < 0:
            raise ValueError
        if kind == "loss":
            percent: float | None = float(parts[2])
            where = parts[3] if len(parts) == 4 else None
            if len(parts) > 4 or not 0 <= percent <= 100:
                raise ValueError
        else:
            percent, where = None, parts[2]
            if len(parts) != 3:
                raise ValueError
        agent, site = (None, None) if where is None else _target(where, n_agents, n_sites)
    except (ValueError, IndexError) as exc:
        raise NetSpecError(str(exc) if isinstance(exc, NetSpecError) else usage) from None
    return NetFault(t, kind, agent, percent, site)


@dataclass(frozen=True)
class NetnsSpec:
    """The ``[netns]`` table: ``sites`` (0: no sites, every agent on the hub's bridge),
    ``topology`` of the site routers, ``net`` faults in the ``--net`` syntax."""

    sites: int = 0
    topology: str = "mesh"
    net: tuple[str, ...] = ()


def parse_netns_table(table: dict[str, Any], n_agents: int) -> NetnsSpec:
    """Validate ``[netns]`` (its keys are checked by the caller); NetSpecError names the key."""
    sites = table.get("sites", 0)
    if isinstance(sites, bool) or not isinstance(sites, int) or \
            not 0 <= sites <= min(n_agents, MAX_SITES):
        raise NetSpecError(f"sites: must be an integer 0..{min(n_agents, MAX_SITES)} (0: no "
                           f"sites; at most one per agent, at most {MAX_SITES}), got {sites!r}; "
                           "e.g. sites = 3")
    topology = table.get("topology", "mesh")
    if topology not in TOPOLOGIES:
        raise NetSpecError(f"topology: {topology!r} is not allowed; choose one of "
                           f"{', '.join(TOPOLOGIES)}")
    net = table.get("net", [])
    if not isinstance(net, list) or not all(isinstance(x, str) for x in net):
        raise NetSpecError(f'net: must be a list of strings, got {net!r}; e.g. net = '
                           '["60:cut:site1", "120:restore:site1"]')
    for k, text in enumerate(net, start=1):
        try:
            parse_net_fault(text, n_agents, sites)
        except NetSpecError as exc:
            raise NetSpecError(f"net #{k} {text!r}: {exc}") from None
    return NetnsSpec(sites, str(topology), tuple(net))


def assign_sites(positions: np.ndarray, n_sites: int) -> tuple[int, ...]:
    """The site of each agent: agents sorted by their coordinate along the formation's first
    principal axis (ties by id), cut into ``n_sites`` consecutive strips whose sizes differ by
    at most one.

    Examples
    --------
    >>> assign_sites(np.array([[0.0, 0], [3, 0], [1, 0], [2, 0]]), 2)
    (0, 1, 0, 1)
    """
    p = np.asarray(positions, dtype=float)
    n = p.shape[0]
    if not 1 <= n_sites <= n:
        raise NetSpecError(f"{n_sites} sites for {n} agents: give 1..{n}")
    centred = p - p.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    axis = axis * (1.0 if axis[np.argmax(np.abs(axis))] > 0 else -1.0)  # a fixed orientation
    order = np.lexsort((np.arange(n), np.round(centred @ axis, 12)))
    site = np.empty(n, dtype=int)
    for s, block in enumerate(np.array_split(order, n_sites)):
        site[block] = s
    return tuple(int(s) for s in site)


def router_peers(site: int, topology: str) -> tuple[int, ...]:
    """The site routers router ``site`` connects to, beside the hub: in a mesh every lower
    index (each pair once), in a star none."""
    return tuple(range(site)) if topology == "mesh" else ()


def router_argv(python: str, lan: str, uplink: str, hub: str, peers: Sequence[str],
                lease_ms: int) -> list[str]:
    """The command line of a site router: listen on its LAN (agents) and uplink (other
    routers), connect to the hub and to ``peers`` (endpoints)."""
    argv = [python, "-m", "rigidswarm.wire.router", "--listen", lan, "--listen", uplink,
            "--connect", hub, "--lease-ms", str(lease_ms)]
    for ep in peers:
        argv += ["--connect", ep]
    return argv
