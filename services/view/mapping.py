"""The view's pure core: a decoded message to the Rerun log calls it makes (entity, tick, values)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from upaa.common.tick import M_AXES
from upaa.common.wire.messages import (
    Kill,
    Lifecycle,
    Limits,
    Message,
    Reset,
    RobotState,
    Stop,
    Telemetry,
    Truth,
    Veto,
)

AXES = ("x", "y", "z")[:M_AXES]  # the admittance axes (docs/paper.md, "Axes")
# Per-axis time series: entity -> (message field, unit). One entity per quantity, one series per axis.
TELEMETRY_SERIES = {
    "power/p": "p",  # requested power xdot_i w_bar_i [W]
    "gamma/gamma": "gamma",  # valve gain, eq. (19)
    "gamma/gamma_star": "gamma_star",  # applied gain alpha Gamma
    "kp": "kp",  # stiffness [N/m], eqs. (6)/(23)
    "w_ff": "w_ff",  # feedforward [N], eqs. (6)/(23)
    "eps": "eps",  # eq. (5) [m/s]
    "force/w_ext": "w_ext",  # filtered, tared contact wrench the controller sees [N]
}
SERIES = (*TELEMETRY_SERIES, "power/p_plus", "force/sensor")  # every per-axis entity
SCALAR = ("tank/energy_j",)  # one series each
EVENTS = "events"


class LogCall(NamedTuple):
    """One Rerun log call: kind "scalars" (values: floats), "event" (values: (level, text)),
    "points" / "strip" (values: (n, 3) positions [m]) or "box" (values: (centre, half size) [m])."""

    entity: str
    tick: int  # the robot tick k (timeline "tick"); kill and reset: the newest tick seen
    kind: str
    values: Any


class Seen(NamedTuple):
    """What the event log remembers between messages."""

    tick: int = 0
    lifecycle: str = ""
    holds: int = 0


class Scene(NamedTuple):
    """What the 3D view needs besides the messages."""

    box_half_m: float  # the box's half edge [m] (scenario.box_size_m / 2)
    link_points: Callable[[np.ndarray], np.ndarray] | None = None  # actual_q -> (L, 3) joint origins [m]
    table: tuple[np.ndarray, np.ndarray] | None = None  # the table's centre and half sizes [m], if known


def static_calls(scene: Scene) -> list[LogCall]:
    """What does not change during a run (tick -1: logged as static)."""
    return [] if scene.table is None else [LogCall("world/table", -1, "box", scene.table)]


def ur10e_link_points() -> Callable[[np.ndarray], np.ndarray]:
    """The UR10e's joint origins, then its TCP, by pinocchio FK of actual_q (common/model/kinematics.py)."""
    import pinocchio as pin

    from upaa.common.model.kinematics import Ur10eKinematics

    kin = Ur10eKinematics()

    def points(q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(kin.model, kin.data, q)
        joints = [kin.data.oMi[i].translation for i in range(1, kin.model.njoints)]
        tcp = pin.updateFramePlacement(kin.model, kin.data, kin.frame_id).translation
        return np.array([np.zeros(3), *joints, tcp])

    return points


def _series(entity: str, tick: int, values: np.ndarray) -> LogCall:
    return LogCall(entity, tick, "scalars", tuple(float(v) for v in values))


def _telemetry(t: Telemetry) -> list[LogCall]:
    return [_series(e, t.seq, getattr(t, f)) for e, f in TELEMETRY_SERIES.items()]


def _limits(lim: Limits, seen: Seen) -> tuple[list[LogCall], Seen]:
    k, life = lim.seq, Lifecycle(lim.lifecycle).name
    calls = [
        _series("power/p_plus", k, lim.p_plus_w),
        _series("tank/energy_j", k, np.array([lim.tank_energy_j])),
    ]
    if life != seen.lifecycle:
        why = f" ({lim.hold_reason} stale)" if life == "HOLD" else f" ({lim.veto_reason})" if lim.veto else ""
        level = {"HOLD": "WARN", "STOPPED": "ERROR"}.get(life, "INFO")
        calls.append(
            LogCall(EVENTS, k, "event", (level, f"lifecycle {seen.lifecycle or '-'} -> {life}{why}"))
        )
    if lim.holds > seen.holds and life != "HOLD":  # a hold that began and ended between two samples
        calls.append(LogCall(EVENTS, k, "event", ("WARN", f"holds {seen.holds} -> {lim.holds}")))
    return calls, Seen(max(seen.tick, k), life, max(seen.holds, lim.holds))


def _state(s: RobotState, scene: Scene) -> list[LogCall]:
    calls = [_series("force/sensor", s.seq, s.actual_TCP_force[:M_AXES])]
    calls.append(LogCall("world/tcp", s.seq, "points", np.asarray(s.actual_TCP_pose[:3]).reshape(1, 3)))
    if scene.link_points is not None and len(s.actual_q) == 6:  # a UR10e (a point robot has 3)
        calls.append(LogCall("world/arm", s.seq, "strip", scene.link_points(np.asarray(s.actual_q))))
    return calls


def log_calls(msg: Message, seen: Seen, scene: Scene) -> tuple[list[LogCall], Seen]:
    """The log calls of one decoded message, and what the event log remembers after it."""
    if isinstance(msg, Telemetry):
        return _telemetry(msg), seen._replace(tick=max(seen.tick, msg.seq))
    if isinstance(msg, Limits):
        return _limits(msg, seen)
    if isinstance(msg, RobotState):
        return _state(msg, scene), seen._replace(tick=max(seen.tick, msg.seq))
    if isinstance(msg, Truth):
        half = np.full(3, scene.box_half_m)
        return [LogCall("world/box", msg.seq, "box", (np.asarray(msg.box_pos), half))], seen
    if isinstance(msg, Veto):
        return [LogCall(EVENTS, msg.seq, "event", ("ERROR", f"veto {msg.reason}"))], seen
    if isinstance(msg, Stop):
        return [
            LogCall(EVENTS, msg.seq, "event", ("ERROR", f"protective stop requested: {msg.reason}"))
        ], seen
    if isinstance(msg, Kill):
        return [LogCall(EVENTS, seen.tick, "event", ("ERROR", f"kill from {msg.source}: {msg.reason}"))], seen
    if isinstance(msg, Reset):
        return [LogCall(EVENTS, seen.tick, "event", ("INFO", f"reset from {msg.source}"))], seen
    return [], seen  # speedj, p_plus, status: not shown
