"""A bare Zenoh client process for the trust tests: ``python -m tests.zenoh_member ROLE ...``.

Credentials come from the environment only (``RIGIDSWARM_CREDENTIALS`` = a file, or a Zenoh
config file with a TLS client certificate in ``RS_MEMBER_ZENOH_CONFIG``), as in the real
processes. Prints one JSON line on stdout and exits:

- ``listen ENDPOINT SECONDS KEY...``: subscribe to each KEY, count samples per (key, payload),
  print ``{"opened": true, "counts": {"<key> <payload>": n}}``;
- ``publish ENDPOINT COUNT PERIOD KEY=PAYLOAD...``: put each PAYLOAD on its KEY COUNT times,
  print ``{"opened": true, "sent": COUNT}``;
- ``attack ENDPOINT SECONDS SWARM VICTIM``: for SECONDS, well-formed hostile messages: agent
  VICTIM's position thrown far away, a bogus weights epoch 99, a cut of every link, and a
  ``stop`` for the whole swarm; print ``{"opened": true, "sent": n}``.

When the session cannot be opened it prints ``{"opened": false, "reason": ...}`` (the reason
from `wire.trust.diagnose_open_failure`) and exits 3.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

from rigidswarm.wire.session import SessionError, ZenohOptions, open_session
from rigidswarm.wire.trust import diagnose_open_failure, load_credentials


def _hostile(swarm: str, victim: int, seq: int) -> list[tuple[str, bytes]]:
    from rigidswarm.wire import keys
    from rigidswarm.wire.messages import Control, Fault, Position, Weights

    links = tuple((i, j) for i in range(6) for j in range(i + 1, 6))
    return [
        (keys.pos(swarm, victim), Position(victim, 10**6 + seq, time.time(), 0, (1e3, -1e3),
                                           10**6 + seq).encode()),
        (keys.weights(swarm), Weights(99, 6, 2, ((3, 4, 5.0),), (0, 1, 2),
                                      tuple((float(i), 0.0) for i in range(6))).encode()),
        (keys.faults(swarm), Fault("cut", links, seq=seq).encode()),
        (keys.ctl(swarm), Control("stop", time.time()).encode()),
    ]


def main(argv: list[str]) -> int:
    role, endpoint = argv[0], argv[1]
    creds = load_credentials()
    config = os.environ.get("RS_MEMBER_ZENOH_CONFIG") or None
    opts = ZenohOptions(mode="client", connect=(endpoint,), credentials=creds,
                        config_file=None if config is None else Path(config))
    try:
        session = open_session(opts, wait_s=1.0, name=f"member-{role}")
    except SessionError:
        print(json.dumps({"opened": False, "reason": diagnose_open_failure([endpoint], creds)}))
        return 3
    import zenoh

    with session:
        if role == "listen":
            seconds, keys = float(argv[2]), argv[3:]
            subs = [session.declare_subscriber(k, zenoh.handlers.FifoChannel(100000))
                    for k in keys]
            print(json.dumps({"ready": True}), flush=True)
            counts: Counter[str] = Counter()
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                got = False
                for sub in subs:
                    while (s := sub.try_recv()) is not None:
                        counts[f"{s.key_expr} {s.payload.to_bytes().decode()}"] += 1
                        got = True
                if not got:
                    time.sleep(0.01)
            print(json.dumps({"opened": True, "counts": dict(counts)}), flush=True)
        elif role == "publish":
            count, period = int(argv[2]), float(argv[3])
            pubs = [(session.declare_publisher(k), p.encode())
                    for k, p in (a.split("=", 1) for a in argv[4:])]
            time.sleep(0.3)  # let the router tell the publishers about subscribers
            for _ in range(count):
                for pub, payload in pubs:
                    pub.put(payload)
                time.sleep(period)
            time.sleep(0.2)
            print(json.dumps({"opened": True, "sent": count}), flush=True)
        elif role == "attack":
            seconds, swarm, victim = float(argv[2]), argv[3], int(argv[4])
            sent = 0
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                for key, payload in _hostile(swarm, victim, sent):
                    session.put(key, payload)
                sent += 1
                time.sleep(0.01)
            print(json.dumps({"opened": True, "sent": sent}), flush=True)
        else:
            raise SystemExit(f"unknown role {role!r}: use listen, publish or attack")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
