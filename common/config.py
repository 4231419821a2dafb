"""One configuration source: the defaults (Config), a TOML file, UPAA__* variables, --set; checked once."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from upaa.common import faults as fault_catalogue

ENV_PREFIX = "UPAA__"  # UPAA__TASK__SPEED=0.2 sets task.speed
AXES = 6  # Table I lists x, y, z, rx, ry, rz; the admittance runs on the first three


class ConfigError(ValueError):
    """A configuration key is unknown, mistyped or out of its valid range."""


def num(lo: float, hi: float, default: float) -> Any:
    return field(default=default, metadata={"range": (lo, hi)})


def vec(lo: float, hi: float, default: Sequence[float]) -> Any:
    """A per-axis vector; floats, as validation makes them, so that the defaults hash the same."""
    return field(default=tuple(float(v) for v in default), metadata={"range": (lo, hi), "vector": AXES})


def choice(default: str, *choices: str) -> Any:
    return field(default=default, metadata={"choices": (default, *choices)})


class FrictionPatch(NamedTuple):
    """A stretch of table with its own Coulomb mu, in box-centre travel along the push from its start."""

    start_m: float
    end_m: float
    mu: float


class MassStep(NamedTuple):
    """At sim time time_s the box gains added_kg (a load put on it; negative: taken off)."""

    time_s: float
    added_kg: float


BOX_MASS_RANGE = (0.05, 50.0)  # [kg], also for the box mass after every step
MU_RANGE = (0.0, 1.5)  # Coulomb mu, the box on the table or on a patch


def rows(kind: type[NamedTuple], *ranges: tuple[float, float]) -> Any:
    """A list of rows, each a list of numbers named and bounded as kind's fields (e.g. [[0.5, 1, 0.6]])."""
    return field(default=(), metadata={"rows": (kind, ranges)})


@dataclass(frozen=True)
class RobotConfig:
    id: str = "r0"
    env: str = choice("mujoco", "pointmass", "ur")  # ur: the real UR10e (`upaa run robot-ur`)
    dt_s: float = num(1e-4, 0.02, 0.002)  # 500 Hz (docs/ur10e.md, "The control period")
    physics_substep_s: float = num(1e-5, 0.001, 0.0005)
    watchdog_ms: float = num(2.0, 1000.0, 20.0)
    speedj_accel: float = num(0.1, 40.0, 20.0)  # a in speedj [rad/s^2]; ur_rtde allows [0, 40]
    accel_max: float = num(0.1, 40.0, 40.0)  # hard joint acceleration limit [rad/s^2]
    protective_stop_decel: float = num(0.1, 40.0, 15.0)  # fixed stop deceleration [rad/s^2]
    unlock_delay_s: float = num(0.0, 60.0, 5.0)  # UR refuses unlock for 5 s
    rtde_port: int = num(0, 65535, 0)  # 0 = no RTDE wire server (ur_rtde clients need 30004)
    ur_host: str = ""  # the real UR10e's address, for `upaa run robot-ur`
    ur_watchdog_hz: float = num(1.0, 500.0, 10.0)  # ur_rtde's setWatchdog(min_frequency); its default


@dataclass(frozen=True)
class ScenarioConfig:
    name: str = choice("pushing", "hrc")
    box_mass: float = num(*BOX_MASS_RANGE, 2.0)  # [kg] (Sec. VI-A)
    box_friction: float = num(*MU_RANGE, 0.3)  # Coulomb mu box-table (Sec. VI-A)
    # time-varying scenarios: (start_m, end_m, mu) along the push, and (time_s, added_kg)
    friction_patches: tuple = rows(FrictionPatch, (0.0, 20.0), (0.0, 20.0), MU_RANGE)
    mass_steps: tuple = rows(MassStep, (0.0, 3600.0), (-BOX_MASS_RANGE[1], BOX_MASS_RANGE[1]))
    box_size_m: float = num(0.05, 1.0, 0.2)
    tool_box_friction: float = num(0.0, 1.5, 0.0)  # frictionless pusher face
    initial_gap_m: float = num(0.0, 0.5, 0.0)  # tool face to box face at start
    human_peak_n: float = num(0.0, 300.0, 40.0)  # hrc: peak force against the motion
    human_start_s: float = num(0.0, 600.0, 5.0)
    human_ramp_s: float = num(0.0, 60.0, 1.5)
    human_hold_s: float = num(0.0, 600.0, 4.0)
    human_release_s: float = num(0.0, 60.0, 1.0)
    ft_noise_n: float = num(0.0, 10.0, 0.0)  # std of sensor noise [N]
    seed: int = num(0, 2**31 - 1, 0)
    # injected faults, NAME@START[+DURATION] each (common/faults.py, docs/faults.md); --fault appends
    faults: tuple = field(default=(), metadata={"faults": True})
    # live parameter changes at ticks, TICK:KEY=VALUE each (common/params.py); --param-at appends
    params_at: tuple = field(default=(), metadata={"params_at": True})


