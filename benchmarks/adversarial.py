"""Unscripted faults: one real run of the demo scenario (xiao-6, leaders 0-2, async 25 Hz, 15 %
loss from t = 20, a cut of 3-5 at t = 320) per attack or crash, injected while the swarm flies.

Rows: ``none`` (the reference run), the five attacks of a standalone zenoh+msgpack client
(`benchmarks/adversary.py`: garbage, forged-step, forged-epoch, oversized, flood; 3 s each),
a SIGKILL of the designer, and a SIGKILL of ``rigidswarm run``, which hosts the router.

Columns: ``converged`` (summary.json), ``full_duration`` (frames up to the last step: nothing
ended the run early), ``recovered_s`` (wall seconds from the end of the fault until every
agent's frames carry the designer's current epoch, as announced on ``weights``; for the router
kill, until every process of the run is gone), ``orphans`` (processes of the run alive 2 s
after the end of the run, or of the kill), ``bad_messages`` and ``wall_s``.

    .venv/bin/python benchmarks/adversarial.py  # ≈ 5 min; writes results/adversarial.json
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rigidswarm.orchestrator.launch import free_port

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ATTACKS = ("garbage", "forged-step", "forged-epoch", "oversized", "flood")
ROWS = ("none", *ATTACKS, "sigkill-designer", "sigkill-router")
N = 6


def processes_of(swarm: str) -> list[int]:
    out = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if swarm in cmd and state != "Z" and int(entry) != os.getpid():
            out.append(int(entry))
    return out


class EpochWatch:
    """Which epoch each agent's frames carry and which one the designer announces."""

    def __init__(self, endpoint: str, swarm: str) -> None:
        import zenoh

        from rigidswarm.wire import keys
        from rigidswarm.wire.session import ZenohOptions, open_session

        self.session = open_session(ZenohOptions(connect=(endpoint,)), wait_s=30.0)
        self.pos = self.session.declare_subscriber(keys.pos_all(swarm),
                                                   zenoh.handlers.RingChannel(4096))
        self.weights = self.session.declare_subscriber(keys.weights(swarm),
                                                       zenoh.handlers.RingChannel(64))
        self.key = keys.weights(swarm)
        self.agents: dict[int, int] = {}
        self.designer: int | None = None

    def reset(self) -> None:
        """Forget what was heard so far; ask the designer's queryable for its epoch now."""
        from rigidswarm.wire.messages import Weights

        self.drain()
        self.agents, self.designer = {}, None
        for reply in self.session.get(self.key, timeout=1.0):
            if reply.ok is not None:
                self.designer = Weights.decode(reply.ok.payload.to_bytes(), N).epoch

    def drain(self) -> None:
        from rigidswarm.wire.codec import WireError
        from rigidswarm.wire.messages import Position, Weights

        while (s := self.pos.try_recv()) is not None:
            try:
                p = Position.decode(s.payload.to_bytes(), N, 2)
            except WireError:
                continue
            self.agents[p.id] = p.epoch
        while (s := self.weights.try_recv()) is not None:
            try:
                self.designer = Weights.decode(s.payload.to_bytes(), N).epoch
            except WireError:
                continue

    def settled(self) -> bool:
        self.drain()
        return self.designer is not None and len(self.agents) == N and \
            all(e == self.designer for e in self.agents.values())

    def wait_settled(self, timeout: float = 30.0) -> float | None:
        """Wall seconds until every agent is on the designer's epoch (None: not within)."""
        t0 = time.monotonic()
        self.reset()
        while time.monotonic() - t0 < timeout:
            if self.settled():
                return time.monotonic() - t0
            time.sleep(0.02)
        return None

    def close(self) -> None:
        self.session.close()


