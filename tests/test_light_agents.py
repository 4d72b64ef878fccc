"""The light agent (issue 14, point 3; issue 15, point 4): its fast paths agree with the
reference forms, and an agent process stays free of numpy.

- the agent's step (`afc_command` then `single_integrator_step`, plain floats) equals
  ``euler_step(z, control_input(...))`` and row i of `swarm_velocity` (the simulator's matrix
  form), on random inputs;
- the plain-frame path of `Position.decode` gives exactly what the field validators give, on
  valid frames and on every mutation Hypothesis finds (a field replaced, removed, added);
- `PositionDecoder` (a sender's frame layout as a struct) gives what `Position.decode` gives,
  after any frame, on valid frames of every int width and on flipped, cut or mutated bytes,
  and under each call's N and D;
- `PositionEncoder` writes exactly the bytes of `encode_position` and `Position.encode`, for
  ints at and across every msgpack width boundary (both ways), any floats, D = 1..3, and its
  frames decode to the message; a `PositionLayout` packs and reads any values of its widths;
- `quantile` equals numpy's default (linear) quantile;
- a `FaultFilter` that says it is not `active` (the agent then skips its per-frame checks)
  drops nothing, after any sequence of faults Hypothesis finds;
- an agent process flies and exits without importing numpy, and reports its start-up phases.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigidswarm.agent.faults import FaultFilter
from rigidswarm.agent.reporting import quantile
from rigidswarm.designer.p1 import design_sparse_stress
from rigidswarm.model.control import (
    AfcLaw,
    afc_command,
    control_input,
    euler_step,
    single_integrator_step,
    swarm_velocity,
)
from rigidswarm.model.formations import load_formation
from rigidswarm.wire.codec import MAX_AGENTS, MAX_COORD, MAX_TIME, WireError, unpack
from rigidswarm.wire.messages import (
    Fault,
    Position,
    PositionDecoder,
    PositionEncoder,
    PositionLayout,
    Weights,
    encode_position,
)
from rigidswarm.wire.ordering import MAX_COUNTER
from rigidswarm.wire.report import AgentReport
from tests.conftest import ROOT


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3), st.integers(0, 8))
def test_agent_step_equals_euler_step_of_control_input(seed: int, dim: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    z, zn, w = rng.normal(size=dim), rng.normal(size=(k, dim)), rng.normal(size=k)
    gain, dt = float(rng.uniform(0.1, 3)), float(rng.uniform(0.01, 1))
    law = AfcLaw(gain, tuple((j + 1, float(x)) for j, x in enumerate(w)))
    values = {j + 1: tuple(zj) for j, zj in enumerate(zn.tolist())}
    fast = single_integrator_step(tuple(z), afc_command(tuple(z), values, law, 0.0), dt)
    assert fast == tuple(euler_step(z, control_input(z, zn, w, gain), dt).tolist())
    # the matrix form the simulator uses: row 0 of −g Ω Z with agent 0 linked to the others
    omega = np.zeros((k + 1, k + 1))
    omega[0, 1:], omega[1:, 0] = -w, -w
    omega[0, 0] = w.sum()
    v = swarm_velocity(omega, np.vstack([z, zn]), gain)[0]
    assert np.allclose(np.array(fast), z + dt * v, rtol=1e-12, atol=1e-12)


FRAME = Position(id=3, seq=17, t=1.5e9, epoch=2, position=(0.5, -1.0), step=40, inc=12345)
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
                   st.text(max_size=3), st.lists(st.floats(), max_size=4),
                   st.lists(st.integers(-5, 5), max_size=4))


def _both(body: dict, n: int | None, dim: int | None, key_id: int | None) -> tuple:
    """(decode's answer, the field validators' answer): a message or a WireError reason."""
    out = []
    for f in (lambda: Position.decode(msgpack.packb(body), n, dim, key_id),
              lambda: Position.from_fields(unpack(msgpack.packb(body), "pos"), n, dim, key_id)):
        try:
            out.append(f())
        except WireError as exc:
            out.append(exc.reason)
    return tuple(out)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["id", "seq", "t", "epoch", "p", "k", "inc", "pp", "extra"]), VALUES,
       st.booleans(), st.sampled_from([None, 4, 10]), st.sampled_from([None, 2, 3]),
       st.sampled_from([None, 3, 4]))
def test_plain_frame_path_agrees_with_the_field_validators(name, value, remove, n, dim,
                                                           key_id) -> None:
    body = unpack(FRAME.encode(), "pos")
    if remove:
        body.pop(name, None)
    else:
        body[name] = value
    fast, reference = _both(body, n, dim, key_id)
    assert fast == reference


COUNTER_INTS = st.integers(0, 2**63 - 1) | st.integers(-3, 2**64 - 1)
REFS = st.lists(st.tuples(st.integers(0, 12), COUNTER_INTS, COUNTER_INTS, st.booleans()),
                max_size=6)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**63 - 1), st.floats(-2e10, 2e10) | st.floats(), st.none() | COUNTER_INTS,
       REFS, st.integers(-1, 5), st.integers(0, 3), VALUES, st.sampled_from([None, 4, 10]))
def test_plain_step_inputs_agree_with_the_field_validators(epoch, t, base, refs, at, part, value,
                                                           n) -> None:
    """A frame's ``in`` (`wire.inputs`): the one-pass `StepInputs.plain` inside the plain-frame
    path gives what `StepInputs.from_wire` gives, valid or not; ``at``/``part`` put ``value``
    in the top list (at < 0) or in one reference."""
    inputs = [epoch, t, base, [[j, c, q, True] if prev else [j, c, q] for j, c, q, prev in refs]]
    if at < 0:
        inputs[part] = value
    elif at < len(inputs[3]):
        inputs[3][at][min(part, len(inputs[3][at]) - 1)] = value
    body = {**unpack(FRAME.encode(), "pos"), "in": inputs}
    fast, reference = _both(body, n, 2, None)
    assert fast == reference


def _decoded(decode, data: bytes, n: int | None, dim: int | None) -> object:
    try:
        return decode(data, n, dim)
    except WireError as exc:
        return exc.reason


COUNTERS = st.one_of(st.integers(0, 300), st.integers(0, 2**64 - 1),
                     st.sampled_from([0x7F, 0x80, 0xFF, 0x100, 0xFFFF, 0x10000, 2**32 - 1,
                                      2**32, 2**63 - 1, 2**63]))
FINITE = st.floats(-1e9, 1e9)
FRAMES = st.builds(  # mostly valid frames (so that a layout is learnt), of every int width
    Position, id=st.integers(0, 9) | st.integers(0, 4095), seq=COUNTERS, t=FINITE | st.floats(),
    epoch=COUNTERS, position=st.lists(FINITE, min_size=1, max_size=3).map(tuple)
    | st.lists(st.floats(), min_size=1, max_size=3).map(tuple),
    step=COUNTERS, prev=st.none() | st.just((1.0, 2.0)), inc=st.integers(0, 2**63 - 1) | COUNTERS)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(FRAMES, st.sampled_from(["id", "seq", "t", "epoch", "step", "inc"]), COUNTERS | st.floats(),
       st.sampled_from([None, 10, 5000]), st.sampled_from([None, 1, 2, 3]))
def test_position_decoder_agrees_with_decode(first: Position, name: str, value, n, dim) -> None:
    """After ``first`` (its layout learnt when valid): the same frame, one with a field changed
    (often the same layout), and every single-byte flip of both."""
    decoder = PositionDecoder()
    try:
        frame = replace(first, **{name: value}).encode()
    except (TypeError, ValueError, OverflowError):  # a float where an int goes, or 2⁶⁴
        frame = first.encode()
    variants = [first.encode(), first.encode(), frame,
                replace(first, position=(math.inf, *first.position[1:])).encode()]
    variants += [v[:k] + bytes([v[k] ^ x]) + v[k + 1:] for v in variants[1:]
                 for k in range(len(v)) for x in (0x01, 0x40, 0x80, 0xFF)]
    variants += [frame[:-1], frame + b"\x00"]
    for v in variants:
        assert _decoded(decoder.decode, v, n, dim) == _decoded(Position.decode, v, n, dim)


def test_position_decoder_checks_each_calls_swarm_size_and_dimension() -> None:
    """A layout learnt under one N and D (a new epoch may change both) does not let a frame
    through under another."""
    frame, decoder = FRAME.encode(), PositionDecoder()
    decoder.decode(frame, 10, 2)
    for n, dim in ((10, 3), (10, 1), (3, 2), (4, 2), (None, None), (10, 2)):
        assert _decoded(decoder.decode, frame, n, dim) == _decoded(Position.decode, frame, n, dim)
    assert _decoded(decoder.decode, frame, 10, 3) == "dimension"


MSGPACK_WIDTHS = ((0, 0x7F), (0x80, 0xFF), (0x100, 0xFFFF), (0x10000, 2**32 - 1), (2**32, 2**63 - 1))
WIDTH_EDGES = tuple(sorted({v for w in MSGPACK_WIDTHS for v in w}))
EDGE_INTS = st.sampled_from((*WIDTH_EDGES, 2**63, 2**64 - 1)) | st.integers(0, 2**64 - 1)
ENCODER_FRAMES = st.tuples(  # (id, seq, t, epoch, position, step, inc)
    EDGE_INTS, EDGE_INTS, st.floats(), EDGE_INTS,
    st.integers(1, 3).flatmap(lambda d: st.tuples(*[st.floats()] * d)), EDGE_INTS, EDGE_INTS)


def _encoded_alike(enc: PositionEncoder, args: tuple) -> None:
    """``enc``'s frame of ``args``, checked against `encode_position`, `Position.encode` and,
    when it is a valid frame, both decoders."""
    i, seq, t, epoch, p, k, inc = args
    m = Position(i, seq, t, epoch, p, k, None, inc)
    if max(i, seq, epoch, k, inc) >= 2**64:  # msgpack has no such int: both refuse it alike
        with pytest.raises(OverflowError):
            m.encode()
        with pytest.raises(OverflowError):
            enc.encode(i, seq, t, epoch, p, k, inc)
        return
    data = enc.encode(i, seq, t, epoch, p, k, inc)
    assert data == encode_position(i, seq, t, epoch, p, k, None, inc) == m.encode()
    valid = (i < MAX_AGENTS and max(seq, epoch, k, inc) <= MAX_COUNTER
             and abs(t) <= MAX_TIME and all(abs(x) <= MAX_COORD for x in p))  # NaN: False
    if valid:
        assert Position.decode(data) == m
        decoder = PositionDecoder()
        assert decoder.decode(data) == decoder.decode(data) == m  # the slow path, then the fast


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(ENCODER_FRAMES, min_size=1, max_size=6), st.integers(0, 3))
def test_position_encoder_writes_the_bytes_of_encode_position(frames: list, grow: int) -> None:
    """Frames of any ints at and across msgpack's widths, any floats, dims 1..3, in any order
    (a layout learnt, then used, left or re-learnt), each followed by ``grow`` frames of seq
    and step growing by one; msgpack writes the shortest width, so a frame packed into a wider
    (or narrower) layout than its values need differs."""
    enc = PositionEncoder()
    for i, seq, t, epoch, p, k, inc in frames:
        for j in range(grow + 1):
            _encoded_alike(enc, (i, seq + j, t, epoch, p, k + j, inc))


def test_position_encoder_across_every_width_boundary_both_ways() -> None:
    """Each int of a frame stepped up across every width boundary and back down, in one
    encoder (the other ints fixed at every width): the layout changes at each crossing."""
    enc = PositionEncoder()
    base = [5, 300, 1.5e9, 2, (0.5, -1.0), 70000, 2**40]
    for slot in (0, 1, 3, 5, 6):
        for edge in WIDTH_EDGES[1:]:
            walk = [edge + d for d in (-1, 0, 1, 2) if 0 <= edge + d <= 2**64 - 1]
            for v in walk + walk[::-1]:
                args = list(base)
                args[slot] = v
                _encoded_alike(enc, tuple(args))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 3), st.lists(st.sampled_from(MSGPACK_WIDTHS), min_size=5, max_size=5),
       st.data())
def test_a_position_layout_packs_any_values_of_its_widths(dim: int, widths: list, data) -> None:
    """The layout learnt from one frame packs every other frame whose ints (id, seq, epoch, k,
    inc) have the same widths (the encoder's fast path) into exactly `encode_position`'s
    bytes, and reads them back (the decoder's)."""
    def frame() -> tuple[tuple, bytes]:
        n = [data.draw(st.integers(lo, hi)) for lo, hi in widths]
        f = data.draw(st.lists(FINITE, min_size=dim + 1, max_size=dim + 1))
        return ((n[0], n[1], f[0], n[2], *f[1:], n[3], n[4]),
                encode_position(n[0], n[1], f[0], n[2], f[1:], n[3], None, n[4]))

    (first, first_bytes), (values, expected) = frame(), frame()
    learnt = PositionLayout.of_frame(first, first_bytes)
    assert learnt is not None
    lay = learnt[0]
    assert lay.dim == dim and lay.bounds == tuple(b for w in widths for b in w)
    args = [x for gap, v in zip(lay.gaps, values, strict=True) for x in (gap, v)]
    assert lay.frame.pack(*args) == expected
    assert lay.values.unpack(expected) == values


def test_quantile_is_numpys_linear_quantile() -> None:
    xs = np.random.default_rng(1).exponential(size=101).tolist()
    for q in (0.0, 0.5, 0.9, 0.99, 1.0):
        assert abs(quantile(xs, q) - float(np.quantile(xs, q))) < 1e-12
    assert quantile([2.0], 0.99) == 2.0


FAULTS = st.builds(
    Fault, action=st.sampled_from(["cut", "restore", "loss", "burst", "clear"]),
    links=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)).filter(lambda e: e[0] != e[1])
                   .map(lambda e: tuple(sorted(e))), max_size=3).map(tuple),
    p=st.sampled_from([0.0, 0.5, 1.0]), burst=st.integers(0, 3), seed=st.integers(0, 3))


