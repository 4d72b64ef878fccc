"""Property tests of every decoder in wire/ (Hypothesis): arbitrary bytes, and mutations of
valid frames (a field replaced by any msgpack value, a field removed, bytes flipped or cut),
give either a valid message or a `WireError` with one of `REASONS`, never another exception.
A valid message re-encodes and decodes to itself."""

from __future__ import annotations

from typing import Any

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigidswarm.wire.codec import REASONS, WireError
from rigidswarm.wire.messages import (
    Control,
    DesignReply,
    DesignRequest,
    Fault,
    Health,
    LinkHealth,
    Position,
    Weights,
)

N, D = 6, 2
P = tuple((float(i), float(i % 3)) for i in range(N))
VALID: dict[str, tuple[Any, Any]] = {  # kind -> (a valid message, its decoder)
    "pos": (Position(3, 17, 1.5e9, 2, (0.5, -1.0), 40, (0.4, -0.9), inc=12345),
            lambda b: Position.decode(b, N, D, key_id=3)),
    "weights": (Weights(4, N, D, ((0, 1, 0.5), (1, 2, -0.25), (2, 5, 1.0)), (0, 1, 2), P,
                        maneuver={"via_points": [{"t": 0.0}]}, gain=1.5, dt=0.5,
                        switch_step=10, name="x", method="p1"),
                lambda b: Weights.decode(b, N)),
    "design_request": (DesignRequest("r1", P, (0, 1, 2), "p1", {"gamma": 0.1}, ((0, 1),),
                                     ((0, 2), (1, 3)), "x", True), DesignRequest.decode),
    "design_reply": (DesignReply("r1", True, {"edges": [[0, 1, 0.5]]}, "", 3), DesignReply.decode),
    "health": (Health(2, 5, 1.5e9, 1, 40, "async", (0.5, 0.5),
                      (LinkHealth(1, 0.02, 40, 41, 1, False), LinkHealth(3, None, 0, 0, 0, True)),
                      {"fault": 3}, 40, 2), lambda b: Health.decode(b, N, key_id=2)),
    "fault": (Fault("loss", ((0, 1), (2, 3)), 0.3, 0, 7, 2), lambda b: Fault.decode(b, N)),
    "control": (Control("stop", 1.5e9), Control.decode),
}
KINDS = sorted(VALID)

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
    | st.text(max_size=20) | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=20,
)


def check(kind: str, data: bytes) -> None:
    msg, decode = VALID[kind]
    try:
        out = decode(data)
    except WireError as exc:
        assert exc.reason in REASONS
        return
    assert type(out) is type(msg)
    assert decode(out.encode()) == out  # a valid message survives a round trip


def test_valid_frames_round_trip() -> None:
    for msg, decode in VALID.values():
        assert decode(msg.encode()) == msg


SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.sampled_from(KINDS), st.binary(max_size=300))
def test_arbitrary_bytes(kind: str, data: bytes) -> None:
    check(kind, data)


@SETTINGS
@given(st.sampled_from(KINDS), st.data())
def test_a_field_replaced_or_removed(kind: str, data: st.DataObject) -> None:
    body = msgpack.unpackb(VALID[kind][0].encode(), raw=False)
    key = data.draw(st.sampled_from(sorted(body)))
    if data.draw(st.booleans()):
        del body[key]
    else:
        body[key] = data.draw(msgpack_values)
    check(kind, msgpack.packb(body, use_bin_type=True))


@SETTINGS
@given(st.sampled_from(KINDS), st.data())
def test_a_nested_value_replaced(kind: str, data: st.DataObject) -> None:
    """Deep mutations: one element inside a list or map field (edges, links, P, …)."""
    body = msgpack.unpackb(VALID[kind][0].encode(), raw=False)
    containers = [k for k, v in body.items() if isinstance(v, (list, dict)) and v]
    if not containers:
        return
    key = data.draw(st.sampled_from(sorted(containers)))
    value = body[key]
    if isinstance(value, list):
        k = data.draw(st.integers(0, len(value) - 1))
        if isinstance(value[k], list) and value[k]:
            value[k][data.draw(st.integers(0, len(value[k]) - 1))] = data.draw(msgpack_values)
        else:
            value[k] = data.draw(msgpack_values)
    else:
        value[data.draw(st.sampled_from(sorted(value)))] = data.draw(msgpack_values)
    check(kind, msgpack.packb(body, use_bin_type=True))


@SETTINGS
@given(st.sampled_from(KINDS), st.data())
def test_bytes_flipped_or_cut(kind: str, data: st.DataObject) -> None:
    raw = bytearray(VALID[kind][0].encode())
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    check(kind, bytes(raw[:cut]) if data.draw(st.booleans()) else bytes(raw))


def test_oversized_frames_are_rejected_before_parsing() -> None:
    for kind in ("pos", "health", "fault", "control"):
        try:
            VALID[kind][1](b"\x00" * (2 * 2**20))
        except WireError as exc:
            assert exc.reason == "oversized"
        else:
            raise AssertionError(f"{kind}: a 2 MiB frame was accepted")
