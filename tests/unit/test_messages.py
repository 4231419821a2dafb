"""Wire format: round trips for every message and rejection of every malformed class."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import logging
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from upaa.common.wire import codec as M
from upaa.common.wire.messages import (
    Kill,
    Lifecycle,
    Limits,
    ParamChange,
    PPlus,
    Reset,
    RobotState,
    SpeedJ,
    Status,
    Stop,
    Telemetry,
    Truth,
    Veto,
)
from upaa.services.shell import rejects

FIN = st.floats(allow_nan=False, allow_infinity=False)
UNIT = st.floats(0.0, 1.0)
POS = st.floats(0.0, 1e12)
SEQ = st.integers(0, 2**63 - 1)
I32 = st.integers(-(2**31), 2**31 - 1)
TEXT = st.text(max_size=M.MAX_STR)
LIFE = st.sampled_from(list(Lifecycle))


def arr(n: int, elements=FIN):
    return st.lists(elements, min_size=n, max_size=n).map(lambda v: np.array(v, dtype=float))


def state(n: int = 6):
    return st.builds(
        RobotState, FIN, SEQ, arr(n), arr(n), arr(6), arr(6), arr(6), I32, I32, st.integers(0, 2**32 - 1), I32
    )


def telemetry(m: int = 6):
    a = arr(m)
    return st.builds(
        Telemetry,
        SEQ,
        SEQ,
        st.booleans(),
        *[a] * 12,
        arr(m, UNIT),
        arr(m, UNIT),
        UNIT,
        a,
        FIN,
        FIN,
        FIN,
        st.floats(0.0, 1e6),
        st.booleans(),
        a,
        st.integers(-1, 2**31),
    )


STRATEGIES = {
    RobotState: state(),
    SpeedJ: st.builds(SpeedJ, SEQ, arr(6), POS, POS),
    Limits: st.builds(
        Limits,
        SEQ,
        arr(6, POS),
        UNIT,
        UNIT,
        FIN,
        LIFE,
        st.booleans(),
        TEXT,
        TEXT,
        SEQ,
        st.integers(-1, 2**63 - 1),
    ),
    PPlus: st.builds(PPlus, SEQ, arr(3, POS)),
    Telemetry: telemetry(),
    Stop: st.builds(Stop, SEQ, TEXT),
    Veto: st.builds(Veto, SEQ, TEXT, FIN),
    Kill: st.builds(Kill, FIN, TEXT, TEXT),
    Reset: st.builds(Reset, FIN, TEXT),
    Truth: st.builds(Truth, SEQ, arr(3)),
    ParamChange: st.builds(ParamChange, SEQ, TEXT, TEXT, TEXT, POS),
    Status: st.builds(
        Status,
        TEXT,
        LIFE,
        SEQ,
        SEQ,
        SEQ,
        TEXT,
        TEXT,
        TEXT,
        st.dictionaries(st.text(max_size=10), FIN, max_size=5),
    ),  # fmt: skip
}


def same(a, b) -> bool:
    names = a._fields if hasattr(a, "_fields") else [f.name for f in dataclasses.fields(a)]  # a NamedTuple?
    for name in names:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.tobytes() != np.asarray(y).tobytes():  # bit for bit, -0.0 included
                return False
        elif type(x) is float:
            if math.copysign(1, x) != math.copysign(1, y) or x != y:
                return False
        elif x != y:
            return False
    return True


def sample(cls):
    return {
        RobotState: RobotState(0.5, 3, *[np.arange(6.0)] * 5),
        SpeedJ: SpeedJ(3, np.zeros(6), 20.0),
        Limits: Limits(3, np.full(6, 0.4), 1.0, 0.5, 20.0),
        PPlus: PPlus(3, np.full(6, 0.4)),
        Telemetry: Telemetry(
            3,
            2,
            True,
            *[np.zeros(6)] * 12,
            np.ones(6),
            np.ones(6),
            1.0,
            np.zeros(6),
            0.0,
            0.0,
            0.0,
            1.5,
            False,
            np.full(6, 0.5),
            7,
        ),
        Stop: Stop(3, "test"),
        Veto: Veto(3, "power_margin", 12.5),
        Kill: Kill(12.5, "cli", "operator"),
        Reset: Reset(12.5, "cli"),
        Truth: Truth(3, np.zeros(3)),
        ParamChange: ParamChange(300, "controller", "controller.beta_p", "[0, 160, 0, 0, 0, 0]", 0.5),
        Status: Status("robot", Lifecycle.READY, 10, 0, 0, "", "abc", "zid", {"p50_us": 210.0}),
    }[cls]


def raw(cls) -> dict:
    return msgpack.unpackb(M.encode(sample(cls)))


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


ALL = list(STRATEGIES)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_round_trip(cls):
    @settings(max_examples=60, deadline=None)
    @given(STRATEGIES[cls])
    def check(msg):
        out = M.decode(cls, M.encode(msg))
        assert type(out) is cls and same(msg, out)
        assert same(M.decode_any(M.encode(msg)), msg)

    check()


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_sample_round_trip_and_as_dict(cls):
    msg = sample(cls)
    assert same(M.decode(cls, M.encode(msg)), msg)
    d = M.as_dict(msg)
    assert d["s"] == M.schema_of(cls) and d["v"] == M.version_of(cls) >= 1
    import json

    json.dumps(d)


def test_expected_lengths():
    b = M.encode(sample(RobotState))
    assert M.decode(RobotState, b, n=6).actual_q.shape == (6,)
    with pytest.raises(M.DecodeError, match="length 6, expected 7"):
        M.decode(RobotState, b, n=7)
    t = M.encode(sample(Telemetry))
    with pytest.raises(M.DecodeError, match="expected 3"):
        M.decode(Telemetry, t, m=3)


def test_inconsistent_lengths_without_expectation():
    d = raw(Telemetry)
    d["kp"] = np.zeros(5).tobytes()
    with pytest.raises(M.DecodeError, match="kp: length 5, expected 6"):
        M.decode(Telemetry, pack(d))
    d = raw(RobotState)
    d["actual_TCP_pose"] = np.zeros(7).tobytes()  # fixed at 6
    with pytest.raises(M.DecodeError, match="actual_TCP_pose"):
        M.decode(RobotState, pack(d))


def test_decoded_arrays_are_read_only_float64():
    out = M.decode(RobotState, M.encode(sample(RobotState)))
    assert out.actual_q.dtype == np.float64 and not out.actual_q.flags.writeable


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_random_bytes_rejected(data):
    for cls in ALL:
        with pytest.raises(M.DecodeError):
            M.decode(cls, data)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(ALL), st.data())
def test_mutated_payload_never_crashes(cls, data):
    b = bytearray(M.encode(sample(cls)))
    i = data.draw(st.integers(0, len(b) - 1))
    b[i] = data.draw(st.integers(0, 255))
    with contextlib.suppress(M.DecodeError):
        M.decode(cls, bytes(b))


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_wrong_schema_version_and_fields(cls):
    d = raw(cls)
    other = next(c for c in ALL if c is not cls)
    with pytest.raises(M.DecodeError, match="schema"):
        M.decode(cls, M.encode(sample(other)))
    v = M.version_of(cls)
    for bad in ({**d, "v": v + 1}, {**d, "v": v - 1}, {**d, "v": True}, {**d, "v": str(v)}):
        with pytest.raises(M.DecodeError, match="version"):
            M.decode(cls, pack(bad))
    with pytest.raises(M.DecodeError, match="unexpected field"):
        M.decode(cls, pack({**d, "extra": 1}))
    for name in d:
        if name in ("s", "v"):
            continue
        with pytest.raises(M.DecodeError, match="missing field"):
            M.decode(cls, pack({k: v for k, v in d.items() if k != name}))
    with pytest.raises(M.DecodeError, match="unknown schema"):
        M.decode_any(pack({**d, "s": "nope"}))
    with pytest.raises(M.DecodeError, match="not a map"):
        M.decode(cls, pack([1, 2, 3]))


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
def test_wrong_types(cls):
    d = raw(cls)
    for name, value in d.items():
        if name in ("s", "v"):
            continue
        wrongs = [None, [1.0] * 6, {"a": 1}]
        if isinstance(value, dict):  # a map of numbers: its wrong forms are other maps
            wrongs = [None, [1.0] * 6, {"a": "x"}, {f"k{i}": 1.0 for i in range(M.MAX_METRICS + 1)}]
        elif isinstance(value, bytes):
            wrongs += [np.zeros(6).tolist(), "x" * 48, 1.0]
        elif isinstance(value, bool):
            wrongs += [1, 0.0, "true"]
        elif isinstance(value, int):
            wrongs += [True, 1.5, "1"]
        elif isinstance(value, float):
            wrongs += [True, "1.0"]
        elif isinstance(value, str):
            wrongs += [b"abc", 1]
        for wrong in wrongs:
            with pytest.raises(M.DecodeError, match=name):
                M.decode(cls, pack({**d, name: wrong}))


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(cls, bad):
    d = raw(cls)
    for name, value in d.items():
        if (cls, name) == (RobotState, "actual_TCP_force"):  # passes, so the supervisor can veto on it
            a = np.frombuffer(value, dtype="<f8").copy()
            a[-1] = bad
            decoded = M.decode(cls, pack({**d, name: a.tobytes()}))
            assert not np.isfinite(decoded.actual_TCP_force[-1])
        elif isinstance(value, bytes):
            a = np.frombuffer(value, dtype="<f8").copy()
            a[-1] = bad
            with pytest.raises(M.DecodeError, match=f"{name}: (not finite|value out of range)"):
                M.decode(cls, pack({**d, name: a.tobytes()}))
        elif type(value) is float:
            with pytest.raises(M.DecodeError, match=f"{name}: not finite"):
                M.decode(cls, pack({**d, name: bad}))


def test_bad_array_sizes():
    d = raw(Limits)
    for blob in (b"", b"\x00" * 7, b"\x00" * 49, np.zeros(M.MAX_DIM + 1).tobytes()):
        with pytest.raises(M.DecodeError, match="p_plus_w"):
            M.decode(Limits, pack({**d, "p_plus_w": blob}))


def test_huge_arrays_and_oversized_payload_rejected_before_unpacking(monkeypatch):
    d = raw(Telemetry)
    with pytest.raises(M.DecodeError):
        M.decode(Telemetry, pack({**d, "x": np.zeros(100_000).tobytes()}))
    called = []
    monkeypatch.setattr(M.msgpack, "unpackb", lambda *a, **k: called.append(1))
    with pytest.raises(M.DecodeError, match="exceeds"):
        M.decode(Telemetry, b"\x80" * (M.MAX_PAYLOAD + 1))
    assert not called


def test_msgpack_limits_and_garbage():
    # A header claiming a huge array, an ext type, trailing bytes, a non-str key, deep nesting.
    for payload in (
        b"\xdd\xff\xff\xff\xff",
        pack(msgpack.ExtType(1, b"x")),
        M.encode(sample(Stop)) + b"\x00",
        pack({1: 2}),
        b"\x91" * 5000 + b"\x00",
        pack("x" * 100),
        pack({"s": "stop", "v": 1, "seq": 1, "reason": "x" * (M.MAX_STR + 1)}),
    ):
        with pytest.raises(M.DecodeError):
            M.decode(Stop, payload)


@pytest.mark.parametrize(
    ("cls", "name", "value"),
    [
        (Limits, "alpha", 1.5),
        (Limits, "alpha", -0.1),
        (Limits, "phi", 1.0000001),
        (Limits, "p_plus_w", np.array([0.1, -0.1, 0, 0, 0, 0]).tobytes()),
        (Limits, "lifecycle", 9),
        (Limits, "lifecycle", -1),
        (Limits, "seq", -1),
        (Limits, "seq", 2**63),
        (PPlus, "p_plus_w", np.full(6, -1.0).tobytes()),
        (Telemetry, "gamma", np.full(6, 1.5).tobytes()),
        (Telemetry, "gamma_star", np.full(6, -0.5).tobytes()),
        (Telemetry, "alpha", 2.0),
        (Telemetry, "limits_seq", -5),
        (SpeedJ, "a", -1.0),
        (SpeedJ, "t", -1.0),
        (RobotState, "safety_status_bits", -1),
        (RobotState, "safety_status_bits", 2**32),
        (RobotState, "robot_mode", 2**31),
        (Status, "lifecycle", 7),
        (Status, "ticks", -1),
        (Truth, "seq", -1),
    ],
)
def test_out_of_range(cls, name, value):
    with pytest.raises(M.DecodeError, match=name):
        M.decode(cls, pack({**raw(cls), name: value}))


def test_lifecycle_decodes_to_enum():
    out = M.decode(Limits, M.encode(sample(Limits)))
    assert out.lifecycle is Lifecycle.RUNNING


def test_zbytes_payload_accepted():
    zenoh = pytest.importorskip("zenoh")
    b = M.encode(sample(RobotState))
    assert same(M.decode(RobotState, zenoh.ZBytes(b)), sample(RobotState))


def test_rate_limited_log(caplog):
    now = [0.0]
    log = rejects.RateLimitedLog("state", interval_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="upaa.messages"):
        logged = []
        for i in range(100):
            now[0] = i * 0.1  # 10 s in total
            logged.append(log.reject(f"r{i}"))
    assert log.count == 100 and log.last_reason == "r99"
    assert sum(logged) == 2 and logged[0] and logged[50]
    assert len(caplog.records) == 2 and "r0" in caplog.records[0].getMessage()


def test_try_decode_counts_and_returns_none():
    log = rejects.RateLimitedLog("limits")
    assert rejects.try_decode(Limits, b"junk", log) is None
    assert rejects.try_decode(Limits, M.encode(sample(Limits)), log, m=6) is not None
    assert log.count == 1


def test_encode_rejects_matrix():
    with pytest.raises(ValueError):
        M.encode(PPlus(1, np.zeros((2, 3))))


# sha256 over encode(sample(cls)) of every kind, in schema order, as the encoder of 8c00103 wrote them
WIRE_SHA256 = "78cf7a58fc2dcf935e77f0742ba39785ea068b33879e45b8f5c2276b965017f6"


def wire_sha256(samples) -> str:
    h = hashlib.sha256()
    for msg in sorted(samples, key=M.schema_of):
        h.update(M.encode(msg))
    return h.hexdigest()


def test_the_wire_bytes_of_every_kind_are_unchanged():
    """Other tools and recordings read these bytes: a change must come with a schema version, not as a
    side effect of making the encoder faster. The control: one field's value changed is seen."""
    samples = [sample(cls) for cls in M._SPECS]
    assert wire_sha256(samples) == WIRE_SHA256
    changed = [s._replace(seq=4) if isinstance(s, Limits) else s for s in samples]
    assert wire_sha256(changed) != WIRE_SHA256


def test_a_status_decodes_with_up_to_max_metrics_entries_and_no_more():
    """robot-ur on a UR reports 33 metrics (process, latency, the core's and the shell's counters)."""

    def status(n: int) -> bytes:
        metrics = {f"m{i}": float(i) for i in range(n)}
        return M.encode(Status("robot", Lifecycle.RUNNING, 10, 0, 0, "", "abc", "zid", metrics))

    assert len(M.decode(Status, status(33)).metrics) == 33
    assert len(M.decode(Status, status(M.MAX_METRICS)).metrics) == M.MAX_METRICS
    with pytest.raises(M.DecodeError, match=f"at most {M.MAX_METRICS} numbers"):
        M.decode(Status, status(M.MAX_METRICS + 1))
