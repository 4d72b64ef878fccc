"""A latency probe for `swarm_scaling.py`: a process of its own that only stamps the arrival
of the position frames of some agents, so no other Python work of the benchmark (decoding
health reports, reading /proc) holds the GIL while a frame waits for its callback.

    python benchmarks/latency_probe.py --connect tcp/127.0.0.1:7447 --swarm s --ids 0,10 --out f.json

Prints ``probe ready`` once subscribed; on SIGTERM or SIGINT writes ``--out``: a JSON list of
``[arrival, sent, routed]`` per frame (wall-clock seconds: this process's receipt, the sender's
``t``, the router's timestamp or null) and exits 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from pathlib import Path
from typing import Any


def main(endpoint: str, swarm: str, ids: list[int], out: Path) -> int:
    from rigidswarm.wire import keys
    from rigidswarm.wire.messages import Position
    from rigidswarm.wire.session import ZenohOptions, open_session
    from rigidswarm.wire.supervise import die_with_parent

    die_with_parent()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    frames: list[tuple[float, float, float | None]] = []

    def on_pos(sample: Any) -> None:
        now = time.time()
        try:
            m = Position.decode(sample.payload.to_bytes())
        except ValueError:
            return
        ts = sample.timestamp  # the router's (Zenoh routers stamp samples by default)
        frames.append((now, m.t, ts.get_time().timestamp() if ts is not None else None))

    session = open_session(ZenohOptions(connect=(endpoint,)))
    try:
        subs = [session.declare_subscriber(keys.pos(swarm, i), on_pos) for i in ids]
        print("probe ready", flush=True)
        while not stop.wait(1.0):  # the wait releases the GIL: callbacks never queue behind it
            pass
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    out.write_text(json.dumps(frames))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--swarm", required=True)
    ap.add_argument("--ids", required=True, help="comma-separated agent ids")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    raise SystemExit(main(args.connect, args.swarm, [int(i) for i in args.ids.split(",")],
                          args.out))
