"""Every message that travels between the processes, with RTDE's state codes (docs/architecture.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np

# RTDE state codes (docs/ur10e.md, "State codes").
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7

SAFETY_MODE_NORMAL = 1
SAFETY_MODE_REDUCED = 2
SAFETY_MODE_PROTECTIVE_STOP = 3

RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOPPED = 1 << 2
SAFETY_BIT_STOPPED_DUE_TO_SAFETY = 1 << 10


class SafetyCodes(NamedTuple):
    """The three state fields a UR sets together for its safety condition."""

    safety_mode: int
    safety_status_bits: int
    runtime_state: int


NORMAL = SafetyCodes(SAFETY_MODE_NORMAL, SAFETY_BIT_NORMAL, RUNTIME_PLAYING)
PROTECTIVE_STOPPED = SafetyCodes(
    SAFETY_MODE_PROTECTIVE_STOP,
    SAFETY_BIT_PROTECTIVE_STOPPED | SAFETY_BIT_STOPPED_DUE_TO_SAFETY,
    RUNTIME_STOPPED,
)


class Lifecycle(IntEnum):
    """INIT -> READY -> ARMED -> RUNNING; HOLD (a stale input) from RUNNING, back to ARMED by itself;
    STOPPED (a latched veto or protective stop) from anywhere."""

    INIT = 0
    READY = 1
    ARMED = 2
    RUNNING = 3
    STOPPED = 4
    HOLD = 5


# The five messages of every tick (state, speedj, limits, p_plus, telemetry) are NamedTuples, the rest
# frozen dataclasses: both are immutable, and a NamedTuple is made 2-3x faster, which a tick pays
# several times over (docs/performance.md). Change a field with msg._replace(field=value).


class RobotState(NamedTuple):
    """state(k): what the robot publishes each tick, with RTDE's field names.

    actual_TCP_force is the wrench the environment exerts on the tool [N, Nm], in the base
    frame, with the tool's gravity compensated (positive when the world pushes the tool
    along +axis). Pushing a box along +Y therefore reads Fy < 0.
    """

    timestamp: float  # robot clock [s]
    seq: int  # tick index k
    actual_q: np.ndarray  # (n,) [rad] (pointmass: Cartesian [m])
    actual_qd: np.ndarray  # (n,) [rad/s]
    actual_TCP_pose: np.ndarray  # (6,) position [m] and rotation vector [rad], base frame
    actual_TCP_speed: np.ndarray  # (6,) linear [m/s] and angular [rad/s]
    actual_TCP_force: np.ndarray  # (6,) [N, Nm]
    robot_mode: int = ROBOT_MODE_RUNNING
    safety_mode: int = SAFETY_MODE_NORMAL
    safety_status_bits: int = SAFETY_BIT_NORMAL
    runtime_state: int = RUNTIME_PLAYING


class SpeedJ(NamedTuple):
    """speedj(k): the joint-velocity command answering state(seq)."""

    seq: int  # seq of the state this command answers
    qd: np.ndarray  # (n,) joint velocity target [rad/s]
    a: float  # leading-axis acceleration [rad/s^2]
    t: float = 0.0  # URScript's optional duration [s]; 0 = until the next command


class Limits(NamedTuple):
    """limits(k): what the supervisor approved; it doubles as the heartbeat."""

    seq: int
    p_plus_w: np.ndarray  # (m,) approved power bound per axis [W], in [p_min, p_max]
    alpha: float  # tank-depletion gain in [0, 1] (Sec. V-A, footnote 2)
    phi: float  # tank-inflow gate in [0, 1] (eq. 16)
    tank_energy_j: float  # authoritative tank energy T after tick seq [J]
    lifecycle: Lifecycle = Lifecycle.RUNNING
    veto: bool = False
    veto_reason: str = ""
    hold_reason: str = ""  # in HOLD: the stale input ("state", "telemetry", "ft" or "heartbeat")
    holds: int = 0  # holds so far in this run
    basis_seq: int = -1  # the robot tick these limits judged: min(newest state seq, newest telemetry seq)


class PPlus(NamedTuple):
    """p_plus(k): the estimator's eq. (22) output."""

    seq: int
    p_plus_w: np.ndarray  # (m,) [W]