def wait_flying(out: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        logs = [out / "logs" / f"agent-{i}.log" for i in range(N)]
        if all(p.exists() and "epoch 0" in p.read_text(errors="replace") for p in logs):
            return
        time.sleep(0.2)
    raise RuntimeError(f"the agents of {out} did not start flying")


def designer_pid(swarm: str) -> int | None:
    for pid in processes_of(swarm):
        try:
            if b"designer" in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"):
                return pid
        except OSError:
            continue
    return None


def one_row(row: str, tmp: Path) -> dict[str, Any]:
    swarm = f"adv{row.replace('-', '')}{os.getpid()}"
    scenario = (ROOT / "examples" / "demo.toml").read_text().replace('name = "demo"',
                                                                       f'name = "{swarm}"')
    path = tmp / f"{swarm}.toml"
    path.write_text(scenario)
    out, port = tmp / row, free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    t0 = time.monotonic()
    run = subprocess.Popen([sys.executable, "-m", "rigidswarm.orchestrator.cli", "run", str(path),
                            "--out", str(out), "--no-progress", "--port", str(port)], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    result: dict[str, Any] = {"fault": row}
    watch = None
    try:
        wait_flying(out, run)
        watch = EpochWatch(endpoint, swarm)
        time.sleep(3.0)  # well into the flight (before the loss at t = 20 s ends its ramp)
        recovered = None
        if row in ATTACKS:
            subprocess.run([sys.executable, str(ROOT / "benchmarks" / "adversary.py"), "--connect",
                            endpoint, "--swarm", swarm, "--attack", row, "--seconds", "3",
                            "--agents", str(N)], capture_output=True, timeout=120, check=True)
            recovered = watch.wait_settled()
        elif row == "sigkill-designer":
            pid = designer_pid(swarm)
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            time.sleep(0.2)
            recovered = watch.wait_settled()  # restarted, announcing, agents on its epoch
        elif row == "sigkill-router":
            watch.close()
            watch = None
            run.kill()
            run.wait()
            t_kill = time.monotonic()
            while processes_of(swarm) and time.monotonic() - t_kill < 30.0:
                time.sleep(0.02)
            result.update(converged=None, full_duration=False,
                          recovered_s=time.monotonic() - t_kill)
            time.sleep(max(0.0, 2.0 - (time.monotonic() - t_kill)))
            result.update(orphans=len(processes_of(swarm)), bad_messages=None,
                          wall_s=time.monotonic() - t0)
            return result
        else:
            recovered = watch.wait_settled()
        run.wait(timeout=600)
    finally:
        if watch is not None:
            watch.close()
        if run.poll() is None:
            run.kill()
            run.wait()
    time.sleep(2.0)
    s = json.loads((out / "summary.json").read_text())
    duration = 640.0
    result.update(converged=bool(s["converged"]),
                  full_duration=bool(s["final_time"] >= duration - 1.0),
                  recovered_s=None if recovered is None else round(recovered, 3),
                  orphans=len(processes_of(swarm)), bad_messages=s["bad_messages"],
                  final_tracking_error=s["final_tracking_error"], epochs=len(s["epochs"]),
                  events=[e["kind"] for e in s["events"] if e["kind"] in ("death", "restart")],
                  wall_s=round(time.monotonic() - t0, 1))
    return result


def main() -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", nargs="*", choices=ROWS, default=list(ROWS))
    p.add_argument("--keep", type=Path, default=None, help="keep the run folders here")
    args = p.parse_args()
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="rs-adversarial-") as tmp:
        for row in args.rows:
            r = one_row(row, args.keep or Path(tmp))
            rows.append(r)
            print(f"{r['fault']:>17}  converged {r['converged']!s:>5}  full {r['full_duration']!s:>5}"
                  f"  recovered_s {r['recovered_s']}  orphans {r['orphans']}  bad "
                  f"{r['bad_messages']}  wall {r['wall_s']:.1f} s", flush=True)
    ref = rows[0]["wall_s"]
    for r in rows:
        r["wall_ratio_to_none"] = round(r["wall_s"] / ref, 3)
    if args.rows != list(ROWS):
        return 0  # a partial run does not replace the results
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0]
    (RESULTS / "adversarial.json").write_text(json.dumps(
        {"scenario": "examples/demo.toml", "load_1min": load, "rows": rows}, indent=1) + "\n")
    print(f"wrote {RESULTS / 'adversarial.json'} (load {load:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