@dataclass(frozen=True)
class TaskConfig:
    speed: float = num(0.0, 1.0, 0.1)  # xdot_d along the push axis [m/s] (Sec. VI-A)
    distance: float = num(0.0, 20.0, 1.57)  # [m] (Sec. VI-A)
    axis: int = num(0, 2, 1)  # push along base Y
    back_and_forth: bool = False  # reverse at the end until duration_s (long pushes)
    duration_s: float = num(0.0, 3600.0, 0.0)  # 0 = until the reference has covered distance
    timeout_factor: float = num(1.0, 10.0, 3.0)  # give up at factor * nominal duration


@dataclass(frozen=True)
class ControllerConfig:
    kind: str = choice("upaa", "vaa", "standard")  # presets below; --controller sets it
    adaptation: str = choice("eq23", "eq6", "none")
    adapt_p_plus: bool = True
    mass_kg: tuple = vec(1e-3, 1e3, (7, 7, 7, 0.5, 0.5, 0.5))  # M (Table I)
    kp0: tuple = vec(0.0, 1e5, (20, 20, 20, 1, 1, 1))  # K_p,0 [N/m] (Table I)
    damping: str = choice("paper", "critical")  # eq. (7): 2 sqrt(Kp) or 2 sqrt(Kp M)
    delta: float = num(0.0, 100.0, 5.0)  # eq. (5) (Table I)
    beta_p: tuple = vec(0.0, 1e5, (0, 80, 0, 0, 0, 0))  # (Table I)
    gamma_p: tuple = vec(0.0, 1e5, (0, 8, 0, 0, 0, 0))
    beta_f: tuple = vec(0.0, 1e5, (0, 200, 0, 0, 0, 0))
    gamma_f: tuple = vec(0.0, 1e5, (0, 10, 0, 0, 0, 0))
    eta: float = num(0.0, 1.0, 0.0)  # eq. (16) (Table I)
    beta_c: tuple = vec(0.0, 1e3, (0, 0.4, 0, 0, 0, 0))  # eq. (22) (Table I)
    gamma_c: tuple = vec(0.0, 1e3, (0, 0.33, 0, 0, 0, 0))
    p_plus_law: str = choice("headroom", "literal")  # docs/paper.md, eq. (22)
    p_band_w: float = num(1e-6, 10.0, 0.1)  # headroom band of the literal->headroom fix [W]
    p_plus_initial: float = num(1e-6, 1e3, 0.4)  # [W] (Sec. VI-A)
    p_min: float = num(1e-6, 1e3, 0.1)  # [W]
    p_max: float = num(1e-6, 1e3, 5.0)  # application power limit [W]
    kp_max: tuple = vec(0.0, 1e6, (5000, 5000, 5000, 100, 100, 100))  # [N/m]
    w_ff_max_n: tuple = vec(0.0, 1e4, (200, 200, 200, 20, 20, 20))  # [N]
    force_limit_n: float = num(1.0, 1000.0, 140.0)  # ISO/TS 15066 quasi-static, hand
    max_x_err_m: float = num(1e-3, 10.0, 1.0)  # x_d pauses while |x_err| exceeds this
    max_track_err_m: float = num(1e-4, 0.1, 0.003)  # re-anchor when the arm lags the admittance by more [m]
    ik_damping: float = num(1e-6, 1.0, 0.01)  # DLS lambda
    ik_pos_gain: float = num(0.0, 500.0, 50.0)  # pose-tracking gain on the admittance [1/s]
    ik_rot_gain: float = num(0.0, 500.0, 50.0)  # orientation hold gain [1/s]


@dataclass(frozen=True)
class TankConfig:
    initial_j: float = num(0.0, 1e5, 25.0)  # T(0): the 1.57 m push needs 15-20 J (docs/paper.md)
    t_min_j: float = num(0.0, 1e5, 0.5)  # T-
    t_max_j: float = num(0.0, 1e6, 40.0)  # T+
    alpha_band_j: float = num(1e-6, 1e4, 1.0)  # alpha shapes 0 -> 1 over [T-, T- + band]
    phi_band_j: float = num(1e-6, 1e4, 1.0)  # phi shapes 1 -> 0 over [T+ - band, T+]


