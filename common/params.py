"""Live parameters: the keys that may change on a running system, their owners, ramps and tick boundaries."""

from __future__ import annotations

import dataclasses
import json
import threading
from collections import deque
from typing import Any, NamedTuple

from upaa.common.config import Config, ConfigError, from_tree, parse_value

GAIN, BOUND, LIMIT = "gain", "bound", "limit"
BOUND_S = 0.5  # [s] a power bound ramps at most this long, whatever --ramp-s says (docs/operating.md)


class Live(NamedTuple):
    owners: tuple[str, ...]  # the services that apply it, each at a tick boundary of its own
    kind: str  # gain: over ramp_s; bound: over ramp_s, at most BOUND_S, from where it binds; limit: at once


_CONTROLLER, _BOTH = ("controller",), ("supervisor", "estimator")
LIVE: dict[str, Live] = {
    **{f"controller.{k}": Live(_CONTROLLER, GAIN)  # the beta/gamma gains of eqs. (6)/(23)
       for k in ("force_limit_n", "kp_max", "w_ff_max_n", "delta", "beta_p", "gamma_p", "beta_f", "gamma_f")},
    "controller.beta_c": Live(("estimator",), GAIN),  # eq. (22)
    "controller.gamma_c": Live(("estimator",), GAIN),
    "controller.p_max": Live(_BOTH, BOUND),  # the estimator's clamp and the supervisor's approval
    "controller.p_min": Live(_BOTH, BOUND),
    "task.speed": Live(_CONTROLLER, GAIN),
    "ft.filter_hz": Live(_CONTROLLER, GAIN),
    **{f"supervisor.{k}": Live(("supervisor",), LIMIT)
       for k in ("tcp_speed_max", "contact_force_max_n", "workspace_min", "workspace_max")},
}  # fmt: skip
NOT_LIVE = "it is fixed at start-up (every service compared the configuration's hash); `upaa param list`"


class Change(NamedTuple):
    """A change taken at a tick boundary: from tick on, key moves to value (over ramp_s for a gain)."""

    tick: int
    key: str
    value: Any
    ramp_s: float


def owners(key: str) -> tuple[str, ...]:
    """The services that own a live key; ConfigError (with the reason) for one that cannot change live."""
    if key in LIVE:
        return LIVE[key].owners
    section, _, name = key.partition(".")
    tree = Config().to_dict()
    if name not in tree.get(section, {}):
        from_tree({section: {name: None}})  # raises what --set says of an unknown section or key
    raise ConfigError(f"{key} cannot change live: {NOT_LIVE}")


def get(cfg: Config, key: str) -> Any:
    section, _, name = key.partition(".")
    return getattr(getattr(cfg, section), name)


def validate(cfg: Config, key: str, text: str) -> Any:
    """The value of key=text checked exactly as --set checks it, against the running configuration."""
    owners(key)
    tree = cfg.to_dict()
    section, _, name = key.partition(".")
    tree[section][name] = parse_value(text)
    return get(from_tree(tree), key)


def check_ramp(ramp_s: Any) -> float:
    if isinstance(ramp_s, bool) or not isinstance(ramp_s, int | float) or not 0.0 <= ramp_s <= 60.0:
        raise ConfigError(f"--ramp-s must be a number in [0.0, 60.0], got {ramp_s!r}")
    return float(ramp_s)


def parse_param_at(spec: str) -> tuple[int, str, str]:
    """TICK:KEY=VALUE as (tick, key, value text); ConfigError naming what is wrong."""
    tick, colon, rest = spec.partition(":")
    key, eq, text = rest.partition("=")
    if not (colon and eq and tick.strip().isdigit() and key.strip()):
        raise ConfigError(f"scenario.params_at: {spec!r} must have the form TICK:KEY=VALUE")
    return int(tick), key.strip(), text.strip()


def with_values(cfg: Config, values: dict[str, Any]) -> Config:
    """cfg with each dotted key set to its (already checked) value."""
    sections: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        section, _, name = key.partition(".")
        sections.setdefault(section, {})[name] = value
    return dataclasses.replace(
        cfg, **{s: dataclasses.replace(getattr(cfg, s), **v) for s, v in sections.items()}
    )


def _blend(a: Any, b: Any, w: float) -> Any:
    if isinstance(a, tuple):
        return tuple(x + w * (y - x) for x, y in zip(a, b, strict=True))
    return a + w * (b - a)


