"""A bare Zenoh client process for the trust tests: ``python -m tests.zenoh_member ROLE ...``.

Credentials come from the environment only (``RIGIDSWARM_CREDENTIALS`` = a file), as in the
real processes. Prints one JSON line on stdout and exits:

- ``listen ENDPOINT SECONDS KEY...``: subscribe to each KEY, count samples per (key, payload),
  print ``{"opened": true, "counts": {"<key> <payload>": n}}``;
- ``publish ENDPOINT COUNT PERIOD KEY=PAYLOAD...``: put each PAYLOAD on its KEY COUNT times,
  print ``{"opened": true, "sent": COUNT}``.

When the session cannot be opened it prints ``{"opened": false, "reason": ...}`` (the reason
from `wire.trust.diagnose_open_failure`) and exits 3.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter

from wire.session import SessionError, ZenohOptions, open_session
from wire.trust import diagnose_open_failure, load_credentials


def main(argv: list[str]) -> int:
    role, endpoint = argv[0], argv[1]
    creds = load_credentials()
    opts = ZenohOptions(mode="client", connect=(endpoint,), credentials=creds)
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
        else:
            raise SystemExit(f"unknown role {role!r}: use listen or publish")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
