"""``rigidswarm netns SCENARIO``: fly a scenario across network namespaces and break real links."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from rigidswarm.orchestrator.sites import TOPOLOGIES

NAME = "netns"
HELP = "run a scenario with every agent in its own network namespace; break real links (root)"
DESCRIPTION = """\
Run SCENARIO like `rigidswarm run`, but across hosts: each agent i runs in its own network
namespace (address 10.77.0.<i+2> on eth0), the orchestrator, its Zenoh router and the designer in
another (10.77.0.1), all joined by a bridge in a namespace of its own. Agent traffic crosses
real veth links, so real faults apply (--net, repeatable, T in simulated seconds):

  T:loss:P        P % random packet loss on every agent's link (nftables numgen), 0 restores
  T:loss:P:I      the same on agent I's link only
  T:cut:I         silently drop everything on agent I's link (nftables drop)
  T:down:I        take agent I's link down (ip link set down)
  T:restore:I     undo the loss, cut or down on agent I's link

With --sites S (or [netns] sites = S in the scenario) the agents are spread over S sites, each
with its own Zenoh router on its own LAN (10.77.<s+1>.0/24); the site routers reach the hub
(10.77.0.1) and each other over a backbone (--topology mesh, the default, or star). Then I can
also be siteS, site S's uplink: T:cut:site1 cuts site 1 off (its agents keep flying on their
LAN, the designer re-designs without them), T:restore:site1 reconnects it (they re-join).
The scenario's [netns] net = ["T:KIND:X", ...] adds to --net. See docs/sites.md.

A cut agent is noticed when its Zenoh lease expires (--lease-ms, default 2000) and the designer
re-designs the formation without it. Needs root, iproute2 and nftables; every namespace made is
deleted at the end, also on failure or Ctrl-C. Writes the same run folder as `rigidswarm run`.
"""

def parse_net_fault(text: str, n_agents: int, n_sites: int = 0) -> Any:
    """`orchestrator.sites.parse_net_fault` for a ``--net`` flag: UserError on a bad spec."""
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.orchestrator.sites import NetSpecError
    from rigidswarm.orchestrator.sites import parse_net_fault as parse

    try:
        return parse(text, n_agents, n_sites)
    except NetSpecError as exc:
        raise UserError(f"--net {text!r}: {exc}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default: the scenario's [record].out)")
    p.add_argument("--net", action="append", default=[], metavar="T:KIND[:ARG]",
                   help="a fault on real links (see above), repeatable")
    p.add_argument("--sites", type=int, default=None, metavar="S",
                   help="spread the agents over S sites, a Zenoh router each (default: the "
                   "scenario's [netns] sites, else none)")
    p.add_argument("--topology", choices=TOPOLOGIES, default=None,
                   help="site routers in a full mesh (default) or a star around the hub")
    p.add_argument("--lease-ms", type=int, default=2000,
                   help="zenoh lease of every agent and the designer (default 2000)")
    p.add_argument("--stale-after", type=float, default=None,
                   help="async agents report a neighbour not heard for this many s stale (agent "
                   "default 0.5); TCP turns packet loss into stalls, so lossy links want more")
    p.add_argument("--proto", choices=("tcp", "udp"), default="tcp",
                   help="Zenoh link between the processes: tcp (default; loss becomes "
                   "retransmission stalls) or udp (measured with zenoh 1.10: sessions close "
                   "within a second under 30 %% packet loss, whatever the lease)")
    p.add_argument("--subnet", default="10.77.0.0/24", help="addresses of the namespaces")
    p.add_argument("--start-timeout", type=float, default=180.0, metavar="S",
                   help="wall seconds to wait for the designer's first weights (default 180: "
                   "a 60-agent design on a busy machine takes a minute)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--inside", default=None, help=argparse.SUPPRESS)  # the re-executed half


def run(args: argparse.Namespace) -> int:
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.orchestrator.netns import netns_unavailable_reason
    from rigidswarm.orchestrator.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    n = scenario.formation.n
    spec = scenario.netns
    sites = spec.sites if args.sites is None else args.sites
    if not 0 <= sites <= n:
        raise UserError(f"--sites {sites}: give 0 (no sites) .. {n} (one agent per site)")
    topology = args.topology or spec.topology
    faults = [parse_net_fault(f, n, sites) for f in (*spec.net, *args.net)]
    out = Path(args.out if args.out is not None else scenario.record.out).resolve()
    if args.inside is not None:
        return _inside(args, scenario, faults, out, sites, topology)
    reason = netns_unavailable_reason()
    if reason is not None:
        raise UserError(f"cannot build network namespaces: {reason}")
    return _outside(args, scenario, out, sites, topology)


def _site_of(scenario: Any, sites: int) -> list[int | None]:
    """The lab's hosts: the hub on the backbone, then agent i on its site (or the backbone)."""
    from rigidswarm.orchestrator.sites import assign_sites

    n = scenario.formation.n
    return [None, *(assign_sites(scenario.formation.positions, sites) if sites else [None] * n)]


