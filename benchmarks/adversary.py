"""A hostile client of a running swarm, written as an outsider would: only ``zenoh`` and
``msgpack``, no rigidswarm code (it learns the frame layout from what it hears).

``python benchmarks/adversary.py --connect tcp/127.0.0.1:7447 --swarm demo --attack NAME
--seconds 3`` runs one attack for SECONDS and prints one JSON line ``{"attack", "sent"}``:

- ``garbage``: random bytes on every key of the swarm (pos, weights, health, faults, ctl);
- ``forged-step``: the victim's latest real frame re-sent with step 10⁶ and seq 10⁹ (the frame
  that froze a link for ever when receivers kept only ``k >= latest``);
- ``forged-epoch``: position frames claiming epoch 10⁹, weights epoch 10⁹, and a copy of the
  current weights as the next epoch with every stress negated (a destabilising design);
- ``oversized``: 2 MiB position frames and 6 MiB weights;
- ``flood``: small garbage frames on every agent's position key and on weights, as fast as the
  client can put them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import msgpack
import zenoh

ATTACKS = ("garbage", "forged-step", "forged-epoch", "oversized", "flood")


def latest_frame(session: zenoh.Session, key: str, timeout: float = 3.0) -> dict | None:
    sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            s = sub.try_recv()
            if s is not None:
                return msgpack.unpackb(s.payload.to_bytes(), raw=False)
            time.sleep(0.01)
    finally:
        sub.undeclare()
    return None


def current_weights(session: zenoh.Session, key: str) -> dict | None:
    for reply in session.get(key, timeout=2.0):
        if reply.ok is not None:
            return msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
    return None


def attack(session: zenoh.Session, swarm: str, name: str, seconds: float, n: int,
           victim: int, rate: float) -> int:
    root = f"rs/{swarm}"
    pos = [f"{root}/pos/{i}" for i in range(n)]
    keys = [*pos, f"{root}/weights", f"{root}/faults", f"{root}/ctl",
            *(f"{root}/health/{i}" for i in range(n))]
    sent = 0
    end = time.monotonic() + seconds
    real = latest_frame(session, pos[victim]) if name in ("forged-step", "forged-epoch") else None
    weights = current_weights(session, f"{root}/weights") if name == "forged-epoch" else None
    while time.monotonic() < end:
        if name == "garbage":
            for key in keys:
                session.put(key, os.urandom(1 + sent % 200))
                sent += 1
        elif name == "forged-step" and real is not None:
            session.put(pos[victim], msgpack.packb({**real, "k": 10**6 + sent, "seq": 10**9 + sent}))
            sent += 1
        elif name == "forged-epoch" and real is not None:
            session.put(pos[victim], msgpack.packb({**real, "epoch": 10**9}))
            sent += 1
            if weights is not None:
                session.put(f"{root}/weights", msgpack.packb({**weights, "epoch": 10**9}))
                negated = [[i, j, -w] for i, j, w in weights["edges"]]
                session.put(f"{root}/weights", msgpack.packb(
                    {**weights, "epoch": weights["epoch"] + 1, "edges": negated}))
                sent += 2
        elif name == "oversized":
            session.put(pos[victim], msgpack.packb({"v": 1, "type": "pos", "pad": b"x" * 2**21}))
            session.put(f"{root}/weights", b"\x00" * (6 * 2**20))
            sent += 2
        elif name == "flood":
            for key in (*pos, f"{root}/weights"):
                session.put(key, b"\x81\xa1v\x01")
                sent += 1
            continue  # no pause: as fast as we can
        time.sleep(1.0 / rate)
    return sent


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--connect", required=True)
    p.add_argument("--swarm", required=True)
    p.add_argument("--attack", choices=ATTACKS, required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--agents", type=int, default=6, help="N: agent ids 0..N-1")
    p.add_argument("--victim", type=int, default=3)
    p.add_argument("--rate", type=float, default=100.0, help="Hz (all but flood)")
    p.add_argument("--user", default=None, help="user:password to log in with (trust on)")
    args = p.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    if args.user:
        user, _, password = args.user.partition(":")
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(json.dumps({"attack": args.attack, "opened": False, "reason": str(exc)}))
        return 3
    with session:
        sent = attack(session, args.swarm, args.attack, args.seconds, args.agents, args.victim,
                      args.rate)
    print(json.dumps({"attack": args.attack, "opened": True, "sent": sent}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
