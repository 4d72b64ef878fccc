"""The documents' figures, rendered from benchmarks/results/*.json into marked blocks.

A block in README.md or docs/*.md is

    <!-- table: NAME -->
    | ... the table TABLES[NAME] renders ... |
    <!-- /table -->

and this script rewrites what lies between the markers from the JSON the benchmarks wrote, so
no number in the documents is copied by hand. ``--check`` changes nothing and exits 1 when a
block differs from what the JSON gives (tests/test_docs.py runs the same check).

    .venv/bin/python benchmarks/tables.py            # rewrite every block
    .venv/bin/python benchmarks/tables.py --check    # exit 1 and name the stale blocks
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
BLOCK = re.compile(r"(<!-- table: ([a-z_]+) -->\n)(.*?)(<!-- /table -->)", re.S)
NONE = "–"


def documents(root: Path = ROOT) -> list[Path]:
    """The pages that may hold table blocks: README.md and docs/*.md."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def num(x: float | None, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits, exponents without padding (1.2e-6); – for None."""
    if x is None:
        return NONE
    if abs(x) >= 10 ** (digits - 1):
        return f"{x:.0f}"
    text = f"{x:.{digits}g}"
    return re.sub(r"e([+-])0*(\d)", lambda m: f"e{m.group(1).replace('+', '')}{m.group(2)}", text)


def pct(x: float | None) -> str:
    return NONE if x is None else f"{num(100 * x, 3 if 0.01 < x < 0.999 else 2)} %"


def span(values: Iterable[float | None], digits: int = 3) -> str:
    """``lo–hi`` of the values that are not None (one value alone; – if none)."""
    vals = sorted(v for v in values if v is not None)
    if not vals:
        return NONE
    lo, hi = num(vals[0], digits), num(vals[-1], digits)
    return lo if lo == hi else f"{lo}–{hi}"


def markdown(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def short(formation: str) -> str:
    return formation.removesuffix(":seed=1")


def load(name: str, results: Path) -> Any:
    return json.loads((results / f"{name}.json").read_text())


# --- one function per table: the results folder in, markdown out -------------------------------

def designer_scaling(results: Path) -> str:
    rows = []
    for r in load("designer_scaling", results)["rows"]:
        fast, plain, agree = r["fast"], r.get("plain") or {}, r.get("agreement") or {}
        ran = plain.get("status") == "optimal"
        links = f"{fast['design']['n_edges']}"
        if ran and agree:
            links += f" / {agree['support_plain']}"
        rows.append((short(r["formation"]), f"{num(fast['solve_s'])}, {num(fast['peak_mib'])}",
                     f"{num(plain['solve_s'])}, {num(plain['peak_mib'])}" if ran else "not run",
                     f"{r['speedup']:.0f}×" if ran else NONE, links,
                     num(fast["certificate"]["duality_gap"], 2)))
    return markdown(("formation", "fast: s, MiB", "plain: s, MiB", "speed-up",
                     "links fast / plain", "certified gap"), rows)


METHOD_NAMES = {"cluster": "cluster", "tiles": "equal tiles", "p1": "P1"}


def cluster_scaling(results: Path) -> str:
    rows = []
    for r in load("designer_scaling", results)["cluster_rows"]:
        for key in ("cluster", "tiles", "p1"):
            m = r.get(key)
            if m:
                rows.append((short(r["formation"]) if key == "cluster" else "", METHOD_NAMES[key],
                             num(m["solve_s"], 2), num(m["peak_mib"]),
                             f"{m['links_per_agent']:.2f}", m["max_degree"],
                             num(m["convergence_ratio"]), num(m["follower_lambda_min"], 2)))
    return markdown(("formation", "method", "design s", "MiB", "links/agent",
                     "max degree", "λ_{D+2}/λ_max", "λ_min(Ω_ff)"), rows)


def cluster_range(results: Path) -> str:
    rows = []
    for r in load("cluster_range", results)["range_rows"]:
        gmax = (r.get("gmax") or {}).get("gamma_max")
        first = True
        for key in ("cluster", "tiles", "p1"):
            m = r.get(key)
            if not m or (not first and "convergence_ratio" not in m):
                continue
            where = (f"{short(r['formation'])}, R = {r['max_range']:g} "
                     f"({r['neighbours_within_range']:.0f} within R)") if first else ""
            first = False
            if "convergence_ratio" not in m:  # refused before any SDP, with the range to try
                floor = re.search(r"at least ([\d.]+)", m["status"])
                rows.append((where, f"refused: raise the range to {floor.group(1) if floor else '?'}",
                             num(m["wall_s"], 2), NONE, NONE, NONE))
                continue
            share = num(m["convergence_ratio"] / gmax, 2) if gmax else NONE
            rows.append((where, METHOD_NAMES[key], num(m["solve_s"], 2),
                         f"{m['links_per_agent']:.2f}", num(m["convergence_ratio"]), share))
    return markdown(("formation, range", "method", "design s", "links/agent",
                     "λ_{D+2}/λ_max", "of γ_max"), rows)


def _cluster_heals(name: str, results: Path) -> str:
    rows = []
    for r in load(name, results)["rows"]:
        for k, e in enumerate(r["events"]):
            rows.append((f"{r['n']} ({r['n_edges']} links)" if k == 0 else "", e["event"],
                         len(e["clusters"]), e["agents_redesigned"], num(e["redesign_s"], 2),
                         f"+{e['links_added']} −{e['links_removed']} ~{e['links_reweighted']}",
                         num(r["fresh_s"], 2) if k == 0 else ""))
    return markdown(("N", "event (each after the one above)", "clusters", "agents re-designed",
                     "re-design s", "links + − ~re-weighted", "fresh design s"), rows)


def cluster_healing(results: Path) -> str:
    return _cluster_heals("cluster_healing", results)


def cluster_healing_range(results: Path) -> str:
    return _cluster_heals("cluster_healing_range", results)


def healing(results: Path) -> str:
    rows = []
    for name, f in load("healing", results)["formations"].items():
        s = f["summary"]
        proved = {True: "yes", False: "no", None: NONE}[s.get("within_one_of_minimum")]
        rows.append((name, f["design_edges"], s["cuts"],
                     f"{s['changed_median']:g} ({s['changed_max']})",
                     f"{s['changed_scratch_median']:g} ({s['changed_scratch_max']})",
                     f"{num(s['rate_ratio_median'], 2)} ({num(s['rate_ratio_min'], 2)})",
                     num(s.get("follower_rate_ratio_median"), 2),
                     num(s["time_ratio_median"], 2),
                     f"{s['every_link_needed']}/{s['cuts']}" if "every_link_needed" in s
                     else NONE, proved))
    return markdown(("formation", "links", "cuts", "links changed: heal, median (max)",
                     "from scratch", "rate / scratch, median (min)", "followers' rate / scratch",
                     "time / scratch", "every added link needed", "within one of the minimum"),
                    rows)


def leaders(results: Path) -> str:
    rows, shown = [], set()
    for r in load("leaders", results)["rows"]:
        if (r["n"], r["dim"]) in shown:  # a further seed: in `leaders_spread`
            continue
        shown.add((r["n"], r["dim"]))
        p1, la, sel, auto = r["p1"], r["followers"], r["selection_on_p1"], r["auto"]
        rows.append((short(r["formation"]), p1["links"], num(p1["rate"]), la["links"],
                     num(la["rate"]), f"{r['followers_gain']:.1f}×", num(sel["rate"]),
                     num(sel["best_of_random"]), auto["links"], num(auto["rate"]),
                     f"{r['auto_gain']:.0f}×", f"{r['time_ratio']:.1f}×",
                     f"{r['fixed_time_ratio']:.1f}×"))
    return markdown(("formation", "P1 links", "P1 rate", "leader-aware links", "rate", "× P1",
                     "selected (on P1's Ω)", "best of 300 random", "both: links", "rate",
                     "× P1", "time × P1", "γ_ff given"), rows)


def leaders_spread(results: Path) -> str:
    """The time ratios of each size run at more than one seed per dimension (``--spread``)."""
    rows = load("leaders", results)["rows"]
    sizes = sorted({r["n"] for r in rows
                    if sum(q["n"] == r["n"] and q["dim"] == r["dim"] for q in rows) > 1})

    def spread(n: int, key: str) -> str:
        values = [r[key] for r in rows if r["n"] == n]
        return f"{statistics.median(values):.1f}×, {max(values):.1f}×"

    return markdown(("N", "time × P1: median, max", "γ_ff given"),
                    ((n, spread(n, "time_ratio"), spread(n, "fixed_time_ratio")) for n in sizes))


def radio_range(results: Path) -> str:
    d = load("radio_range", results)
    rows = [(f"{g['R']:g}", g["links"], num(max(g["gamma_max"], 0.0)), num(g["time_s"], 2))
            for g in d["gamma_max"]]
    s = d["smallest_range"]
    rows.append((f"R* = {s['smallest_range']:.4f}", NONE, num(s["gamma_max"]),
                 f"{num(s['time_s'], 2)} ({s['solves']} solves)"))
    return markdown(("R", "allowed links", "γ_max", "solve s"), rows)


def radio_range_fraction(results: Path) -> str:
    trade = load("radio_range", results)["tradeoff"]
    fractions = sorted({t["fraction"] for t in trade})
    rows = []
    for radius in sorted({t["R"] for t in trade}):
        cells = {t["fraction"]: t for t in trade if t["R"] == radius}
        rows.append((f"{radius:g}", *(f"{cells[f]['links']} / {num(cells[f]['follower_lambda_min'], 2)}"
                                      if f in cells else NONE for f in fractions)))
    return markdown(("R: links / λ_min(Ω_ff)", *(f"f = {f:g}" for f in fractions)), rows)


def faults(results: Path) -> str:
    """One row per loss level of the receiver-side loss runs, one per loss level of the cut runs."""
    rows_in = load("faults", results)["rows"]

    def label(case: str, p: float) -> str:
        if case == "loss":
            return f"{100 * p:g} % loss on every link"
        return "one link cut" + (f" under {100 * p:g} % loss" if p else "")

    rows = []
    for case in ("loss", "cut"):
        for p in sorted({r["loss"] for r in rows_in if r["case"] == case}):
            group = [r for r in rows_in if r["case"] == case and r["loss"] == p]
            rows.append((label(case, p), f"{sum(r['converged'] for r in group)} of {len(group)}",
                         span(r["time_to_converge"] for r in group),
                         span(r["time_to_reconverge"] for r in group),
                         span((r["lost_fraction"] * 100 for r in group), 2) + " %"))
    return markdown(("fault", "runs converged", "converged at, sim. s",
                     "re-converged after the new epoch, sim. s", "messages lost"), rows)


def faults_netns(results: Path) -> str:
    rows = [r for r in load("faults", results)["rows"]
            if r["case"] == "netns-loss" and r.get("stale_policy") == "hold, link-only"]
    return markdown(("packet loss", "--stale-after s", "converged", "final error",
                     "converged at, sim. s", "epochs"),
                    ((f"{100 * r['loss']:g} %", f"{r['stale_after']:g}", "yes" if r["converged"] else "no",
                      num(r["final_error"], 2), num(r["time_to_converge"]), r["epochs"])
                     for r in rows))


def adversarial(results: Path) -> str:
    def yes(v: bool | None) -> str:
        return {True: "yes", False: "no", None: NONE}[v]

    return markdown(("fault", "converged", "full duration", "recovered s", "orphans",
                     "bad messages", "final error"),
                    ((r["fault"], yes(r["converged"]), yes(r["full_duration"]),
                      num(r["recovered_s"], 2), r["orphans"],
                      NONE if r["bad_messages"] is None else r["bad_messages"],
                      num(r.get("final_tracking_error"), 2))
                     for r in load("adversarial", results)["rows"]))


def swarm_scaling(results: Path) -> str:
    runs = load("swarm_scaling", results)
    # a row right after a reference row ran side by side with it (a CPU ratio, not a scale point)
    rows = [r for k, r in enumerate(runs) if r["agent"] == "current"
            and not (k > 0 and runs[k - 1]["agent"] == "reference")]
    return markdown(("N", "Hz", "cores/agent", "router cores", "delivered", "late ticks",
                     "latency p50 / p99 ms", "peak RSS MiB"),
                    ((r["n"], f"{r['rate_hz']:g}", num(r["cores_per_agent"], 2),
                      num(r["router_cores"], 2), pct(r["delivered"]), pct(r["late_ticks"]),
                      f"{num(r['latency_ms_p50'], 2)} / {num(r['latency_ms_p99'], 2)}",
                      num(r["hwm_mib"])) for r in rows))


def sites_probe(results: Path) -> str:
    return markdown(("placement", "delivered", "p50 ms", "p99 ms", "p50 / one router"),
                    ((r["case"], pct(r["delivered"]), num(r["latency_ms_p50"]),
                      num(r["latency_ms_p99"]), num(r["p50_vs_one_router"], 2))
                     for r in load("sites", results)["probe"]))


def sites_swarm(results: Path) -> str:
    return markdown(("layout", "converged at, sim. s", "delivered within / across sites",
                     "agents' latency p50 / p99 ms", "cores per agent"),
                    ((r["case"], num(r["time_to_converge_sim_s"]),
                      f"{pct(r['delivered_within'])} / {pct(r['delivered_across'])}",
                      f"{num(r['agent_latency_ms_p50'], 2)} / {num(r['agent_latency_ms_p99'], 2)}",
                      num(r["cores_per_agent"], 2)) for r in load("sites", results)["swarm"]))


def sites_cut(results: Path) -> str:
    runs = load("sites", results)["cut_runs"]

    def redesign(r: dict[str, Any]) -> str:
        if r["redesign_after_cut_sim_s"] is None:
            return "not before the run ended"
        return f"{num(r['redesign_after_cut_sim_s'])} sim. s after the cut, over {r['redesign_agents']}"

    lines = [("agents cut off, seen gone after (wall s)",
              *(f"{r['agents_lost']}, {num(r['detected_after_wall_s'], 2)}" for r in runs)),
             ("re-design over the rest", *(redesign(r) for r in runs)),
             ("back after the restore (wall s)",
              *(f"{r['rejoined']}, {num(r['rejoined_after_wall_s'], 2)}" for r in runs)),
             ("delivered within / across sites",
              *(f"{pct(r['delivered_within'])} / {pct(r['delivered_across'])}" for r in runs)),
             ("final tracking error", *(num(r["final_error"], 2) for r in runs))]
    return markdown(("", *(f"run {k + 1}" for k in range(len(runs)))), lines)


def delay_margin(results: Path) -> str:
    """Per formation and g·dt: the predicted margins (Kuruklis, the agents' exact law) and the
    one measured over real processes, in ticks (a tick's ms in the header)."""
    data = load("delay_margin", results)
    tick = f"ticks of {1e3 / data['rate']:g} ms"

    def ticks(d: int, at_least: bool = False) -> str:
        return "none" if d < 0 else f"{'≥ ' if at_least else ''}{d}"

    return markdown(("formation", "leaders", "g·dt", f"Kuruklis, {tick}", "agents' law",
                     "measured (injected)"),
                    ((r["formation"], ", ".join(map(str, r["leaders"])) or "none",
                      f"{r['gain'] * r['dt']:g}", ticks(r["kuruklis_steps"]),
                      ticks(r["neighbours_steps"], r["neighbours_steps"] >= 40),
                      ticks(r["measured_steps"], r["at_least"])) for r in data["rows"]))


def trust_latency(results: Path) -> str:
    names = {"plain": "plain", "usrpwd": "user/password", "usrpwd+acl": "user/password + ACL",
             "mtls+acl": "mutual TLS + ACL"}
    return markdown(("configuration", "round trip p50 µs", "p99 µs", "p50 / plain"),
                    ((names.get(r["config"], r["config"]), f"{r['rtt_us_p50']:.0f}",
                      f"{r['rtt_us_p99']:.0f}", f"{r['ratio_p50_vs_plain']:.2f}")
                     for r in load("trust_latency", results)["rows"]))


def safety(results: Path) -> str:
    variants = {"off": "off", "filter": "filter", "no-escape": "no escape", "cells": "cells",
                "gamma-1": "γ = 1/s"}
    return markdown(("formation", "variant", "runs ≥ d_s", "closest / d_s", "error med (max)",
                     "converged", "t med (p90) s", "deadlocked", "unsafe target", "stalls"),
                    ((short(r["formation"]), variants.get(r["variant"], r["variant"]),
                      f"{r['safe_runs']}/{r['runs']}", num(r["closest_min"] / r["min_distance"]),
                      f"{num(r['final_error_median'], 2)} ({num(r['final_error_max'], 2)})",
                      f"{r['converged_runs']}/{r['runs']}",
                      f"{num(r['time_to_converge_median'])} ({num(r['time_to_converge_p90'])})",
                      r["deadlocked_runs"], r["unsafe_target_runs"], r["runs_with_stall"])
                     for r in load("safety", results)["swarms"]))


def safety_frames(results: Path) -> str:
    rows: dict[str, dict[str, Any]] = {}
    for f in load("safety", results)["frames"]:
        if "frames_mean" not in f or f["n"] not in (20, 50, 100) or f["scheme"] == "block":
            continue
        half = "/2" if f["cell_size"] < f["radius"] else ""
        row = rows.setdefault(f["formation"], {})
        row[f["scheme"] + half, f["where"]] = f"{num(f['frames_mean'])} ({f['frames_max']})"
        row["needed", f["where"]] = num(f["needed_mean"])
    cols = [("everyone", "formation"), ("cells", "formation"), ("cells", "random start"),
            ("cells/2", "formation"), ("needed", "formation")]
    order = sorted(rows, key=lambda k: (k.split(":")[2], int(k.split(":")[1])))
    return markdown(("formation", "everyone", "cells s = r", "s = r, random start", "s = r/2",
                     "within r"), ((short(spec), *(rows[spec][c] for c in cols)) for spec in order))


def safety_cost(results: Path) -> str:
    return markdown(("body", "D", "sensed", "Clarabel / ours", "ours / AFC command", "fallbacks"),
                    ((r["kind"], r["dim"], r["nearby"], num(r["clarabel_over_ours"], 2),
                      num(r["ours_over_afc_command"], 2), r["infeasible"])
                     for r in load("safety", results)["cost"]))


SCALE_NAMES = {"scale_now": "now", "scale_before": "before"}


def designer_scale(results: Path) -> str:
    rows = []
    for r in load("designer_scale", results)["scale"]["rows"]:
        for key, name in SCALE_NAMES.items():
            m, first = r[key], key == "scale_now"
            where = short(r["formation"]) if first else ""
            if "solve_s" not in m:
                rows.append((where, name, m.get("status"), *(NONE,) * 7))
                continue
            lead = m.get("leaders")
            rows.append((where, name, num(m["solve_s"]), f"{num(m['wall_s'])} / {num(m['cpu_s'])} "
                         f"({m['load_1min']:.0f}–{m['load_1min_after']:.0f})",
                         num(m["peak_mib"]), f"{m['links_per_agent']:.2f} ({m['x_floor']:.2f}×)",
                         num(m["convergence_ratio"]),
                         f"{m['status']}, {num(m['check_s'], 2)} s",
                         f"{num(lead['select_s'], 2)} s: {num(lead['rate'], 2)}" if lead else "",
                         f"{num(lead['random_best'], 2)} ({lead['gain_vs_random']:.1f}×)"
                         if lead else ""))
    return markdown(("formation", "design", "design s", "child wall / CPU s (load)", "MiB",
                     "links/agent (× floor)", "λ_{D+2}/λ_max", "sparse certificate",
                     "auto:(D+1): λ_min(Ω_ff)", "best of 300 random"), rows)


def scale_growth(results: Path) -> str:
    rows = [(f"{key[0]}-D", SCALE_NAMES[key[3:]], ", ".join(map(str, g["sizes"])),
             num(g["cpu_exponent"], 2), num(g["wall_exponent"], 2))
            for key, g in load("designer_scale", results)["scale"]["growth"].items()]
    return markdown(("dimension", "design", "N", "CPU ∝ N^k: k", "wall ∝ N^k: k"), rows)


def scale_flight(results: Path) -> str:
    f = load("designer_scale", results)["flight"]
    rec, des, simu = f.get("recording") or {}, f["design"], f["simulate"]
    final = next((x for x in simu["stdout"] if x.startswith("final")), "")
    delta = [float(v) for v in re.findall(r"= ([\d.e+-]+)", final)[:2]]  # δ(end), δ(0)
    return markdown(("formation, leaders", "design s (load)", "simulate s (steps, dt)",
                     "ms/step", "cut, healed", "δ(0) → δ(end)", "rrd MiB, frames"),
                    [(f"{short(f['formation'])}, {f.get('leaders', 'auto:3')}",
                      f"{num(des['wall_s'])} ({des['load_1min']:.0f}–{des['load_1min_after']:.0f})",
                      f"{num(simu['wall_s'])} ({f.get('steps', 2000)}, {f.get('dt', 0.05):g})",
                      num(f["ms_per_step"]),
                      f"{f['cut']}, {'yes' if f['healed'] else 'no'}",
                      f"{num(delta[1])} → {num(delta[0])}" if len(delta) == 2 else NONE,
                      f"{num(rec.get('bytes', 0) / 2**20)}, {rec.get('frames', NONE)}")])


def rejoin(results: Path) -> str:
    """Per start-up phase of a restarted agent, exec'ed and forked: median (max) s since its
    process started, and the median over a bare python + zenoh session."""
    runs = load("rejoin", results)["runs"]
    exec_rows, fork_rows = runs["exec"]["rows"], runs["fork"]["rows"]

    def cell(row: dict) -> str:
        return f"{num(row['median_s'], 2)} ({num(row['max_s'], 2)}), {row['median_over_floor']:.1f}×"

    return markdown(("restarted agent, phase done", "exec'ed, s (max), / floor",
                     "forked, s (max), / floor"),
                    ((e["phase"].replace("_", " "), cell(e), cell(f))
                     for e, f in zip(exec_rows, fork_rows, strict=True)))


def byzantine(results: Path) -> str:
    def steps(v: float | None) -> str:
        return NONE if v is None else f"{v:g}"

    return markdown(("case", "detected", "isolated", "reports (accused)", "error / tol",
                     "frames/s", "CPU"),
                    ((r["case"], steps(r["detect_steps"]), steps(r["isolate_steps"]),
                      f"{r['evidence']} ({','.join(map(str, r['accused'])) or NONE})",
                      f"{r['honest_error'] / r['tolerance']:.0e}",
                      f"{r['frames_per_agent_s']:.0f}", f"{100 * r['cpu_per_agent']:.1f}")
                     for r in load("byzantine", results)["rows"]))


def byzantine_honest(results: Path) -> str:
    kinds = load("byzantine_honest", results)["kinds"].values()
    total = {k: sum(r[k] for r in kinds) for k in ("runs", "converged", "ok", "violation",
                                                    "skipped", "reported", "isolated")}
    return markdown(("runs", "converged", "steps checked", "skipped", "violations", "reports",
                     "isolated"),
                    [(total["runs"], total["converged"], total["ok"] + total["violation"],
                      total["skipped"], total["violation"], total["reported"],
                      total["isolated"])])


def cpu_ratios(row: dict[str, Any], floor: dict[str, Any]) -> str:
    """An agent's CPU over the floor's, in flight (rows measured before it: —) and per process."""
    fly = row.get("flight_cpu_per_agent")
    flight = NONE if fly is None else f"{fly / floor['flight_cpu_per_proc']:.2f}"
    return f"{flight}, {row['cpu_per_agent'] / floor['cpu_per_proc']:.2f}"


def event_frames(results: Path) -> str:
    """Per N, event-triggered (its setting) / every-tick frames (one run each): frames sent,
    the times to converge (from the start, after the maneuver, after the cut), δ/tol, CPU / the
    floor's in flight and for the whole process (start-up included)."""
    data = load("event_frames", results)
    floor = data["floor"]
    runs: dict[int, dict[bool, Any]] = {}
    for r in data["rows"]:
        runs.setdefault(r["n"], {})[r["events"] is not None] = r

    def both(f: Callable[[dict[str, Any]], str], pair: dict[bool, Any]) -> str:
        return f"{f(pair[True])} / {f(pair[False])}"

    def times(r: dict[str, Any]) -> str:
        return ", ".join(NONE if r[k] is None else f"{r[k]:g}" for k in (
            "converge_from_start", "converge_after_maneuver", "converge_after_cut"))

    return markdown(("N", "θ, heartbeat s", "frames", "converged (s): start, maneuver, cut", "δ / tol",
                     "CPU / floor: flight, process"),
                    ((n, re.sub(r"[a-z_]+ = ", "", p[True]["events"].strip("{}")),
                      f"{p[True]['frames_sent']} / {p[False]['frames_sent']}", both(times, p),
                      both(lambda r: num(r["final_error"] / r["tolerance"], 2), p),
                      both(lambda r: cpu_ratios(r, floor), p))
                     for n, p in sorted(runs.items())))


TABLES: dict[str, Callable[[Path], str]] = {
    f.__name__: f for f in (designer_scaling, cluster_scaling, cluster_range, cluster_healing,
                            cluster_healing_range, healing, leaders, leaders_spread, radio_range,
                            radio_range_fraction, faults, faults_netns, adversarial,
                            swarm_scaling, sites_probe, sites_swarm, sites_cut, trust_latency,
                            safety, safety_frames, safety_cost, designer_scale, scale_growth,
                            scale_flight, delay_margin, rejoin, byzantine,
                            byzantine_honest, event_frames)
}


def render(text: str, results: Path = RESULTS) -> str:
    """``text`` with every table block rewritten from ``results``; an unknown name is a
    ValueError naming it and the known ones."""
    def fill(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in TABLES:
            raise ValueError(f"unknown table {name!r}: use one of {', '.join(TABLES)}")
        return m.group(1) + TABLES[name](results) + m.group(4)

    return BLOCK.sub(fill, text)


def blocks(text: str) -> list[str]:
    """The table names a page's blocks use, in order."""
    return [m.group(2) for m in BLOCK.finditer(text)]


def stale(pages: Iterable[Path], results: Path = RESULTS) -> list[str]:
    """``page: table`` for every block whose table differs from what ``results`` gives."""
    out = []
    for page in pages:
        text = page.read_text()
        fresh = render(text, results)
        if fresh != text:
            have = {m.group(2): m.group(3) for m in BLOCK.finditer(text)}
            want = {m.group(2): m.group(3) for m in BLOCK.finditer(fresh)}
            out += [f"{page.name}: {name}" for name in want if have.get(name) != want[name]]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 when a block differs from the JSON")
    args = parser.parse_args(argv)
    pages = documents()
    if args.check:
        bad = stale(pages)
        for line in bad:
            print(f"stale table: {line} (run: python benchmarks/tables.py)", file=sys.stderr)
        return 1 if bad else 0
    for page in pages:
        text = page.read_text()
        fresh = render(text)
        if fresh != text:
            page.write_text(fresh)
            print(f"rewrote {page.relative_to(ROOT)}: {', '.join(blocks(fresh))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