def _outside(args: argparse.Namespace, scenario: Any, out: Path, sites: int,
             topology: str) -> int:
    """Build the namespaces, re-run this command inside the first one, clean up whatever
    happens."""
    from rigidswarm.orchestrator.netns import NetnsLab, remove_stale_namespaces

    remove_stale_namespaces()
    n = scenario.formation.n
    with NetnsLab(n + 1, subnet=args.subnet, site_of=_site_of(scenario, sites)) as lab:
        inner = [sys.executable, "-m", "rigidswarm.orchestrator.cli", NAME, str(args.scenario.resolve()),
                 "--out", str(out), "--lease-ms", str(args.lease_ms), "--subnet", args.subnet,
                 "--inside", lab.prefix, "--proto", args.proto, "--sites", str(sites),
                 "--topology", topology, "--start-timeout", repr(args.start_timeout),
                 *(f"--net={f}" for f in args.net)]
        if args.no_progress:
            inner.append("--no-progress")
        if args.stale_after is not None:
            inner += ["--stale-after", repr(args.stale_after)]
        proc: subprocess.Popen | None = None

        def forward(sig: int, _frame: Any) -> None:  # the inner run stops in order, then we do
            if proc is None:  # not started yet: stop here (the lab still comes down)
                raise KeyboardInterrupt
            proc.send_signal(sig)

        # handlers first: a SIGTERM just after the start must not leave the inner run behind
        previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            proc = subprocess.Popen(lab.exec_argv(lab.hosts[0], inner))
            return proc.wait()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def _inside(args: argparse.Namespace, scenario: Any, faults: list[Any], out: Path,
            sites: int, topology: str) -> int:
    """In the orchestrator's namespace: ``rigidswarm run`` with agents placed in theirs (as
    clients of their site's router, if any), the site routers in their gateways, and the link
    faults applied at their simulated times."""
    from rigidswarm.orchestrator.engine import RunConfig, run_scenario
    from rigidswarm.orchestrator.netns import NetnsLab
    from rigidswarm.orchestrator.sites import ROUTER_PORT, router_argv, router_peers

    n = scenario.formation.n
    lab = NetnsLab.attach(args.inside, n + 1, subnet=args.subnet,
                          site_of=_site_of(scenario, sites))
    hub, agent_hosts = lab.hosts[0], lab.hosts[1:]
    lease = ["--lease-ms", str(args.lease_ms)]
    stale = [] if args.stale_after is None else ["--stale-after", repr(args.stale_after)]
    routers = {f"router-{s.index}": s for s in lab.sites}
    services = tuple((name, tuple(router_argv(
        sys.executable, s.endpoint(ROUTER_PORT, args.proto),
        s.uplink.endpoint(ROUTER_PORT, args.proto), hub.endpoint(ROUTER_PORT, args.proto),
        [lab.sites[k].uplink.endpoint(ROUTER_PORT, args.proto)
         for k in router_peers(s.index, topology)], args.lease_ms)))
        for name, s in routers.items())

    def wrap(name: str, argv: list[str]) -> list[str]:
        if name in routers:
            return lab.exec_argv(routers[name].netns, argv)
        if name.startswith("agent-"):
            host = agent_hosts[int(name.split("-")[1])]
            if host.site is not None:  # a client of its site's router, not of the hub's
                argv = list(argv)
                argv[argv.index("--connect") + 1] = \
                    lab.sites[host.site].endpoint(ROUTER_PORT, args.proto)
            return lab.exec_argv(host, [*argv, *lease, *stale])
        return [*argv, *lease]

    pending = sorted(faults, key=lambda f: f.t)

    def on_tick(t: float, event: Any) -> None:
        while pending and pending[0].t <= t:
            f = pending.pop(0)
            targets = ([lab.sites[f.site].uplink] if f.site is not None else
                       agent_hosts if f.agent is None else [agent_hosts[f.agent]])
            for h in targets:
                if f.kind == "loss":
                    lab.set_loss(h, f.percent or 0.0)
                elif f.kind == "cut":
                    lab.cut(h)
                elif f.kind == "down":
                    lab.link_down(h)
                else:
                    lab.restore(h)
            event("netns", f.describe(), "WARN")

    if lab.sites:
        members = {s.index: [i for i, h in enumerate(agent_hosts) if h.site == s.index]
                   for s in lab.sites}
        print(f"{len(lab.sites)} sites ({topology}): " + "; ".join(
            f"site {k} agents {_ranges(m)}" for k, m in members.items()), file=sys.stderr,
            flush=True)
    cfg = RunConfig(scenario, out, port=ROUTER_PORT, progress=not args.no_progress,
                    host=hub.address, proto=args.proto, wrap=wrap, on_tick=on_tick,
                    start_timeout=args.start_timeout,
                    services=services, lease_ms=args.lease_ms if lab.sites else None)
    return run_scenario(cfg).exit_code


def _ranges(ids: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5'."""
    out: list[str] = []
    for i in ids:
        if out and out[-1].split("-")[-1] == str(i - 1):
            out[-1] = f"{out[-1].split('-')[0]}-{i}"
        else:
            out.append(str(i))
    return ",".join(out)