@settings(max_examples=200, deadline=None)
@given(st.lists(FAULTS, max_size=6), st.sampled_from([None, 0.5]))
def test_an_inactive_fault_filter_drops_nothing(faults: list[Fault], comm_range) -> None:
    f = FaultFilter(0, comm_range=comm_range)
    for fault in faults:
        f.apply(fault)
    if f.active:
        return
    assert not any(f.drops(j) for j in range(1, 5) for _ in range(20))
    assert not f.out_of_range((0.0, 0.0), (100.0, 100.0))


def test_the_agents_stability_bound_holds_without_an_eigensolver() -> None:
    """Gershgorin's bound (plain floats) is ≥ λ_max, so an agent decides a stable gain·dt
    without numpy, and only an unstable-looking one is checked exactly."""
    from rigidswarm.agent.config import AgentConfig
    from rigidswarm.agent.epochs import gershgorin_bound, unstable_step
    from rigidswarm.designer.baselines.yang import yang_design
    from rigidswarm.model.stress import largest_eigenvalue

    for spec in ("polygon-10", "random:40:3:seed=2"):
        d = design_sparse_stress(load_formation(spec)) if spec == "polygon-10" else \
            yang_design(load_formation(spec))
        w = Weights(epoch=0, n=d.formation.n, dim=d.formation.dim,
                    edges=tuple((i, j, float(x)) for (i, j), x in zip(d.edges, d.weights, strict=True)),
                    leaders=(), positions=tuple(map(tuple, d.formation.positions)))
        lmax = largest_eigenvalue(d.omega)
        assert gershgorin_bound(w) >= lmax * (1 - 1e-12)
        near = 2.0 / lmax  # g·dt just below and just above the exact limit
        assert unstable_step(AgentConfig(swarm="s", id=0, gain=1.0, dt=0.99 * near), w) is None
        assert "unstable" in unstable_step(AgentConfig(swarm="s", id=0, gain=1.0, dt=1.01 * near), w)