_NO_BIAS = np.zeros(3)
_NO_BIAS.flags.writeable = False  # the shared default of Telemetry.ft_bias: read-only


class Telemetry(NamedTuple):
    """telemetry(k): the controller's account of tick k, in the admittance state.

    The energies are cumulative, so a lost message loses nothing.
    """

    seq: int
    limits_seq: int  # seq of the limits this tick used
    running: bool  # the task clock and adaptation advanced this tick
    x: np.ndarray  # (m,) admittance pose [m]
    x_d: np.ndarray  # (m,) reference pose [m]
    xdot: np.ndarray  # (m,) admittance velocity [m/s]
    xdot_d: np.ndarray  # (m,) reference velocity [m/s]
    x_err: np.ndarray  # (m,) eq. (4) [m]
    eps: np.ndarray  # (m,) eq. (5) [m/s]
    w_ext: np.ndarray  # (m,) filtered, tared measured wrench [N]
    w_bar: np.ndarray  # (m,) active wrench, eq. (13) [N]
    kd: np.ndarray  # (m,) eq. (7) [N s/m]
    kp: np.ndarray  # (m,) stiffness used this tick [N/m]
    w_ff: np.ndarray  # (m,) feedforward used this tick [N]
    p: np.ndarray  # (m,) requested power xdot_i * w_bar_i [W]
    gamma: np.ndarray  # (m,) valve gain, eq. (19)
    gamma_star: np.ndarray  # (m,) applied gain alpha*Gamma, capped by the tank floor
    alpha: float
    w_c_star: np.ndarray  # (m,) applied wrench, eq. (21) [N]
    d: float  # dissipated power xdot^T Kd xdot [W]
    drawn_j: float  # cumulative energy drawn from the tank [J]
    stored_j: float  # cumulative energy offered to the tank (before the T+ cap) [J]
    tau_s: float = 0.0  # task clock after this tick [s]: x_d(tau) is the reference
    ft_stale: bool = False  # the F/T source went silent: the controller froze (the supervisor vetoes)
    ft_bias: np.ndarray = _NO_BIAS  # (m,) the F/T tare subtracted [N]
    param_tick: int = -1  # the tick of the newest live parameter change this controller took (-1: none)


@dataclass(frozen=True, slots=True)
class ParamChange:
    """A live parameter change a service took at tick seq (`upaa param set`, --param-at), for the record."""

    seq: int  # the service's tick at which it takes effect
    service: str
    key: str  # dotted, e.g. controller.beta_p
    value: str  # JSON of the new value (a number, or a list per axis)
    ramp_s: float  # how long it ramps [s]; 0: at once


@dataclass(frozen=True, slots=True)
class Stop:
    """Protective stop request."""

    seq: int
    reason: str


@dataclass(frozen=True, slots=True)
class Veto:
    """The supervisor latched a veto at tick seq."""

    seq: int
    reason: str  # short code, e.g. "power_margin"
    t_monotonic: float


@dataclass(frozen=True, slots=True)
class Kill:
    """Kill switch; t_monotonic is the sender's time.monotonic() when sent."""

    t_monotonic: float
    source: str
    reason: str


@dataclass(frozen=True, slots=True)
class Reset:
    """Explicit reset request that may clear a latched veto."""

    t_monotonic: float
    source: str


@dataclass(frozen=True, slots=True)
class Truth:
    """Simulation ground truth at tick seq."""

    seq: int
    box_pos: np.ndarray  # (3,) [m]


@dataclass(frozen=True, slots=True)
class Status:
    """A service's answer to its status query."""

    service: str
    lifecycle: Lifecycle
    ticks: int
    rejected: int
    deadline_misses: int
    last_error: str
    config_hash: str
    zid: str
    metrics: dict[str, float] = field(default_factory=dict)  # e.g. the robot's latency figures


Message = (
    RobotState
    | SpeedJ
    | Limits
    | PPlus
    | Telemetry
    | Stop
    | Veto
    | Kill
    | Reset
    | Truth
    | Status
    | ParamChange
)
