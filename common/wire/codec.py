"""The versioned msgpack codec of every message, with strict, size-bounded decoders."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, TypeVar

import msgpack
import numpy as np

from upaa.common.wire.messages import (
    Kill,
    Lifecycle,
    Limits,
    Message,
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

# Arrays travel as msgpack bin holding raw little-endian float64 ("<f8"): bit-exact, and faster than
# float lists (docs/architecture.md, "Keys and messages"). Decoded arrays are read-only views.
# Scalars travel as msgpack float64/int; every map carries "s" (schema) and "v" (version).
ENCODING = "application/msgpack"  # zenoh.Encoding has no constant for it: zenoh.Encoding(ENCODING)
MAX_PAYLOAD = 64 * 1024  # bytes, checked before unpacking
MAX_DIM = 64  # longest array when the caller does not fix n or m
MAX_STR = 256  # longest string field
MAX_METRICS = 48  # most entries of a status' metrics map (robot-ur, on a UR, reports 33; msgpack allows 64)
_UNPACK = {
    "raw": False,
    "strict_map_key": True,
    "max_str_len": MAX_PAYLOAD,
    "max_bin_len": MAX_PAYLOAD,
    "max_array_len": MAX_DIM,
    "max_map_len": 64,
    "max_ext_len": 0,
}
_LIFECYCLE = {int(v) for v in Lifecycle}
_F8 = np.dtype("<f8")


class DecodeError(ValueError):
    """A payload is not a valid message of the expected kind; the reason is short."""


T = TypeVar("T")

# Field kinds. Scalars: seq/count (int >= 0), i32, u32, f (finite), f01 ([0, 1]), fpos (>= 0),
# bool, str, life. Arrays: (dim, range) with dim "n", "m" or a fixed int, range "", "01", "pos" or
# "nan" (finite or not: a measurement whose non-finite value the supervisor must see to veto on it).
_FIXED6 = (6, "")


@dataclass(frozen=True, slots=True)
class _Spec:
    cls: type
    schema: str
    version: int
    fields: tuple[tuple[str, Any], ...]
    scalars: tuple[tuple[str, Callable[[str, Any], Any]], ...]  # (name, its kind's check) per scalar
    arrays: tuple[tuple[str, Any, str], ...]
    names: tuple[str, ...]
    named_tuple: bool  # built from its values in field order (a keyword call costs more)
    encoders: tuple[tuple[str, Callable[[Any], Any]], ...]


def _spec(cls: type, schema: str, kinds: dict[str, Any], version: int = 1) -> _Spec:
    named_tuple = hasattr(cls, "_fields")
    names = cls._fields if named_tuple else tuple(f.name for f in fields(cls))
    assert names == tuple(kinds), (cls, names)
    scalars = tuple((k, _CHECKS[v]) for k, v in kinds.items() if not isinstance(v, tuple))
    arrays = tuple((k, *v) for k, v in kinds.items() if isinstance(v, tuple))
    encoders = tuple((k, _ENCODERS["array" if isinstance(v, tuple) else v]) for k, v in kinds.items())
    return _Spec(cls, schema, version, tuple(kinds.items()), scalars, arrays, names, named_tuple, encoders)


def encode(msg: Message) -> bytes:
    """Serialise one message; arrays become raw <f8 bytes."""
    spec = _SPECS[type(msg)]
    out: dict[str, Any] = {"s": spec.schema, "v": spec.version}
    values = msg if spec.named_tuple else (getattr(msg, name) for name in spec.names)
    for (name, enc), value in zip(spec.encoders, values, strict=True):
        out[name] = enc(value)
    return msgpack.packb(out, use_bin_type=True)


def _enc_array(value: Any) -> bytes:
    arr = np.asarray(value, dtype=_F8)
    if arr.ndim != 1:
        raise ValueError(f"array must be 1-D, got shape {arr.shape}")
    return arr.tobytes()


def _enc_fmap(value: Any) -> dict[str, float]:
    return {str(k): float(v) for k, v in value.items()}


def _unpack(payload: Any) -> dict[str, Any]:
    if len(payload) > MAX_PAYLOAD:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    if hasattr(payload, "to_bytes"):  # zenoh.ZBytes
        payload = payload.to_bytes()
    try:
        obj = msgpack.unpackb(payload, **_UNPACK)
    except Exception as exc:  # msgpack raises many types on garbage
        raise DecodeError(f"not msgpack: {type(exc).__name__}") from None
    if type(obj) is not dict:
        raise DecodeError("not a map")
    return obj


def _float(name: str, v: Any) -> float:
    t = type(v)
    if t is int:
        v = float(v)
    elif t is not float:
        raise DecodeError(f"{name}: expected float, got {t.__name__}")
    if not math.isfinite(v):
        raise DecodeError(f"{name}: not finite")
    return v


def _float01(name: str, v: Any) -> float:
    v = _float(name, v)
    if not 0.0 <= v <= 1.0:
        raise DecodeError(f"{name}: {v} out of range")
    return v


def _float_pos(name: str, v: Any) -> float:
    v = _float(name, v)
    if v < 0.0:
        raise DecodeError(f"{name}: {v} out of range")
    return v


def _bool(name: str, v: Any) -> bool:
    if type(v) is not bool:
        raise DecodeError(f"{name}: expected bool, got {type(v).__name__}")
    return v


def _str(name: str, v: Any) -> str:
    if type(v) is not str:
        raise DecodeError(f"{name}: expected str, got {type(v).__name__}")
    if len(v) > MAX_STR:
        raise DecodeError(f"{name}: string longer than {MAX_STR}")
    return v


def _int_in(lo: int, hi: int) -> Callable[[str, Any], int]:
    """The check of an int kind: an int with lo <= v < hi."""

    def check(name: str, v: Any) -> int:
        if type(v) is not int:
            raise DecodeError(f"{name}: expected int, got {type(v).__name__}")
        if not lo <= v < hi:
            raise DecodeError(f"{name}: {v} out of range")
        return v

    return check


def _life(name: str, v: Any) -> Lifecycle:
    if type(v) is not int:
        raise DecodeError(f"{name}: expected int, got {type(v).__name__}")
    if v not in _LIFECYCLE:
        raise DecodeError(f"{name}: {v} out of range")
    return Lifecycle(v)


def _fmap(name: str, v: Any) -> dict[str, float]:
    """A small map of names to finite floats (at most MAX_METRICS entries)."""
    if type(v) is not dict or len(v) > MAX_METRICS:
        raise DecodeError(f"{name}: expected a map of at most {MAX_METRICS} numbers")
    out = {}
    for key, value in v.items():
        if type(key) is not str or len(key) > 64 or type(value) not in (int, float):
            raise DecodeError(f"{name}: entries must be short names with numbers")
        if not math.isfinite(value):
            raise DecodeError(f"{name}[{key}]: not finite")
        out[key] = float(value)
    return out


# each scalar kind's check (a decoded value in, the field's value out, or DecodeError) and encoder
_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "f": _float, "f01": _float01, "fpos": _float_pos, "bool": _bool, "str": _str, "fmap": _fmap,
    "seq": _int_in(0, 2**63), "lseq": _int_in(-1, 2**63), "u32": _int_in(0, 2**32),
    "i32": _int_in(-(2**31), 2**31), "life": _life,
}  # fmt: skip
_ENCODERS: dict[str, Callable[[Any], Any]] = {
    "array": _enc_array, "f": float, "f01": float, "fpos": float, "bool": bool, "str": str, "fmap": _enc_fmap,
    **dict.fromkeys(("seq", "lseq", "u32", "i32", "life"), int),
}  # fmt: skip


_M, _M01, _MPOS = ("m", ""), ("m", "01"), ("m", "pos")
_SPECS: dict[type, _Spec] = {
    s.cls: s
    for s in (
        _spec(
            RobotState,
            "state",
            {
                "timestamp": "f",
                "seq": "seq",
                "actual_q": ("n", ""),
                "actual_qd": ("n", ""),
                "actual_TCP_pose": _FIXED6,
                "actual_TCP_speed": _FIXED6,
                "actual_TCP_force": (6, "nan"),  # a failed sensor: the supervisor vetoes nonfinite_state
                "robot_mode": "i32",
                "safety_mode": "i32",
                "safety_status_bits": "u32",
                "runtime_state": "i32",
            },
        ),
        _spec(SpeedJ, "speedj", {"seq": "seq", "qd": ("n", ""), "a": "fpos", "t": "fpos"}),
        _spec(
            Limits,
            "limits",
            {
                "seq": "seq",
                "p_plus_w": _MPOS,
                "alpha": "f01",
                "phi": "f01",
                "tank_energy_j": "f",
                "lifecycle": "life",
                "veto": "bool",
                "veto_reason": "str",
                "hold_reason": "str",
                "holds": "seq",
                "basis_seq": "lseq",  # -1: no state or telemetry judged yet
            },
            version=3,  # 2: HOLD, hold_reason and holds; 3: basis_seq
        ),
        _spec(PPlus, "p_plus", {"seq": "seq", "p_plus_w": _MPOS}),
        _spec(
            Telemetry,
            "telemetry",
            {
                "seq": "seq",
                "limits_seq": "lseq",  # -1: the initial limits, before the supervisor's first
                "running": "bool",
                **dict.fromkeys(("x", "x_d", "xdot", "xdot_d", "x_err", "eps", "w_ext"), _M),
                **dict.fromkeys(("w_bar", "kd", "kp", "w_ff", "p"), _M),
                "gamma": _M01,
                "gamma_star": _M01,
                "alpha": "f01",
                "w_c_star": _M,
                "d": "f",
                "drawn_j": "f",
                "stored_j": "f",
                "tau_s": "fpos",
                "ft_stale": "bool",
                "ft_bias": _M,
                "param_tick": "lseq",
            },
            version=2,  # 2: ft_bias (upaa tare) and param_tick (upaa param set)
        ),
        _spec(Stop, "stop", {"seq": "seq", "reason": "str"}),
        _spec(
            ParamChange,
            "param_change",
            {"seq": "seq", "service": "str", "key": "str", "value": "str", "ramp_s": "fpos"},
        ),  # fmt: skip
        _spec(Veto, "veto", {"seq": "seq", "reason": "str", "t_monotonic": "f"}),
        _spec(Kill, "kill", {"t_monotonic": "f", "source": "str", "reason": "str"}),
        _spec(Reset, "reset", {"t_monotonic": "f", "source": "str"}),
        _spec(Truth, "truth", {"seq": "seq", "box_pos": (3, "")}),
        _spec(
            Status,
            "status",
            {
                "service": "str",
                "lifecycle": "life",
                "ticks": "seq",
                "rejected": "seq",
                "deadline_misses": "seq",
                "last_error": "str",
                "config_hash": "str",
                "zid": "str",
                "metrics": "fmap",
            },
        ),
    )
}
_BY_SCHEMA = {s.schema: s for s in _SPECS.values()}
SCHEMAS: dict[str, type] = {s.schema: s.cls for s in _SPECS.values()}


def _build(spec: _Spec, obj: dict[str, Any], dims: dict[str, int | None]) -> Any:
    if obj.get("s") != spec.schema:
        raise DecodeError(f"schema {obj.get('s')!r}, expected {spec.schema!r}")
    if obj.get("v") != spec.version or type(obj.get("v")) is not int:
        raise DecodeError(f"{spec.schema} version {obj.get('v')!r}, expected {spec.version}")
    if len(obj) != len(spec.fields) + 2:
        extra = sorted(set(map(str, obj)) - {n for n, _ in spec.fields} - {"s", "v"})
        if extra:
            raise DecodeError(f"{spec.schema}: unexpected field {extra[0]!r}")
    try:
        values = {name: check(name, obj[name]) for name, check in spec.scalars}
        raws = [obj[name] for name, _, _ in spec.arrays]
    except KeyError as exc:
        raise DecodeError(f"{spec.schema}: missing field {exc.args[0]!r}") from None
    if not raws:
        return _make(spec, values)
    lengths = []
    for (name, dim, _), raw in zip(spec.arrays, raws, strict=True):
        if type(raw) is not bytes:
            raise DecodeError(f"{name}: expected float64 bytes, got {type(raw).__name__}")
        length = len(raw) >> 3
        if len(raw) & 7 or not 0 < length <= MAX_DIM:
            raise DecodeError(f"{name}: bad array of {len(raw)} bytes")
        want = dim if type(dim) is int else dims[dim]
        if want is None:
            dims[dim] = length
        elif length != want:
            raise DecodeError(f"{name}: length {length}, expected {want}")
        lengths.append(length)
    flat = np.frombuffer(b"".join(raws), dtype=_F8)
    finite = bool(np.isfinite(flat).all())
    start = 0
    for (name, _, rng), length in zip(spec.arrays, lengths, strict=True):
        arr = flat[start : start + length]
        start += length
        if rng == "nan":
            values[name] = arr
            continue
        if not finite and not np.isfinite(arr).all():
            raise DecodeError(f"{name}: not finite")
        if rng:  # finite here: the bounds in floats (numpy's per-call cost exceeds a short array's work)
            floats = arr.tolist()
            if min(floats) < 0.0 or (rng == "01" and max(floats) > 1.0):
                raise DecodeError(f"{name}: value out of range")
        values[name] = arr
    return _make(spec, values)


def _make(spec: _Spec, values: dict[str, Any]) -> Any:
    if spec.named_tuple:
        return spec.cls._make(map(values.__getitem__, spec.names))
    return spec.cls(**values)


def decode(kind: type[T], payload: Any, *, n: int | None = None, m: int | None = None) -> T:
    """Decode a payload that must be a `kind`; n = joints, m = axes (None: consistent, <= MAX_DIM)."""
    return _build(_SPECS[kind], _unpack(payload), {"n": n, "m": m})


def decode_any(payload: Any, *, n: int | None = None, m: int | None = None) -> Message:
    """Decode a payload of any known schema (for tools)."""
    obj = _unpack(payload)
    spec = _BY_SCHEMA.get(obj.get("s"))  # type: ignore[arg-type]
    if spec is None:
        raise DecodeError(f"unknown schema {obj.get('s')!r}")
    return _build(spec, obj, {"n": n, "m": m})


def schema_of(msg_or_cls: Any) -> str:
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    return _SPECS[cls].schema


def version_of(msg_or_cls: Any) -> int:
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    return _SPECS[cls].version


def as_dict(msg: Message) -> dict[str, Any]:
    """A JSON-able dict of a message: {"s": schema, "v": version, fields...}, arrays as lists."""
    spec = _SPECS[type(msg)]
    out: dict[str, Any] = {"s": spec.schema, "v": spec.version}
    for name, kind in spec.fields:
        value = getattr(msg, name)
        if isinstance(kind, tuple):
            value = np.asarray(value, dtype=float).tolist()
        elif kind == "fmap":
            value = dict(value)
        elif kind == "life":
            value = Lifecycle(value).name
        out[name] = value
    return out


def from_dict(d: dict[str, Any]) -> Message:
    """The inverse of as_dict (for recordings): rebuilt, then validated by the same strict decoder."""
    spec = _BY_SCHEMA.get(d.get("s"))  # type: ignore[arg-type]
    if spec is None:
        raise DecodeError(f"unknown schema {d.get('s')!r}")
    obj: dict[str, Any] = {"s": spec.schema, "v": d.get("v")}
    for name, kind in spec.fields:
        if name not in d:
            raise DecodeError(f"{spec.schema}: missing field {name!r}")
        value = d[name]
        if isinstance(kind, tuple):
            if type(value) is not list or not all(type(x) in (int, float) for x in value):
                raise DecodeError(f"{name}: expected a list of numbers")
            value = np.asarray(value, dtype=_F8).tobytes()
        elif kind == "life" and type(value) is str:
            if value not in Lifecycle.__members__:
                raise DecodeError(f"{name}: unknown lifecycle {value[:MAX_STR]!r}")
            value = int(Lifecycle[value])
        obj[name] = value
    return _build(spec, obj, {"n": None, "m": None})


_JSON_SCALAR: dict[str, dict[str, Any]] = {
    "f": {"type": "number"},
    "f01": {"type": "number", "minimum": 0, "maximum": 1},
    "fpos": {"type": "number", "minimum": 0},
    "seq": {"type": "integer", "minimum": 0},
    "lseq": {"type": "integer", "minimum": -1},
    "i32": {"type": "integer"},
    "u32": {"type": "integer", "minimum": 0},
    "bool": {"type": "boolean"},
    "str": {"type": "string", "maxLength": MAX_STR},
    "life": {"type": "string", "enum": [v.name for v in Lifecycle]},
    "fmap": {"type": "object", "maxProperties": MAX_METRICS, "additionalProperties": {"type": "number"}},
}


def json_schema(cls: type) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) of as_dict(msg) for a message class, e.g. for MCAP/Foxglove."""
    spec = _SPECS[cls]
    props: dict[str, Any] = {"s": {"const": spec.schema}, "v": {"const": spec.version}}
    for name, kind in spec.fields:
        if isinstance(kind, tuple):
            dim, rng = kind
            item: dict[str, Any] = {"type": "number"}
            if rng == "01":
                item |= {"minimum": 0, "maximum": 1}
            elif rng == "pos":
                item["minimum"] = 0
            prop: dict[str, Any] = {"type": "array", "items": item, "minItems": 1, "maxItems": MAX_DIM}
            if type(dim) is int:
                prop |= {"minItems": dim, "maxItems": dim}
        else:
            prop = dict(_JSON_SCALAR[kind])
        props[name] = prop
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"upaa.{spec.schema}",
        "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "",
        "type": "object",
        "properties": props,
        "required": list(props),
        "additionalProperties": False,
    }
