"""The position frame codec, old against new in one process: warm CPU µs per frame.

- encode: `wire.messages.encode_position` (what agents used) against one
  `wire.messages.PositionEncoder` per sender;
- decode: the `PositionDecoder` of ``--reference-rev`` (its ``wire/messages.py`` loaded from git)
  against the current one; `Position.decode` (msgpack and the plain-frame checks) beside them.

Each case is one sender's stream of ``--frames`` async frames (seq and step growing by one per
frame, t the wall clock, a random 63-bit incarnation, dimension 1, 2 or 3); ``crossing`` starts
seq and step at 0, so the stream crosses the fixint, 0xcc and 0xcd widths (layouts re-learnt).
Every implementation runs the same stream, in turn, ``--repeats`` times; the figure is the least
thread CPU time of a pass less that of an empty pass, per frame. The machine is shared, so the
1-minute load average is recorded and the ratio new / old (same process, interleaved) is the
number to read. Both sides' bytes and messages are checked equal first.

    .venv/bin/python benchmarks/codec.py [--frames 2000] [--repeats 15] [--reference-rev 82e61f7]

Prints a table and writes benchmarks/results/codec.json.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
import types
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "codec.json"
REFERENCE_REV = "82e61f7"  # main before PositionEncoder / PositionLayout

from rigidswarm.wire.messages import (  # noqa: E402
    Position,
    PositionDecoder,
    PositionEncoder,
    encode_position,
)


def reference_messages(rev: str) -> types.ModuleType:
    """``wire/messages.py`` of ``rev`` as a module (it imports today's `rigidswarm.wire.codec`)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:wire/messages.py"],
                         capture_output=True, text=True, check=True).stdout
    mod = types.ModuleType(f"messages_{rev}")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, f"{rev}:wire/messages.py", "exec"), mod.__dict__)
    return mod


def stream(dim: int, first: int, frames: int, seed: int = 1) -> list[tuple]:
    """Argument tuples (id, seq, t, epoch, position, step, inc) of one sender's frames."""
    rng = random.Random(seed)
    inc, t0 = rng.getrandbits(63) or 1, time.time()
    return [(37, first + k, t0 + 0.05 * k, 2, tuple(rng.uniform(-10, 10) for _ in range(dim)),
             first + k, inc) for k in range(frames)]


def measure(cases: dict[str, Callable[[], None]], empty: Callable[[], None], frames: int,
            repeats: int) -> dict[str, float]:
    """Least thread CPU µs per frame of each case over ``repeats`` interleaved passes."""
    best = {name: float("inf") for name in (*cases, "")}
    for _ in range(repeats):
        for name, f in (*cases.items(), ("", empty)):
            t = time.thread_time_ns()
            f()
            best[name] = min(best[name], time.thread_time_ns() - t)
    return {name: (best[name] - best[""]) / frames / 1e3 for name in cases}


def bench(dim: int, first: int, frames: int, repeats: int, ref: types.ModuleType) -> dict:
    args = stream(dim, first, frames)
    old = [encode_position(i, s, t, e, p, k, None, c) for i, s, t, e, p, k, c in args]
    enc = PositionEncoder()
    assert [enc.encode(*a) for a in args] == old, "PositionEncoder differs from encode_position"
    new_dec, old_dec = PositionDecoder(), ref.PositionDecoder()
    for f in old:
        m, r = new_dec.decode(f, 100, dim), old_dec.decode(f, 100, dim)
        assert m == Position.decode(f, 100, dim) and (m.seq, m.position) == (r.seq, r.position)

    def encode_old() -> None:
        for i, s, t, e, p, k, c in args:
            encode_position(i, s, t, e, p, k, None, c)

    def encode_new() -> None:
        e_ = PositionEncoder().encode  # a fresh sender: its first frame is learnt in the pass
        for i, s, t, e, p, k, c in args:
            e_(i, s, t, e, p, k, c)

    def empty_args() -> None:
        for _i, _s, _t, _e, _p, _k, _c in args:
            pass

    def decoder(make: Callable[[], object]) -> Callable[[], None]:
        def run() -> None:
            d = make().decode  # type: ignore[attr-defined]
            for f in old:
                d(f, 100, dim)
        return run

    def decode_msgpack() -> None:
        for f in old:
            Position.decode(f, 100, dim)

    def empty_frames() -> None:
        for _f in old:
            pass

    enc_us = measure({"old": encode_old, "new": encode_new}, empty_args, frames, repeats)
    dec_us = measure({"old": decoder(ref.PositionDecoder), "new": decoder(PositionDecoder),
                      "msgpack": decode_msgpack}, empty_frames, frames, repeats)
    return {"dim": dim, "first_seq": first, "frames": frames, "frame_bytes": len(old[-1]),
            "encode_old_us": enc_us["old"], "encode_new_us": enc_us["new"],
            "encode_ratio": enc_us["new"] / enc_us["old"],
            "decode_old_us": dec_us["old"], "decode_new_us": dec_us["new"],
            "decode_msgpack_us": dec_us["msgpack"], "decode_ratio": dec_us["new"] / dec_us["old"]}


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000, help="frames per stream (default 2000)")
    ap.add_argument("--repeats", type=int, default=15, help="passes per implementation (default 15)")
    ap.add_argument("--reference-rev", default=REFERENCE_REV,
                    help=f"git revision of the old PositionDecoder (default {REFERENCE_REV})")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    if a.frames < 1 or a.repeats < 1:
        ap.error("--frames and --repeats must be at least 1")
    ref = reference_messages(a.reference_rev)
    load_before = os.getloadavg()
    cases = [("dim 1", 1, 1000), ("dim 2", 2, 1000), ("dim 3", 3, 1000), ("dim 2 crossing", 2, 0)]
    rows = []
    print(f"warm thread CPU µs per frame, {a.frames} frames x {a.repeats} passes "
          f"(1-min load {load_before[0]:.1f})")
    print(f"{'case':16} {'enc old':>8} {'enc new':>8} {'ratio':>6} {'dec old':>8} {'dec new':>8} "
          f"{'ratio':>6} {'msgpack':>8}")
    for name, dim, first in cases:
        r = {"case": name, **bench(dim, first, a.frames, a.repeats, ref)}
        rows.append(r)
        print(f"{name:16} {r['encode_old_us']:8.2f} {r['encode_new_us']:8.2f} {r['encode_ratio']:6.2f} "
              f"{r['decode_old_us']:8.2f} {r['decode_new_us']:8.2f} {r['decode_ratio']:6.2f} "
              f"{r['decode_msgpack_us']:8.2f}")
    out = {"reference_rev": a.reference_rev, "python": sys.version.split()[0],
           "frames": a.frames, "repeats": a.repeats, "loadavg_before": list(load_before),
           "loadavg_after": list(os.getloadavg()), "rows": rows}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