class _Ramp(NamedTuple):
    start: Any
    end: Any
    k0: int
    n: int  # ticks; 0: at once


class LiveParams:
    """One service's live parameters: the changes it was asked for, taken at its next tick boundary.

    submit() comes from the shell's query thread; step(k) from the core at the top of tick k, with the
    p_plus now (a changed p_max or p_min starts from the one that binds), and gives the configuration
    for tick k when it changed. The schedule of scenario.params_at is taken at its ticks, so lockstep
    equals in process."""

    def __init__(self, cfg: Config, service: str) -> None:
        self.cfg, self.service, self.dt = cfg, service, cfg.robot.dt_s
        self.schedule: dict[int, list[tuple[str, Any, float]]] = {}
        for spec in cfg.scenario.params_at:
            tick, key, text = parse_param_at(spec)
            if service in owners(key):
                self.schedule.setdefault(tick, []).append((key, validate(cfg, key, text), cfg.live.ramp_s))
        self._pending: deque[tuple[str, Any, float]] = deque()
        self._lock = threading.Lock()
        self._ramps: dict[str, _Ramp] = {}
        self.taken: list[Change] = []
        self.param_tick = -1

    def owns(self, key: str) -> bool:
        return key in LIVE and self.service in LIVE[key].owners

    def submit(self, key: str, text: str, ramp_s: float | None = None) -> tuple[Any, float]:
        """Check a change (ConfigError with the reason) and queue it for the next tick: (value, ramp_s)."""
        if self.service not in owners(key):
            raise ConfigError(f"{key} is not the {self.service}'s: it belongs to {', '.join(owners(key))}")
        value = validate(self.cfg, key, text)
        ramp = self.cfg.live.ramp_s if ramp_s is None else check_ramp(ramp_s)
        with self._lock:
            self._pending.append((key, value, ramp))
        return value, ramp

    def step(self, k: int, p_plus: Any = None) -> Config | None:
        """The configuration for tick k if a change or a ramp moved it, else None."""
        if not self._ramps and k not in self.schedule and not self._pending:
            return None  # the common case, one tick in thousands: three lookups
        now = {} if p_plus is None else {"controller.p_max": max(p_plus), "controller.p_min": min(p_plus)}
        for key, value, ramp_s in self.schedule.get(k, ()):
            self._begin(k, key, value, ramp_s, now)
        while self._pending:
            with self._lock:
                key, value, ramp_s = self._pending.popleft()
            self._begin(k, key, value, ramp_s, now)
        values = {}
        for key, r in list(self._ramps.items()):
            w = 1.0 if r.n == 0 else min(1.0, (k - r.k0 + 1) / r.n)
            values[key] = r.end if w >= 1.0 else _blend(r.start, r.end, w)
            if w >= 1.0:
                del self._ramps[key]
        self.cfg = with_values(self.cfg, values)
        return self.cfg

    def _begin(self, k: int, key: str, value: Any, ramp_s: float, current: dict[str, float]) -> None:
        kind, start = LIVE[key].kind, get(self.cfg, key)
        if kind == BOUND and key in current:  # from the value that binds now: p_plus moves, never jumps
            start = (
                min(start, float(current[key])) if key.endswith("p_max") else max(start, float(current[key]))
            )
        seconds = {GAIN: ramp_s, BOUND: min(ramp_s, BOUND_S), LIMIT: 0.0}[kind]
        self._ramps[key] = _Ramp(start, value, k, round(seconds / self.dt))
        self.taken.append(Change(k, key, value, seconds))
        self.param_tick = k

    def table(self) -> list[dict[str, Any]]:
        """What `upaa param list` shows of this service's keys: value, range, kind."""
        out = []
        for key, live in LIVE.items():
            if self.service in live.owners:
                section, _, name = key.partition(".")
                f = {f.name: f for f in dataclasses.fields(getattr(self.cfg, section))}[name]
                value = get(self.cfg, key)
                out.append({"key": key, "value": list(value) if isinstance(value, tuple) else value,
                            "range": list(f.metadata.get("range", ("-inf", "inf"))), "kind": live.kind,
                            "owners": list(live.owners), "service": self.service})  # fmt: skip
        return out


def change_json(change: Change) -> str:
    return json.dumps(list(change.value) if isinstance(change.value, tuple) else change.value)