@dataclass(frozen=True)
class FtConfig:
    source: str = choice("rtde", "can")
    filter_hz: float = num(0.1, 250.0, 20.0)  # first-order low-pass cut-off [Hz]
    tare_ticks: int = num(1, 10000, 50)  # samples averaged for the tare before running
    can_interface: str = "slcan"
    can_channel: str = ""  # empty: the stand-in's emulated adapter
    can_bitrate: int = num(10_000, 1_000_000, 1_000_000)
    can_node_id: int = num(1, 127, 1)  # CANopen node id: TPDOs on 0x180 + id and 0x280 + id
    timeout_ms: float = num(1.0, 1000.0, 20.0)


@dataclass(frozen=True)
class SupervisorConfig:
    heartbeat_timeout_ms: float = num(2.0, 1000.0, 20.0)
    stale_ticks: int = num(1, 10000, 10)  # lockstep freshness, in ticks
    hold_max_ms: float = num(2.0, 10000.0, 250.0)  # a stale input this long latches (shorter: HOLD)
    resume_ticks: int = num(1, 100000, 50)  # fresh supervisor ticks before a HOLD re-arms by itself
    max_holds_per_min: int = num(0, 10000, 10)  # one more hold within a minute latches instead
    estimator_hold_s: float = num(0.0, 600.0, 0.5)  # hold the last p_plus, then decay
    estimator_decay_s: float = num(1e-3, 600.0, 2.0)  # time constant of the decay
    power_margin_w: float = num(0.0, 100.0, 2.0)  # measured F.v may exceed sum p_plus by this
    power_filter_s: float = num(0.0, 10.0, 0.05)  # low-pass of measured F.v: contact chatter is not power
    valve_tolerance_w: float = num(0.0, 10.0, 1e-6)
    energy_tolerance_j: float = num(0.0, 100.0, 1e-3)
    tcp_speed_max: float = num(0.0, 5.0, 0.5)  # [m/s]
    contact_force_max_n: float = num(0.0, 1000.0, 150.0)  # URSim's tool force default
    workspace_min: tuple = field(default=(-1.6, -1.6, -0.3))  # [m]
    workspace_max: tuple = field(default=(1.6, 2.2, 1.5))  # [m]


