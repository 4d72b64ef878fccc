"""``rigidswarm netns SCENARIO``: fly a scenario across network namespaces and break real links."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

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

A cut agent is noticed when its Zenoh lease expires (--lease-ms, default 2000) and the designer
re-designs the formation without it. Needs root, iproute2 and nftables; every namespace made is
deleted at the end, also on failure or Ctrl-C. Writes the same run folder as `rigidswarm run`.
"""

NET_KINDS = ("loss", "cut", "down", "restore")


@dataclass(frozen=True)
class NetFault:
    """A fault on real links at simulated time ``t``: ``agent`` None means every agent's link."""

    t: float
    kind: str
    agent: int | None = None
    percent: float | None = None


def parse_net_fault(text: str, n_agents: int) -> NetFault:
    """``T:loss:P[:I]``, ``T:cut:I``, ``T:down:I``, ``T:restore:I`` (see the command's help)."""
    from rigidswarm.orchestrator.errors import UserError

    parts = text.split(":")
    usage = "write T:loss:P[:I], T:cut:I, T:down:I or T:restore:I, e.g. 120:cut:4"
    try:
        t, kind = float(parts[0]), parts[1]
        if kind not in NET_KINDS:
            raise ValueError
        if kind == "loss":
            percent = float(parts[2])
            agent = int(parts[3]) if len(parts) == 4 else None
            if len(parts) > 4 or not 0 <= percent <= 100:
                raise ValueError
        else:
            percent, agent = None, int(parts[2])
            if len(parts) != 3:
                raise ValueError
    except (ValueError, IndexError):
        raise UserError(f"--net {text!r}: {usage}") from None
    if agent is not None and not 0 <= agent < n_agents:
        raise UserError(f"--net {text!r}: agent {agent} is not in 0..{n_agents - 1}")
    return NetFault(t, kind, agent, percent)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default: the scenario's [record].out)")
    p.add_argument("--net", action="append", default=[], metavar="T:KIND[:ARG]",
                   help="a fault on real links (see above), repeatable")
    p.add_argument("--lease-ms", type=int, default=2000,
                   help="zenoh lease of every agent and the designer (default 2000)")
    p.add_argument("--stale-after", type=float, default=None,
                   help="async agents drop a neighbour not heard for this many s (agent "
                   "default 0.5); TCP turns packet loss into stalls, so lossy links want more")
    p.add_argument("--proto", choices=("tcp", "udp"), default="tcp",
                   help="Zenoh link between the processes: tcp (default; loss becomes "
                   "retransmission stalls) or udp (measured with zenoh 1.10: sessions close "
                   "within a second under 30 %% packet loss, whatever the lease)")
    p.add_argument("--subnet", default="10.77.0.0/24", help="addresses of the namespaces")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--inside", default=None, help=argparse.SUPPRESS)  # the re-executed half


def run(args: argparse.Namespace) -> int:
    from rigidswarm.orchestrator.errors import UserError
    from rigidswarm.orchestrator.netns import netns_unavailable_reason
    from rigidswarm.orchestrator.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    faults = [parse_net_fault(f, scenario.formation.n) for f in args.net]
    out = Path(args.out if args.out is not None else scenario.record.out).resolve()
    if args.inside is not None:
        return _inside(args, scenario, faults, out)
    reason = netns_unavailable_reason()
    if reason is not None:
        raise UserError(f"cannot build network namespaces: {reason}")
    return _outside(args, scenario, out)


def _outside(args: argparse.Namespace, scenario: object, out: Path) -> int:
    """Build the namespaces, re-run this command inside the first one, clean up whatever
    happens."""
    from rigidswarm.orchestrator.netns import NetnsLab, remove_stale_namespaces

    remove_stale_namespaces()
    n = scenario.formation.n  # type: ignore[attr-defined]
    with NetnsLab(n + 1, subnet=args.subnet) as lab:
        inner = [sys.executable, "-m", "rigidswarm.orchestrator.cli", NAME, str(args.scenario.resolve()),
                 "--out", str(out), "--lease-ms", str(args.lease_ms), "--subnet", args.subnet,
                 "--inside", lab.prefix, "--proto", args.proto,
                 *(f"--net={f}" for f in args.net)]
        if args.no_progress:
            inner.append("--no-progress")
        if args.stale_after is not None:
            inner += ["--stale-after", repr(args.stale_after)]
        proc = subprocess.Popen(lab.exec_argv(lab.hosts[0], inner))
        previous = {s: signal.signal(s, lambda sig, _f: proc.send_signal(sig))
                    for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return proc.wait()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _inside(args: argparse.Namespace, scenario: object, faults: list[NetFault],
            out: Path) -> int:
    """In the orchestrator's namespace: ``rigidswarm run`` with agents placed in theirs and the
    link faults applied at their simulated times."""
    from rigidswarm.orchestrator.engine import RunConfig, run_scenario
    from rigidswarm.orchestrator.netns import NetnsLab

    n = scenario.formation.n  # type: ignore[attr-defined]
    lab = NetnsLab.attach(args.inside, n + 1, subnet=args.subnet)
    hub, agent_hosts = lab.hosts[0], lab.hosts[1:]
    lease = ["--lease-ms", str(args.lease_ms)]
    stale = [] if args.stale_after is None else ["--stale-after", repr(args.stale_after)]

    def wrap(name: str, argv: list[str]) -> list[str]:
        if name.startswith("agent-"):
            return lab.exec_argv(agent_hosts[int(name.split("-")[1])], [*argv, *lease, *stale])
        return [*argv, *lease]

    pending = sorted(faults, key=lambda f: f.t)

    def on_tick(t: float, event: object) -> None:
        while pending and pending[0].t <= t:
            f = pending.pop(0)
            targets = agent_hosts if f.agent is None else [agent_hosts[f.agent]]
            for h in targets:
                if f.kind == "loss":
                    lab.set_loss(h, f.percent or 0.0)
                elif f.kind == "cut":
                    lab.cut(h)
                elif f.kind == "down":
                    lab.link_down(h)
                else:
                    lab.restore(h)
            who = "every agent's link" if f.agent is None else f"agent {f.agent}'s link"
            what = f"{f.percent:g} % loss" if f.kind == "loss" else f.kind
            event("netns", f"{what} on {who} (t = {f.t:g})", "WARN")  # type: ignore[operator]

    cfg = RunConfig(scenario, out, port=7447, progress=not args.no_progress, host=hub.address,
                    proto=args.proto, wrap=wrap, on_tick=on_tick)
    return run_scenario(cfg).exit_code
