"""The message types of the rigidswarm wire protocol (schema `wire.codec.SCHEMA_VERSION`).

Every type is a small frozen dataclass with ``encode() -> bytes`` and a ``decode(data, ...)``
classmethod that validates (types, sizes, finite numbers, agent ids within the swarm) and raises
`wire.codec.WireError` with a reason. Positions are float64 on the wire.

- `Position`  (``pos/<i>``): agent i's state z_i at step ``step``; in sync mode also the state at
  step−1 (``prev``) so that a neighbour one step behind can still complete its step when the
  earlier frame was lost (neighbours in lockstep are never more than one step apart). ``inc``
  (incarnation, random per process start) and ``seq`` order a sender's frames
  (`wire.ordering`), so a restarted sender is heard at once and no forged frame poisons it.
- `Weights`   (``weights``): one epoch of the design: N, D, edges (i, j, ω_ij), leaders, the
  target configuration P, optional maneuver / gain / dt, and ``switch_step`` (sync mode: the
  step boundary at which agents switch to this epoch; None = at their next step boundary).
- `DesignRequest` / `DesignReply` (``design`` queryable): configuration + method + parameters →
  a StressDesign as a dict (``StressDesign.to_dict()``) or an error text.
- `Health`    (``health/<i>``): per-neighbour link health and the agent's drop counters.
- `Fault`     (``faults``): link faults — cut, restore, loss probability, bursts — seeded.
- `Control`   (``ctl``): swarm-wide commands (``stop``).
- `EvidenceReport` (``evidence/<i>``): agent i reports a neighbour's step as a lie, with the
  frames as evidence (`model.verify.Evidence`); the designer re-checks it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rigidswarm.wire.codec import (
    MAX_AGENTS,
    MAX_COORD,
    MAX_DIM,
    MAX_RATE,
    MAX_TIME,
    MAX_WEIGHT,
    WireError,
    as_agent,
    as_bool,
    as_bounded,
    as_float,
    as_int,
    as_list,
    as_matrix,
    as_pairs,
    as_plain,
    as_str,
    as_vector,
    pack,
    seq_of_floats,
    unpack,
)
from rigidswarm.wire.codec import field as get
from rigidswarm.wire.edges import Edge, normalise_edge
from rigidswarm.wire.inputs import MAX_INPUTS, StepInputs
from rigidswarm.wire.keys import last_id
from rigidswarm.wire.ordering import MAX_COUNTER

MAX_EDGES = 65536
MAX_POS_BYTES = 1024
MAX_HEALTH_BYTES = 256 * 1024
MAX_SMALL_BYTES = 64 * 1024



def sender_of(key: object) -> int:
    """The agent id in the key a ``pos`` or ``health`` frame arrived on (`keys.last_id`); a key
    that names no agent (a role, ``pos/05``) is a WireError ``key_mismatch``.

    >>> sender_of("rs/demo/pos/5")
    5
    """
    i = last_id(str(key))
    if i is None:
        raise WireError("key_mismatch", f"{key} is no agent's key (ids without leading zeros)")
    return i


@dataclass(frozen=True)
class Position:
    id: int
    seq: int  # per-sender publication counter (resends of one step get new seqs)
    t: float  # sender's wall clock at publication (time.time(), s): receipt delay (agent.clocks)
    epoch: int  # weights epoch the sender runs
    position: tuple[float, ...]
    step: int  # sync: the step k of ``position``; async: the sender's tick count
    prev: tuple[float, ...] | None = None  # sync: the sender's state at step − 1
    inc: int = 0  # the sender's incarnation: random, drawn at each process start (0: unknown)
    inputs: StepInputs | None = None  # what the step to ``position`` used (`wire.inputs`)
    velocity: tuple[float, ...] | None = None  # a body's velocity (D, position units/s)
    prev_velocity: tuple[float, ...] | None = None  # sync, with ``prev``: its velocity
    attitude: tuple[float, ...] | None = None  # a body's unit quaternion (w, x, y, z)

    KIND: ClassVar[str] = "pos"

    def encode(self) -> bytes:
        return encode_position(self.id, self.seq, self.t, self.epoch, self.position, self.step,
                               self.prev, self.inc, self.inputs, self.velocity,
                               self.prev_velocity, self.attitude)

    @classmethod
    def decode(
        cls, data: bytes, n_agents: int | None = None, dim: int | None = None,
        key_id: int | None = None,
    ) -> Position:
        """Validate a position frame; ``key_id`` is the id in the key it arrived on (a frame
        whose payload id differs is rejected with reason ``key_mismatch``)."""
        b = unpack(data, cls.KIND, MAX_POS_BYTES)
        return _plain_position(b, n_agents, dim, key_id) or cls.from_fields(b, n_agents, dim, key_id)

    @classmethod
    def from_fields(
        cls, b: Mapping[str, Any], n_agents: int | None = None, dim: int | None = None,
        key_id: int | None = None,
    ) -> Position:
        """`decode` after `unpack`: every field through its validator (the reference; the
        reason of a rejection is the first field that fails)."""
        i = as_agent(get(b, "id"), "id", n_agents)
        if key_id is not None and i != key_id:
            raise WireError("key_mismatch", f"payload id {i} arrived on key of agent {key_id}")
        pp, inputs = get(b, "pp", None), get(b, "in", None)
        position = as_vector(get(b, "p"), "position", dim)
        vel, pvel, att = get(b, "vel", None), get(b, "pvel", None), get(b, "att", None)
        if pvel is not None and pp is None:
            raise WireError("schema", "pvel (the velocity at step k − 1) without pp")
        return cls(
            id=i,
            seq=as_int(get(b, "seq"), "seq", 0, MAX_COUNTER),
            t=as_bounded(get(b, "t"), "t", MAX_TIME),
            epoch=as_int(get(b, "epoch"), "epoch", 0, MAX_COUNTER),
            position=position,
            step=as_int(get(b, "k"), "step", 0, MAX_COUNTER),
            prev=None if pp is None else as_vector(pp, "prev", dim),
            inc=as_int(get(b, "inc", 0), "inc", 0, MAX_COUNTER),
            inputs=None if inputs is None else StepInputs.from_wire(inputs, n_agents),
            velocity=None if vel is None else as_vector(vel, "velocity", len(position)),
            prev_velocity=None if pvel is None else as_vector(pvel, "prev_velocity",
                                                              len(position)),
            attitude=None if att is None else as_attitude(att),
        )


ATTITUDE_TOLERANCE = 1e-6  # |‖q‖ − 1| allowed of an attitude quaternion on the wire


def as_attitude(value: Any) -> tuple[float, ...]:
    """A unit quaternion (w, x, y, z): four finite floats of norm 1 within
    `ATTITUDE_TOLERANCE` (else ``schema``, or ``non_finite``).

    >>> as_attitude([1.0, 0.0, 0.0, 0.0])
    (1.0, 0.0, 0.0, 0.0)
    """
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise WireError("schema", f"att must be 4 numbers (w, x, y, z), got {value!r:.60}")
    q = tuple(as_float(v, f"att[{k}]") for k, v in enumerate(value))
    if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > ATTITUDE_TOLERANCE:
        raise WireError("schema", f"att {q} is not a unit quaternion")
    return q


def encode_position(
    id: int, seq: int, t: float, epoch: int, position: Sequence[float], step: int,
    prev: Sequence[float] | None = None, inc: int = 0, inputs: StepInputs | None = None,
    velocity: Sequence[float] | None = None, prev_velocity: Sequence[float] | None = None,
    attitude: Sequence[float] | None = None,
) -> bytes:
    """The frame of ``Position(id, seq, t, epoch, position, step, prev, inc, inputs, velocity,
    prev_velocity, attitude)``, without building the message first: an agent sends one every
    tick (`Position.encode` calls this). The optional fields are left out when None.

    >>> Position.decode(encode_position(3, 17, 1.5, 0, (0.5, -1.0), 40, inc=9))  # doctest: +ELLIPSIS
    Position(id=3, seq=17, t=1.5, epoch=0, position=(0.5, -1.0), step=40, prev=None, inc=9, ...)
    >>> Position.decode(encode_position(3, 17, 1.5, 0, (0.5, -1.0), 40, velocity=(0.1, 0.0))).velocity
    (0.1, 0.0)
    """
    body: dict[str, Any] = {"id": id, "seq": seq, "t": float(t), "epoch": epoch,
                            "p": seq_of_floats(position), "k": step, "inc": inc}
    if inputs is not None:
        body["in"] = inputs.to_wire()
    for key, value in (("pp", prev), ("vel", velocity), ("pvel", prev_velocity),
                       ("att", attitude)):
        if value is not None:
            body[key] = seq_of_floats(value)
    return pack(Position.KIND, body)


def _checked_position(i: int, seq: int, t: float, epoch: int, p: tuple[float, ...], k: int,
                      inc: int, inputs: StepInputs | None = None) -> Position:
    """``Position(i, seq, t, epoch, p, k, None, inc, inputs)`` from fields already checked, without
    the frozen dataclass's ``__init__`` (one ``object.__setattr__`` per field, half the cost of
    a decode): the instance is the same, still frozen."""
    m = object.__new__(Position)
    m.__dict__.update(id=i, seq=seq, t=t, epoch=epoch, position=p, step=k, prev=None, inc=inc,
                      inputs=inputs, velocity=None, prev_velocity=None, attitude=None)
    return m


def _plain_position(
    b: Mapping[str, Any], n_agents: int | None, dim: int | None, key_id: int | None,
) -> Position | None:
    """The frame as `Position.encode` writes it (exact int and float types, in range and bounds,
    an async frame without ``pp``, its ``in`` as `StepInputs.plain` takes it), in one pass and
    no calls per field; None for anything else, which `Position.from_fields` then accepts or
    rejects with its reason. An agent decodes ~100 frames a second and this is most of its
    decoding cost (tests prove the two agree)."""
    get = b.get
    i, seq, t, epoch, p, k, inc = get("id"), get("seq"), get("t"), get("epoch"), get("p"), \
        get("k"), get("inc")
    if not (type(i) is int and 0 <= i < MAX_AGENTS and (n_agents is None or i < n_agents)
            and (key_id is None or i == key_id)
            and type(seq) is int and 0 <= seq <= MAX_COUNTER
            and type(epoch) is int and 0 <= epoch <= MAX_COUNTER
            and type(k) is int and 0 <= k <= MAX_COUNTER
            and type(inc) is int and 0 <= inc <= MAX_COUNTER
            and type(t) is float and -MAX_TIME <= t <= MAX_TIME
            and len(b) == 9 + ("in" in b)  # v, type, the 7 fields (, in): no pp, vel, pvel, att
            and type(p) is list and 0 < len(p) <= MAX_DIM and (dim is None or len(p) == dim)):
        return None
    for v in p:
        if type(v) is not float or not -MAX_COORD <= v <= MAX_COORD:  # NaN fails too
            return None
    inputs = get("in")
    if inputs is None:
        return _checked_position(i, seq, t, epoch, tuple(p), k, inc)
    plain = StepInputs.plain(inputs, n_agents)
    return None if plain is None else _checked_position(i, seq, t, epoch, tuple(p), k, inc, plain)


# msgpack's shortest form of an int 0 ≤ n ≤ MAX_COUNTER, by width: (smallest, largest, type
# byte, struct code); a fixint has no type byte (the value is the byte). The fixint and 0xcf
# codes are signed, so that a byte ≥ 0x80 where a fixint goes, or a counter > MAX_COUNTER,
# reads as a negative value.
_UINT_WIDTHS = ((0, 0x7F, b"", "b"), (0x80, 0xFF, b"\xcc", "B"), (0x100, 0xFFFF, b"\xcd", "H"),
                (0x10000, 0xFFFFFFFF, b"\xce", "I"), (2**32, MAX_COUNTER, b"\xcf", "q"))
_FLOAT = (b"\xcb", "d")


@dataclass(frozen=True)
class PositionLayout:
    """The bytes of an async position frame (`encode_position` without ``prev``) of dimension
    ``dim`` whose ints have given msgpack widths: what `PositionEncoder` writes and
    `PositionDecoder` reads with one ``struct`` call.

    msgpack writes an int n ≥ 0 in its shortest form: a fixint (n ≤ 0x7F, the byte itself) or a
    type byte 0xcc / 0xcd / 0xce / 0xcf and n in 1 / 2 / 4 / 8 bytes, big-endian; a float as 0xcb
    and 8 bytes. While each int stays within its width, every byte that is not a value (map
    header, keys, type bytes) is the same, so a frame is ``frame.pack(gap₀, v₀, gap₁, v₁, …)``
    over the values v = (id, seq, t, epoch, p₁ … p_D, k, inc).

    >>> lay, args = PositionLayout.of_frame((3, 17, 1.5, 0, 0.5, -1.0, 40, 9),
    ...                                     encode_position(3, 17, 1.5, 0, (0.5, -1.0), 40, inc=9))
    >>> lay.dim, lay.bounds[:4], lay.values.unpack(lay.frame.pack(*args))
    (2, (0, 127, 0, 127), (3, 17, 1.5, 0, 0.5, -1.0, 40, 9))
    """

    dim: int
    gaps: tuple[bytes, ...]  # the fixed bytes before each value
    bounds: tuple[int, ...]  # smallest, largest of each int's width: id, seq, epoch, k, inc
    frame: struct.Struct  # gaps as ``s`` fields between the values
    values: struct.Struct  # the values alone, the gaps skipped as pad bytes
    gap_mask: int  # the frame as a big-endian int: 1-bits over the gaps
    gap_bits: int  # what the gaps hold

    @classmethod
    def of(cls, id: int, seq: int, epoch: int, dim: int, step: int, inc: int) -> PositionLayout | None:
        """The layout of these ints' widths; None unless each is an int in 0 … MAX_COUNTER and
        0 < dim < 16 (a fixarray)."""
        ints = (id, seq, epoch, step, inc)
        if not 0 < dim < 16 or not all(type(n) is int and 0 <= n <= MAX_COUNTER for n in ints):
            return None
        widths = [next(w for w in _UINT_WIDTHS if n <= w[1]) for n in ints]
        w_id, w_seq, w_epoch, w_k, w_inc = (w[2:] for w in widths)
        head = b"\x89" + pack(Position.KIND, {})[1:]  # a map of 9: v, type, then the fields
        keys = (head + b"\xa2id", b"\xa3seq", b"\xa1t", b"\xa5epoch", b"\xa1p" + bytes((0x90 | dim,)),
                *(b"",) * (dim - 1), b"\xa1k", b"\xa3inc")
        tags = (w_id, w_seq, _FLOAT, w_epoch, *(_FLOAT,) * dim, w_k, w_inc)
        fields = [(key + tag, code, bytes(struct.calcsize(code)))  # gap, code, the value zeroed
                  for key, (tag, code) in zip(keys, tags, strict=True)]
        return cls(
            dim=dim, gaps=tuple(g for g, _, _ in fields), bounds=tuple(b for w in widths for b in w[:2]),
            frame=struct.Struct(">" + "".join(f"{len(g)}s{c}" for g, c, _ in fields)),
            values=struct.Struct(">" + "".join(f"{len(g)}x{c}" for g, c, _ in fields)),
            gap_mask=int.from_bytes(b"".join(b"\xff" * len(g) + z for g, _, z in fields), "big"),
            gap_bits=int.from_bytes(b"".join(g + z for g, _, z in fields), "big"))

    @classmethod
    def of_frame(cls, values: Sequence[Any], data: bytes) -> tuple[PositionLayout, list[Any]] | None:
        """The layout of ``values`` (id, seq, t, epoch, p₁ … p_D, k, inc) and ``frame.pack``'s
        arguments for them (each gap, then its value), if they pack into exactly ``data``."""
        lay = cls.of(values[0], values[1], values[3], len(values) - 6, values[-2], values[-1])
        if lay is None:
            return None
        args = [x for pair in zip(lay.gaps, values, strict=True) for x in pair]
        try:
            return (lay, args) if lay.frame.pack(*args) == data else None
        except struct.error:  # a value its code cannot pack (a float where an int goes)
            return None


class PositionEncoder:
    """`encode_position` for the async frames of one sender, with one ``struct.pack``.

    Successive frames of a sender differ only in their values while its ints keep their msgpack
    widths (`PositionLayout`), so the encoder keeps the last frame's layout and packs the next
    frame into it if each int is within its width and the dimension is the same. Anything else
    (the first frame, seq passing 0x7F or 0xFF, a wider epoch) is encoded by `encode_position`,
    and its layout is learnt. The bytes are always those of `encode_position` (tests prove it)
    for ints given as ``int`` (a bool is msgpack's true or false) and floats as anything
    ``struct`` packs as a double.

    >>> e = PositionEncoder()
    >>> e.encode(3, 17, 1.5, 0, (0.5, -1.0), 40, 9) == e.encode(3, 17, 1.5, 0, (0.5, -1.0), 40, 9) \\
    ...     == encode_position(3, 17, 1.5, 0, (0.5, -1.0), 40, inc=9)
    True
    """

    def __init__(self) -> None:
        self._layout: PositionLayout | None = None
        self._args: list[Any] = []  # frame.pack's arguments: the gaps and the last frame's values

    def encode(self, id: int, seq: int, t: float, epoch: int, position: Sequence[float], step: int,
               inc: int = 0) -> bytes:
        lay = self._layout
        if lay is not None and len(position) == lay.dim:
            lo_i, hi_i, lo_s, hi_s, lo_e, hi_e, lo_k, hi_k, lo_c, hi_c = lay.bounds
            if (lo_i <= id <= hi_i and lo_s <= seq <= hi_s and lo_e <= epoch <= hi_e
                    and lo_k <= step <= hi_k and lo_c <= inc <= hi_c):
                a = self._args
                a[1], a[3], a[5], a[7], a[-3], a[-1] = id, seq, t, epoch, step, inc
                a[9:-4:2] = position
                try:
                    return lay.frame.pack(*a)
                except struct.error:  # a float where an int goes, or a str that float() takes
                    pass
        data = encode_position(id, seq, t, epoch, position, step, None, inc)
        learnt = PositionLayout.of_frame((id, seq, t, epoch, *position, step, inc), data)
        self._layout, self._args = learnt or (None, [])
        return data


class PositionDecoder:
    """`Position.decode` for the frames of one sender, without msgpack on the frames it sends
    alike. An agent decodes a frame from each neighbour every tick, and msgpack's map (plus
    checking it) was ~15 % of the agent's CPU (docs/scale.md).

    After a frame the decoder keeps its `PositionLayout`. A frame of that length whose gaps
    are exactly those bytes (one mask of the frame read as an int) is read with one
    ``unpack``, and its values get the checks of the plain-frame path that their struct codes
    leave open: a fixint ≥ 0x80 (not a fixint) and a counter > MAX_COUNTER read as negative
    (one test of the ints OR-ed), ids < MAX_AGENTS and ``n_agents``, finite floats (their sum
    is finite only if each is; an overflow only takes the slow path) within their bounds
    (MAX_TIME, MAX_COORD: min and max of finite values) and the dimension.
    Anything else (another layout, a ``prev``, a failed check) goes to `Position.decode`,
    which also gives the reason of a rejection, and the layout of what it decodes is learnt.
    Tests prove both give the same.

    >>> frame = Position(3, 17, 1.5, 0, (0.5, -1.0), 40, inc=9).encode()
    >>> d = PositionDecoder()
    >>> d.decode(frame) == d.decode(frame) == Position.decode(frame)
    True
    """

    def __init__(self) -> None:
        self._layout: PositionLayout | None = None

    def decode(self, data: bytes, n_agents: int | None = None, dim: int | None = None) -> Position:
        lay = self._layout
        if (lay is not None and len(data) == lay.frame.size
                and int.from_bytes(data, "big") & lay.gap_mask == lay.gap_bits):
            v = lay.values.unpack(data)
            i, t, p = v[0], v[2], v[4:-2]
            if ((i | v[1] | v[3] | v[-2] | v[-1]) >= 0 and i < MAX_AGENTS
                    and (n_agents is None or i < n_agents) and (dim is None or dim == lay.dim)
                    and math.isfinite(sum(p, t)) and -MAX_TIME <= t <= MAX_TIME
                    and min(p) >= -MAX_COORD and max(p) <= MAX_COORD):
                return _checked_position(i, v[1], t, v[3], p, v[-2], v[-1])
        m = Position.decode(data, n_agents, dim)
        plain = m.prev is None and m.inputs is None and m.velocity is None and m.attitude is None
        learnt = None if not plain else PositionLayout.of_frame(  # sync, body frames: msgpack
            (m.id, m.seq, m.t, m.epoch, *m.position, m.step, m.inc), data)
        self._layout = learnt and learnt[0]
        return m


@dataclass(frozen=True)
class Weights:
    epoch: int
    n: int
    dim: int
    edges: tuple[tuple[int, int, float], ...]  # (i, j, ω_ij), i < j, each link once
    leaders: tuple[int, ...]
    positions: tuple[tuple[float, ...], ...]  # target configuration P, (N, D)
    maneuver: dict[str, Any] | None = None  # model.maneuver.Maneuver.to_dict()
    gain: float | None = None  # None: the agent's own --gain
    dt: float | None = None  # None: the agent's own --dt
    switch_step: int | None = None  # sync mode: switch at this step boundary (None: next one)
    t_start: float | None = None  # wall-clock origin of maneuver time (None: agent's own start)
    name: str = ""
    method: str = ""
    isolated: tuple[int, ...] = ()  # agents designed out as liars (a resumed designer keeps them out)

    KIND: ClassVar[str] = "weights"

    @property
    def members(self) -> tuple[int, ...]:
        """The agents taking part in the epoch: the ends of its links and its leaders (an agent
        gone, designed out or isolated has no link; its row of Ω is zero)."""
        return tuple(sorted({int(v) for e in self.edges for v in e[:2]} | set(self.leaders)))

    def neighbours(self, i: int) -> dict[int, float]:
        """N_i with ω_ij: the row of Ω an agent needs (off-diagonal entries only)."""
        out: dict[int, float] = {}
        for a, b, w in self.edges:
            if a == i:
                out[b] = out.get(b, 0.0) + w
            elif b == i:
                out[a] = out.get(a, 0.0) + w
        return out

    def encode(self) -> bytes:
        return pack(self.KIND, {
            "epoch": self.epoch, "n": self.n, "dim": self.dim,
            "edges": [[int(i), int(j), float(w)] for i, j, w in self.edges],
            "leaders": list(self.leaders),
            "P": [seq_of_floats(p) for p in self.positions],
            "maneuver": self.maneuver, "gain": self.gain, "dt": self.dt,
            "switch_step": self.switch_step, "t_start": self.t_start,
            "name": self.name, "method": self.method, "isolated": list(self.isolated),
        })

    @classmethod
    def decode(cls, data: bytes, n_agents: int | None = None) -> Weights:
        b = unpack(data, cls.KIND)
        n = as_int(get(b, "n"), "n", 1, MAX_AGENTS)
        if n_agents is not None and n != n_agents:
            raise WireError("id_range", f"weights for N = {n}, this swarm has N = {n_agents}")
        dim = as_int(get(b, "dim"), "dim", 1, MAX_DIM)
        edges, seen = [], set()
        for k, e in enumerate(as_list(get(b, "edges"), "edges", MAX_EDGES)):
            e = as_list(e, f"edges[{k}]", 3)
            if len(e) != 3:
                raise WireError("schema", f"edges[{k}] must be [i, j, w]")
            i, j = as_agent(e[0], f"edges[{k}].i", n), as_agent(e[1], f"edges[{k}].j", n)
            if i == j or normalise_edge(i, j) in seen:
                raise WireError("schema", f"edges[{k}] = ({i}, {j}) is a self-loop or a duplicate")
            seen.add(normalise_edge(i, j))
            edges.append((min(i, j), max(i, j), as_bounded(e[2], f"edges[{k}].w", MAX_WEIGHT)))
        leaders = tuple(as_agent(v, "leaders", n) for v in as_list(get(b, "leaders"), "leaders", n))
        if len(set(leaders)) != len(leaders):
            raise WireError("schema", f"leaders {leaders} has duplicates")
        man = as_plain(get(b, "maneuver", None), "maneuver")
        if man is not None and not isinstance(man, dict):
            raise WireError("schema", "maneuver must be a map (Maneuver.to_dict())")
        gain, dt, sw, t0 = (get(b, k, None) for k in ("gain", "dt", "switch_step", "t_start"))
        return cls(
            epoch=as_int(get(b, "epoch"), "epoch", 0, MAX_COUNTER), n=n, dim=dim, edges=tuple(edges),
            leaders=leaders, positions=as_matrix(get(b, "P"), "P", n, dim), maneuver=man,
            gain=None if gain is None else as_bounded(gain, "gain", MAX_RATE, 0.0),
            dt=None if dt is None else as_bounded(dt, "dt", MAX_RATE, 0.0),
            switch_step=None if sw is None else as_int(sw, "switch_step"),
            t_start=None if t0 is None else as_bounded(t0, "t_start", MAX_TIME),
            name=as_str(get(b, "name", ""), "name"), method=as_str(get(b, "method", ""), "method"),
            isolated=tuple(sorted({as_agent(v, "isolated", n)
                                   for v in as_list(get(b, "isolated", []), "isolated", n)})),
        )

    @classmethod
    def from_design_dict(cls, design: Mapping[str, Any], epoch: int = 0, **extra: Any) -> Weights:
        """Weights from a StressDesign dict (``StressDesign.to_dict()`` / a design JSON file);
        ``extra`` sets maneuver, gain, dt, switch_step, t_start."""
        form = design["formation"]
        positions = tuple(tuple(float(x) for x in p) for p in form["positions"])
        return cls(
            epoch=epoch, n=len(positions), dim=len(positions[0]),
            edges=tuple((int(i), int(j), float(w)) for i, j, w in design["edges"]),
            leaders=tuple(int(v) for v in form.get("leaders", ())), positions=positions,
            name=str(form.get("name", "")), method=str(design.get("method", "")), **extra,
        )


@dataclass(frozen=True)
class DesignRequest:
    """Ask the designer for a stress design of ``positions`` (N, D) with ``method`` and
    ``params`` (e.g. {"alpha": 0.5, "gamma": 0.1}); ``excluded`` links must not be used (a
    failed link), ``candidates`` restrict the graph (None: complete graph). With ``publish``
    the designer also publishes the result as the next `Weights` epoch."""

    request_id: str
    positions: tuple[tuple[float, ...], ...]
    leaders: tuple[int, ...] = ()
    method: str = "p1"
    params: dict[str, Any] = field(default_factory=dict)
    excluded: tuple[Edge, ...] = ()
    candidates: tuple[Edge, ...] | None = None
    name: str = ""
    publish: bool = False

    KIND: ClassVar[str] = "design_request"

    def encode(self) -> bytes:
        return pack(self.KIND, {
            "request_id": self.request_id,
            "P": [seq_of_floats(p) for p in self.positions],
            "leaders": list(self.leaders), "method": self.method, "params": self.params,
            "excluded": [list(e) for e in self.excluded],
            "candidates": None if self.candidates is None else [list(e) for e in self.candidates],
            "name": self.name, "publish": self.publish,
        })

    @classmethod
    def decode(cls, data: bytes) -> DesignRequest:
        b = unpack(data, cls.KIND)
        rows = as_list(get(b, "P"), "P", MAX_AGENTS)
        positions = as_matrix(rows, "P", len(rows))
        n = len(positions)
        params = as_plain(get(b, "params", {}), "params")
        if not isinstance(params, dict):
            raise WireError("schema", "params must be a map")
        cand = get(b, "candidates", None)
        return cls(
            request_id=as_str(get(b, "request_id"), "request_id"), positions=positions,
            leaders=tuple(as_agent(v, "leaders", n) for v in as_list(get(b, "leaders", []),
                                                                     "leaders", n)),
            method=as_str(get(b, "method", "p1"), "method"), params=params,
            excluded=as_pairs(get(b, "excluded", []), "excluded", n, MAX_EDGES),
            candidates=None if cand is None else as_pairs(cand, "candidates", n, MAX_EDGES),
            name=as_str(get(b, "name", ""), "name"),
            publish=as_bool(get(b, "publish", False), "publish"),
        )


@dataclass(frozen=True)
class DesignReply:
    request_id: str
    ok: bool
    design: dict[str, Any] | None = None  # StressDesign.to_dict()
    error: str = ""
    epoch: int | None = None  # the weights epoch it was published as (publish=True)

    KIND: ClassVar[str] = "design_reply"

    def encode(self) -> bytes:
        return pack(self.KIND, {"request_id": self.request_id, "ok": self.ok,
                                "design": self.design, "error": self.error, "epoch": self.epoch})

    @classmethod
    def decode(cls, data: bytes) -> DesignReply:
        b = unpack(data, cls.KIND)
        design = as_plain(get(b, "design", None), "design")
        ok = as_bool(get(b, "ok"), "ok")
        if ok and not isinstance(design, dict):
            raise WireError("schema", "a successful design reply needs a design map")
        epoch = get(b, "epoch", None)
        return cls(request_id=as_str(get(b, "request_id"), "request_id"), ok=ok,
                   design=design if isinstance(design, dict) else None,
                   error=as_str(get(b, "error", ""), "error", 4096),
                   epoch=None if epoch is None else as_int(epoch, "epoch"))


@dataclass(frozen=True)
class LinkHealth:
    """Receiver-side health of the link j → i."""

    neighbour: int
    age_s: float | None  # time since the last accepted sample (None: nothing yet)
    received: int  # samples accepted
    expected: int  # samples the sender's rate implies (sync: steps; async: ticks at its rate)
    dropped: int  # samples from j dropped (faults, validation, stale)
    stale: bool


@dataclass(frozen=True)
class Health:
    id: int
    seq: int
    t: float
    epoch: int
    step: int
    mode: str
    position: tuple[float, ...]
    links: tuple[LinkHealth, ...]
    drops: dict[str, int]  # per reason, over all keys the agent listens to
    ticks: int
    late_ticks: int
    t_start: float | None = None  # async: wall-clock origin of its maneuver time (None: unknown)
    inc: int = 0  # the sender's incarnation, as in its pos frames (0: unknown)

    KIND: ClassVar[str] = "health"

    @property
    def stale(self) -> tuple[int, ...]:
        return tuple(h.neighbour for h in self.links if h.stale)

    def encode(self) -> bytes:
        return pack(self.KIND, {
            "id": self.id, "seq": self.seq, "t": float(self.t), "epoch": self.epoch,
            "k": self.step, "mode": self.mode, "p": seq_of_floats(self.position),
            "links": [[h.neighbour, h.age_s, h.received, h.expected, h.dropped, h.stale]
                      for h in self.links],
            "drops": dict(self.drops), "ticks": self.ticks, "late": self.late_ticks,
            "t0": self.t_start, "inc": self.inc,
        })

    @classmethod
    def decode(cls, data: bytes, n_agents: int | None = None, key_id: int | None = None,
               dim: int | None = None) -> Health:
        """Validate a health report; ``dim``: the swarm's D (a position of another length is
        rejected with reason ``dimension``)."""
        b = unpack(data, cls.KIND, MAX_HEALTH_BYTES)
        i = as_agent(get(b, "id"), "id", n_agents)
        if key_id is not None and i != key_id:
            raise WireError("key_mismatch", f"payload id {i} arrived on key of agent {key_id}")
        links = []
        for k, row in enumerate(as_list(get(b, "links"), "links", MAX_AGENTS)):
            row = as_list(row, f"links[{k}]", 6)
            if len(row) != 6:
                raise WireError("schema", f"links[{k}] must have 6 fields")
            links.append(LinkHealth(
                neighbour=as_agent(row[0], f"links[{k}].neighbour", n_agents),
                age_s=None if row[1] is None else as_bounded(row[1], f"links[{k}].age_s", MAX_TIME, 0.0),
                received=as_int(row[2], "received"), expected=as_int(row[3], "expected"),
                dropped=as_int(row[4], "dropped"), stale=as_bool(row[5], "stale")))
        drops = get(b, "drops")
        if not isinstance(drops, dict) or len(drops) > 64:
            raise WireError("schema", "drops must be a map reason -> count")
        return cls(
            id=i, seq=as_int(get(b, "seq"), "seq"), t=as_bounded(get(b, "t"), "t", MAX_TIME),
            epoch=as_int(get(b, "epoch"), "epoch"), step=as_int(get(b, "k"), "step"),
            mode=as_str(get(b, "mode"), "mode", 16), position=as_vector(get(b, "p"), "position", dim),
            links=tuple(links),
            drops={as_str(k, "drops key", 32): as_int(v, "drops") for k, v in drops.items()},
            ticks=as_int(get(b, "ticks"), "ticks"), late_ticks=as_int(get(b, "late"), "late"),
            t_start=None if (t0 := get(b, "t0", None)) is None else as_bounded(t0, "t0", MAX_TIME),
            inc=as_int(get(b, "inc", 0), "inc", 0, MAX_COUNTER))


FAULT_ACTIONS = ("cut", "restore", "loss", "burst", "delay", "clear")
MAX_DELAY_MS = 60_000.0  # a held frame is released at most this long (plus jitter) after receipt


@dataclass(frozen=True)
class Fault:
    """A link fault, applied by the receiving agent on receipt (both directions of a link).

    - ``cut``: drop everything on ``links``; ``restore``: undo cut/loss/burst on ``links``;
    - ``loss``: drop each sample independently with probability ``p``;
    - ``burst``: with probability ``p`` per sample, start dropping ``burst`` consecutive
      samples (Gilbert-style bursts);
    - ``delay``: hold each sample ``delay_ms`` ± ``jitter_ms`` (uniform) before it is used, in
      the order received (`agent.faults.LinkFault.release_time`); 0 and 0 remove the delay;
    - ``clear``: remove every fault on every link.
    ``links`` empty means every link. Randomness is seeded by (seed, min(i,j), max(i,j),
    receiver), so each link direction draws a reproducible sequence. ``delay_ms`` and
    ``jitter_ms`` are written only for ``delay`` (other faults encode as before)."""

    action: str
    links: tuple[Edge, ...] = ()
    p: float = 0.0
    burst: int = 0
    seed: int = 0
    seq: int = 0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0

    KIND: ClassVar[str] = "fault"

    def encode(self) -> bytes:
        body = {"action": self.action, "links": [list(e) for e in self.links],
                "p": float(self.p), "burst": self.burst, "seed": self.seed, "seq": self.seq}
        if self.action == "delay":
            body |= {"delay_ms": float(self.delay_ms), "jitter_ms": float(self.jitter_ms)}
        return pack(self.KIND, body)

    @classmethod
    def decode(cls, data: bytes, n_agents: int | None = None) -> Fault:
        b = unpack(data, cls.KIND, MAX_SMALL_BYTES)
        action = as_str(get(b, "action"), "action", 16)
        if action not in FAULT_ACTIONS:
            raise WireError("schema", f"fault action {action!r} not one of {FAULT_ACTIONS}")
        return cls(action=action,
                   links=as_pairs(get(b, "links", []), "links", n_agents, MAX_EDGES),
                   p=as_float(get(b, "p", 0.0), "p", 0.0, 1.0),
                   burst=as_int(get(b, "burst", 0), "burst", 0, 1_000_000),
                   seed=as_int(get(b, "seed", 0), "seed", 0, 2**63 - 1),
                   seq=as_int(get(b, "seq", 0), "seq"),
                   delay_ms=as_float(get(b, "delay_ms", 0.0), "delay_ms", 0.0, MAX_DELAY_MS),
                   jitter_ms=as_float(get(b, "jitter_ms", 0.0), "jitter_ms", 0.0, MAX_DELAY_MS))


CONTROL_COMMANDS = ("stop",)


@dataclass(frozen=True)
class Control:
    """A swarm-wide command; ``stop``: every agent finishes its step, reports and exits."""

    command: str
    t: float = 0.0

    KIND: ClassVar[str] = "control"

    def encode(self) -> bytes:
        return pack(self.KIND, {"command": self.command, "t": float(self.t)})

    @classmethod
    def decode(cls, data: bytes) -> Control:
        b = unpack(data, cls.KIND, MAX_SMALL_BYTES)
        command = as_str(get(b, "command"), "command", 16)
        if command not in CONTROL_COMMANDS:
            raise WireError("schema", f"command {command!r} not one of {CONTROL_COMMANDS}")
        return cls(command=command, t=as_bounded(get(b, "t", 0.0), "t", MAX_TIME))


MAX_EVIDENCE_FRAMES = MAX_INPUTS + 1  # a step's base frame and the neighbour values it names
MAX_EVIDENCE_BYTES = (MAX_EVIDENCE_FRAMES + 1) * (MAX_POS_BYTES + 8) + 1024


@dataclass(frozen=True)
class EvidenceReport:
    """Agent ``accuser``'s report that the step to ``claim`` breaks the law (`model.verify`),
    with the frames it names (``frames``: its base, the neighbour values) as the accuser holds
    them and the accuser's ``reason`` (a `model.verify.Verdict` reason). Each frame travels as
    its own pos frame bytes, validated as one (`Position.decode`); the claim must name its
    inputs (``schema`` otherwise).

    >>> from rigidswarm.wire.inputs import StepInputs
    >>> c = Position(2, 5, 1.0, 0, (0.5,), 5, inc=3, inputs=StepInputs(0, 0.5, 4, ()))
    >>> EvidenceReport.decode(EvidenceReport(1, c, (), "motion").encode(), key_id=1).claim == c
    True
    """

    accuser: int
    claim: Position
    frames: tuple[Position, ...] = ()
    reason: str = ""

    KIND: ClassVar[str] = "evidence"

    def encode(self) -> bytes:
        return pack(self.KIND, {"accuser": self.accuser, "claim": self.claim.encode(),
                                "frames": [f.encode() for f in self.frames],
                                "reason": self.reason})

    @classmethod
    def decode(cls, data: bytes, n_agents: int | None = None, dim: int | None = None,
               key_id: int | None = None) -> EvidenceReport:
        """Validate a report; ``key_id`` is the id in the key it arrived on (an accuser id that
        differs is ``key_mismatch``: one agent cannot accuse in another's name)."""
        b = unpack(data, cls.KIND, MAX_EVIDENCE_BYTES)
        accuser = as_agent(get(b, "accuser"), "accuser", n_agents)
        if key_id is not None and accuser != key_id:
            raise WireError("key_mismatch", f"accuser {accuser} on the key of agent {key_id}")

        def frame(value: Any, name: str) -> Position:
            if not isinstance(value, bytes):
                raise WireError("schema", f"{name} must be a pos frame's bytes")
            return Position.decode(value, n_agents, dim)

        claim = frame(get(b, "claim"), "claim")
        if claim.inputs is None:
            raise WireError("schema", "the claim names no inputs (field in): nothing to re-check")
        frames = tuple(frame(f, f"frames[{k}]") for k, f in enumerate(
            as_list(get(b, "frames"), "frames", MAX_EVIDENCE_FRAMES)))
        return cls(accuser, claim, frames, as_str(get(b, "reason", ""), "reason", 32))