@dataclass(frozen=True)
class LiveConfig:
    ramp_s: float = num(0.0, 60.0, 0.5)  # `upaa param set` and --param-at: a gain ramps over this [s]


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = RobotConfig()
    scenario: ScenarioConfig = ScenarioConfig()
    task: TaskConfig = TaskConfig()
    controller: ControllerConfig = ControllerConfig()
    tank: TankConfig = TankConfig()
    ft: FtConfig = FtConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    live: LiveConfig = LiveConfig()

    def __post_init__(self) -> None:
        c, t = self.controller, self.tank
        if not c.p_min <= c.p_plus_initial <= c.p_max:
            raise ConfigError(
                "controller.p_plus_initial must satisfy p_min <= p_plus_initial <= p_max, got "
                f"{c.p_min} <= {c.p_plus_initial} <= {c.p_max}"
            )
        if not t.t_min_j < t.t_max_j:
            raise ConfigError(f"tank.t_min_j must be below tank.t_max_j, got {t.t_min_j}, {t.t_max_j}")
        if not t.t_min_j < t.initial_j <= t.t_max_j:  # a tank that starts at T- could never inject
            raise ConfigError(
                f"tank.initial_j must lie in (tank.t_min_j, tank.t_max_j] = "
                f"({t.t_min_j}, {t.t_max_j}], got {t.initial_j}"
            )
        s = self.supervisor
        if not s.heartbeat_timeout_ms <= s.hold_max_ms:
            raise ConfigError(
                "supervisor.hold_max_ms must be at least supervisor.heartbeat_timeout_ms, got "
                f"{s.hold_max_ms} < {s.heartbeat_timeout_ms}"
            )
        over = [i for i, (lo, hi) in enumerate(zip(c.kp0, c.kp_max, strict=True)) if lo > hi]
        if over:
            i = over[0]
            raise ConfigError(
                f"controller.kp0 must not exceed controller.kp_max on any axis, got kp0[{i}] = "
                f"{c.kp0[i]} > kp_max[{i}] = {c.kp_max[i]}"
            )
        if any(lo >= hi for lo, hi in zip(s.workspace_min, s.workspace_max, strict=True)):
            raise ConfigError(
                "supervisor.workspace_min must be below supervisor.workspace_max on every axis, got "
                f"{list(s.workspace_min)} and {list(s.workspace_max)}"
            )
        _check_varying(self.scenario, self.task)
        if self.ft.source != "can" and fault_catalogue.schedule(self.scenario.faults, "ft.silent"):
            raise ConfigError('scenario.faults: ft.silent needs the CAN F/T sensor (ft.source = "can")')

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def hash(self) -> str:
        """A short digest every service compares before it reports READY."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=list).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# Presets: the three controllers of Sec. VI-A are configurations of one core.
CONTROLLER_PRESETS: dict[str, dict[str, Any]] = {
    "standard": {"adaptation": "none", "adapt_p_plus": False},
    "vaa": {"adaptation": "eq6", "adapt_p_plus": False},  # ref. [19]
    "upaa": {"adaptation": "eq23", "adapt_p_plus": True},
}


def _check_varying(s: ScenarioConfig, task: TaskConfig) -> None:
    """Patches in order, apart, on the table the push covers; the box mass in range after every step."""
    key = "scenario.friction_patches"
    for i, p in enumerate(s.friction_patches):
        if not 0.0 <= p.start_m < p.end_m <= task.distance:
            raise ConfigError(
                f"{key}[{i}] must satisfy 0 <= start_m < end_m <= task.distance = {task.distance} "
                f"(the table the push covers), got start_m {p.start_m}, end_m {p.end_m}"
            )
        if i and p.start_m < s.friction_patches[i - 1].end_m:
            raise ConfigError(
                f"{key}[{i}] overlaps {key}[{i - 1}]: patches must be in order and apart, got start_m "
                f"{p.start_m} < end_m {s.friction_patches[i - 1].end_m}"
            )
    key, mass, lo, hi = "scenario.mass_steps", s.box_mass, *BOX_MASS_RANGE
    for i, m in enumerate(s.mass_steps):
        if i and m.time_s <= s.mass_steps[i - 1].time_s:
            raise ConfigError(f"{key}[{i}].time_s must come after {key}[{i - 1}].time_s, got {m.time_s}")
        mass += m.added_kg
        if not lo <= mass <= hi:
            raise ConfigError(
                f"{key}[{i}] takes the box mass to {mass:g} kg; scenario.box_mass plus the steps so far "
                f"must stay in [{lo}, {hi}]"
            )


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def dump_toml(cfg: Config) -> str:
    """The merged configuration as TOML that load_config reads back to the same hash."""
    lines = []
    for section, values in cfg.to_dict().items():
        lines.append(f"[{section}]")
        lines += [f"{name} = {_toml_value(value)}" for name, value in values.items()]
        lines.append("")
    return "\n".join(lines)


def parse_value(text: str) -> Any:
    """A --set value as TOML would read it; bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _set_dotted(tree: dict[str, Any], key: str, value: Any) -> None:
    section, _, name = key.partition(".")
    if not name or "." in name:
        raise ConfigError(f"key {key!r} must have the form SECTION.NAME")
    tree.setdefault(section, {})[name] = value


def _check_field(key: str, f: dataclasses.Field, value: Any) -> Any:
    meta, default = f.metadata, f.default
    if "faults" in meta:
        return _check_faults(key, value)
    if "params_at" in meta:
        return _check_params_at(key, value)
    if "rows" in meta:
        return _check_rows(key, value, *meta["rows"])
    if "choices" in meta:
        if value not in meta["choices"]:
            raise ConfigError(f"{key} must be one of {list(meta['choices'])}, got {value!r}")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        size = meta.get("vector", len(default))
        if isinstance(value, int | float) and not isinstance(value, bool):
            value = [value] * size
        if not isinstance(value, list | tuple) or len(value) != size:
            raise ConfigError(f"{key} must be a number or a list of {size} numbers, got {value!r}")
        lo, hi = meta.get("range", (-math.inf, math.inf))
        return tuple(_check_number(f"{key}[{i}]", v, lo, hi, float) for i, v in enumerate(value))
    lo, hi = meta["range"]
    return _check_number(key, value, lo, hi, type(default))


def _check_faults(key: str, value: Any) -> tuple[str, ...]:
    """A list of fault specs, each NAME@START or NAME@START+DURATION (common/faults.py)."""
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a list of strings NAME@START[+DURATION], got {value!r}")
    for spec in value:
        try:
            fault_catalogue.parse(spec)
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from None
    return tuple(value)