def test_agent_process_flies_without_numpy_and_reports_its_start_up(router, tmp_path) -> None:
    design = design_sparse_stress(load_formation("polygon-10"))
    path, report = tmp_path / "d.json", tmp_path / "r.json"
    path.write_text(design.to_json())
    code = (
        "import sys\nfrom rigidswarm.agent.__main__ import cli\n"
        f"rc = cli(['--swarm', 'nonumpy', '--id', '0', '--connect', {router!r}, '--weights', "
        f"{str(path)!r}, '--steps', '5', '--start-wait', '0.1', '--rate', '50', "
        f"'--initial=0.5,0.5', '--report', {str(report)!r}])\n"
        "print('rc', rc, 'numpy', 'numpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert "rc 0 numpy False" in out.stdout, out.stdout + out.stderr
    rep = AgentReport.load(report)
    phases = rep.startup_s
    assert list(phases) == ["imports", "session", "weights", "first_frame"], phases
    ages = list(phases.values())
    assert ages == sorted(ages) and ages[0] > 0, phases
    assert "first frame on epoch 0" in out.stderr
    assert rep.step == 5 and rep.max_rss_mib > 0
    # the flight's CPU is a part of the process's, its imports not in it
    assert rep.flight_cpu_s is not None and 0 <= rep.flight_cpu_s < rep.cpu_s
