"""Fault injection: the catalogue of faults, the NAME@START[+DURATION] syntax, and when each is active."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

# The faults' own figures (docs/faults.md)
FT_BIAS_N = 15.0  # ft.bias: added to every force axis of the sensor [N]
OVERSPEED = 1.0  # robot.overspeed: joint 0 driven at this [rad/s; m/s on the point mass]
LEAK_SPEED_M_S = 0.4  # robot.power_leak: the TCP speed the stuck servo keeps (below tcp_speed_max)
NEVER_SENT = 2**31  # controller.stale_limits: added to the limits seq it cites
OUT_OF_RANGE_FACTOR = 2.0  # estimator.out_of_range: publishes this times p_max
SLOW_S = 0.003  # controller.slow: each answer takes this long, longer than the 2 ms period [s]


@dataclass(frozen=True)
class Fault:
    name: str
    service: str  # the process it is injected in
    does: str
    expected: str
    veto: str  # the veto reason it must latch; "" when it must not veto


CATALOGUE: tuple[Fault, ...] = (
    Fault("controller.exceed_valve", "controller", "applies gamma* = 1 whatever the valve says",
          "veto valve", "valve"),
    Fault("controller.underreport_energy", "controller", "reports half the energy it drew",
          "veto energy_mismatch", "energy_mismatch"),
    Fault("controller.stale_limits", "controller", "cites a limits seq that was never sent",
          "veto unknown_limits_seq", "unknown_limits_seq"),
    Fault("controller.ignore_alpha", "controller", "applies alpha = 1 whatever the tank says",
          "no veto: the draw cap holds T at T- exactly (in process, lockstep)", ""),
    Fault("controller.slow", "controller", f"takes {SLOW_S * 1e3:g} ms over each state (a starved process)",
          "no veto: realtime holds on telemetry about old ticks; in process and lockstep unchanged", ""),
    Fault("robot.nonfinite_state", "robot", "NaN in actual_TCP_force", "veto nonfinite_state",
          "nonfinite_state"),
    Fault("robot.overspeed", "robot", f"drives joint 0 at {OVERSPEED} rad/s (m/s) while moving",
          "veto tcp_speed", "tcp_speed"),
    Fault("robot.protective_stop", "robot", "the stand-in raises its protective stop",
          "veto robot_protective_stop", "robot_protective_stop"),
    Fault("robot.power_leak", "robot",
          f"a stuck servo: ignores speedj and keeps the TCP at {LEAK_SPEED_M_S} m/s",
          "veto measured_power", "measured_power"),
    Fault("robot.lost_speedj", "robot",
          "drops every speedj, as a link whose commands all come stale: the watchdog stops the arm",
          "no veto: the controller re-anchors where the arm stopped; the push goes on when it clears", ""),
    Fault("supervisor.stale_state", "supervisor",
          "judges state(k) stale, as when a host stall delays it (its age: the time since the window began)",
          "no veto: a HOLD (state), the arm stops, and the run re-arms by itself when it clears; "
          "longer than hold_max_ms it latches stale_state", ""),
    Fault("estimator.out_of_range", "estimator", f"publishes p_plus = {OUT_OF_RANGE_FACTOR:g} p_max",
          "no veto: the supervisor clamps p_plus to p_max", ""),
    Fault("estimator.silent", "estimator", "stops publishing",
          "no veto: p_plus held estimator_hold_s, then decays to p_plus_initial", ""),
    Fault("ft.bias", "robot", f"+{FT_BIAS_N:g} N on every force axis of the F/T sensor",
          "no veto: tared out when it starts at 0 (before the tare window ends)", ""),
    Fault("ft.silent", "robot", "the CAN F/T sensor stops answering (ft.source = \"can\")",
          "veto stale_ft", "stale_ft"),
)  # fmt: skip
BY_NAME = {f.name: f for f in CATALOGUE}


@dataclass(frozen=True)
class Window:
    """Active over [start_s, end_s) of tick time k * dt since the run's tick 0; end_s = inf persists."""

    start_s: float
    end_s: float = math.inf

    def covers(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def _seconds(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"fault {spec!r}: {what} must be seconds >= 0, got {text!r}")
    return value


def parse(spec: str) -> tuple[str, Window]:
    """NAME@START (persists) or NAME@START+DURATION (clears at START + DURATION) -> (name, window).

    ValueError names the valid faults."""
    name, at, when = spec.strip().partition("@")
    if name not in BY_NAME:
        raise ValueError(f"unknown fault {name!r}; valid faults: {', '.join(BY_NAME)} (--fault list)")
    if not at:
        raise ValueError(f"fault {spec!r} must be NAME@START or NAME@START+DURATION (seconds)")
    start, plus, duration = when.partition("+")
    start_s = _seconds(start, "START", spec)
    end_s = start_s + _seconds(duration, "DURATION", spec) if plus else math.inf
    return name, Window(start_s, end_s)


class Schedule:
    """When one fault is active: a few windows, checked without allocating (the 500 Hz path)."""

    def __init__(self, windows: Sequence[Window]) -> None:
        self.windows = tuple(windows)

    def active(self, t_s: float) -> bool:
        return self.since(t_s) is not None

    def since(self, t_s: float) -> float | None:
        """Seconds since the window that covers t_s began, None when none does."""
        for w in self.windows:
            if w.covers(t_s):
                return t_s - w.start_s
        return None


def schedule(specs: Sequence[str], name: str) -> Schedule | None:
    """The schedule of fault name in the configured specs, or None when it is not configured."""
    assert name in BY_NAME, name
    windows = [w for n, w in map(parse, specs) if n == name]
    return Schedule(windows) if windows else None


def active(sched: Schedule | None, t_s: float) -> bool:
    """Whether a core's fault is active at tick time t_s (False at no cost when it is not configured)."""
    return sched is not None and sched.active(t_s)


def since(sched: Schedule | None, t_s: float) -> float | None:
    """Seconds since a core's fault became active at tick time t_s; None when it is not active."""
    return None if sched is None else sched.since(t_s)


def table() -> str:
    """The catalogue as `--fault list` prints it."""
    rows = [("fault", "service", "what it does", "expected"), *((f.name, f.service, f.does, f.expected)
                                                                for f in CATALOGUE)]  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3] for r in rows]
    syntax = "usage: --fault NAME@START (persists) or NAME@START+DURATION (clears), seconds since tick 0"
    return "\n".join([*lines, "", syntax])