def _check_params_at(key: str, value: Any) -> tuple[str, ...]:
    """A list of TICK:SECTION.NAME=VALUE strings; whether each key may change live, and its value, are
    checked where they are applied (common/params.py), against the configuration they change."""
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{key} must be a list of strings TICK:KEY=VALUE, got {value!r}")
    for spec in value:
        tick, colon, rest = spec.partition(":")
        if not (colon and tick.strip().isdigit() and "." in rest.partition("=")[0] and "=" in rest):
            raise ConfigError(f"{key}: {spec!r} must have the form TICK:SECTION.NAME=VALUE")
    return tuple(value)


def _check_rows(key: str, value: Any, kind: type[NamedTuple], ranges: Sequence[tuple[float, float]]) -> tuple:
    """A list of rows of len(ranges) numbers each, the i-th in ranges[i], as a tuple of kind."""
    names = list(kind._fields)
    if not isinstance(value, list | tuple) or not all(
        isinstance(r, list | tuple) and len(r) == len(names) for r in value
    ):
        raise ConfigError(f"{key} must be a list of [{', '.join(names)}] rows, got {value!r}")
    return tuple(
        kind(
            *(
                _check_number(f"{key}[{i}].{n}", v, *rng, float)
                for n, v, rng in zip(names, row, ranges, strict=True)
            )
        )
        for i, row in enumerate(value)
    )


def with_faults(cfg: Config, specs: Sequence[str], params_at: Sequence[str] = ()) -> Config:
    """cfg with specs appended to scenario.faults (what --fault does) and params_at to scenario.params_at
    (--param-at), checked as every key is."""
    if not specs and not params_at:
        return cfg
    tree = cfg.to_dict()
    tree["scenario"]["faults"] = [*cfg.scenario.faults, *specs]
    tree["scenario"]["params_at"] = [*cfg.scenario.params_at, *params_at]
    return from_tree(tree)


def _check_number(key: str, value: Any, lo: float, hi: float, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} must be a number in [{lo}, {hi}], got {value!r}")
    if kind is int and float(value) != int(value):
        raise ConfigError(f"{key} must be a whole number in [{lo}, {hi}], got {value!r}")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"{key} must be in [{lo}, {hi}], got {value!r}")
    return kind(value)


def _build_section(name: str, cls: type, values: Mapping[str, Any]) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key {name}.{unknown[0]}; valid keys: {sorted(fields)}")
    return cls(**{k: _check_field(f"{name}.{k}", fields[k], v) for k, v in values.items()})


def from_tree(tree: Mapping[str, Any]) -> Config:
    sections = {f.name: f.type for f in dataclasses.fields(Config)}
    unknown = sorted(set(tree) - set(sections))
    if unknown:
        raise ConfigError(f"unknown section {unknown[0]!r}; valid sections: {sorted(sections)}")
    classes = {f.name: type(f.default) for f in dataclasses.fields(Config)}
    return Config(**{name: _build_section(name, classes[name], tree.get(name, {})) for name in classes})


def read_toml(path: str | Path) -> dict[str, Any]:
    """A configuration file as a tree of sections; ConfigError if it is missing or not TOML."""
    file = Path(path)
    try:
        return tomllib.loads(file.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"config file {file} does not exist") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {file} is not valid TOML: {exc}") from exc


def load_config(
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    environ: Mapping[str, str] | None = None,
    controller: str | None = None,
) -> Config:
    """Merge, in this order: the defaults (Config()), the file at path, the environment, the
    controller preset and --set KEY=VALUE.

    The preset (standard, vaa, upaa) sets controller.adaptation and adapt_p_plus; it applies
    only when a controller is named by the argument, --set controller.kind or the environment.
    """
    tree: dict[str, Any] = {} if path is None else read_toml(path)
    env = os.environ if environ is None else environ
    for name, text in sorted(env.items()):
        if name.startswith(ENV_PREFIX):
            key = name[len(ENV_PREFIX) :].lower().replace("__", ".")
            _set_dotted(tree, key, parse_value(text))
    sets = []
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"--set takes KEY=VALUE, got {item!r}")
        sets.append((key.strip(), parse_value(text.strip())))
    # A preset applies only when named here (argument, --set or environment): a file is complete.
    env_kind = env.get(f"{ENV_PREFIX}CONTROLLER__KIND")
    kind = controller or dict(sets).get("controller.kind") or (parse_value(env_kind) if env_kind else None)
    if kind is not None:
        if kind not in CONTROLLER_PRESETS:
            raise ConfigError(f"controller.kind must be one of {list(CONTROLLER_PRESETS)}, got {kind!r}")
        for name, value in {"kind": kind, **CONTROLLER_PRESETS[kind]}.items():
            _set_dotted(tree, f"controller.{name}", value)
    for key, value in sets:
        _set_dotted(tree, key, value)
    return from_tree(tree)
