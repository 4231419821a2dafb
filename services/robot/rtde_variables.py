"""RTDE's variables: each name's type and how it is read from a RobotState, and the output recipes."""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from upaa.common.wire import messages as T
from upaa.common.wire.messages import RobotState

# Packet framing (docs/ur10e.md, "RTDE on the wire"): big-endian uint16 size (header included) + uint8 type.
HEADER = struct.Struct(">HB")
JOINT_RUNNING, JOINT_IDLE = 253, 255  # UR joint_mode codes (RTDE guide); not carried by RobotState
ROBOT_MODE_POWER_ON = 4  # docs/ur10e.md, "State codes"

FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
_VECTOR = {"VECTOR3D", "VECTOR6D", "VECTOR6INT32", "VECTOR6UINT32"}
Getter = Callable[[RobotState], Any]


def _vec6(a: np.ndarray) -> tuple[float, ...]:
    """Six doubles: a 3-joint (pointmass) vector is padded with zeros, a longer one truncated."""
    v = [float(x) for x in np.ravel(a)[:6]]
    return tuple(v + [0.0] * (6 - len(v)))


def _const(value: Any) -> Getter:
    return lambda _s: value


def _status_bits(s: RobotState) -> int:
    """robot_status_bits: bit 0 power on, bit 1 program running (RTDE guide)."""
    return int(s.robot_mode >= ROBOT_MODE_POWER_ON) | (int(s.runtime_state == T.RUNTIME_PLAYING) << 1)


def _output_table() -> dict[str, tuple[str, Getter]]:
    """Every output ur_rtde 1.6.5's RTDEReceiveInterface may request by default, and a few more.

    What RobotState carries is served from it; target_* mirror the actual values; ft_raw_wrench
    mirrors actual_TCP_force (base frame, not the raw tool frame); everything not simulated
    (currents, voltages, temperatures, I/O, registers, payload) is a constant zero.
    """
    z3, z6 = (0.0,) * 3, (0.0,) * 6
    t: dict[str, tuple[str, Getter]] = {
        "timestamp": ("DOUBLE", lambda s: float(s.timestamp)),
        "actual_q": ("VECTOR6D", lambda s: _vec6(s.actual_q)),
        "actual_qd": ("VECTOR6D", lambda s: _vec6(s.actual_qd)),
        "actual_TCP_pose": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_pose)),
        "actual_TCP_speed": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_speed)),
        "actual_TCP_force": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_force)),
        "target_q": ("VECTOR6D", lambda s: _vec6(s.actual_q)),
        "target_qd": ("VECTOR6D", lambda s: _vec6(s.actual_qd)),
        "target_TCP_pose": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_pose)),
        "target_TCP_speed": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_speed)),
        "ft_raw_wrench": ("VECTOR6D", lambda s: _vec6(s.actual_TCP_force)),
        "tcp_force_scalar": ("DOUBLE", lambda s: float(np.linalg.norm(_vec6(s.actual_TCP_force)[:3]))),
        "robot_mode": ("INT32", lambda s: int(s.robot_mode)),
        "safety_mode": ("INT32", lambda s: int(s.safety_mode)),
        "safety_status": ("INT32", lambda s: int(s.safety_mode)),
        "safety_status_bits": ("UINT32", lambda s: int(s.safety_status_bits)),
        "runtime_state": ("UINT32", lambda s: int(s.runtime_state)),
        "robot_status_bits": ("UINT32", _status_bits),
        "joint_mode": (
            "VECTOR6INT32",
            lambda s: (JOINT_RUNNING if s.robot_mode == T.ROBOT_MODE_RUNNING else JOINT_IDLE,) * 6,
        ),
        "speed_scaling": ("DOUBLE", _const(1.0)),
        "target_speed_fraction": ("DOUBLE", _const(1.0)),
    }
    for name in (
        "target_qdd",
        "target_current",
        "target_moment",
        "actual_current",
        "joint_control_output",
        "joint_temperatures",
        "actual_joint_voltage",
        "payload_inertia",
    ):
        t[name] = ("VECTOR6D", _const(z6))
    for name in ("actual_tool_accelerometer", "payload_cog", "elbow_position", "elbow_velocity"):
        t[name] = ("VECTOR3D", _const(z3))
    for name in (
        "actual_execution_time",
        "actual_momentum",
        "actual_main_voltage",
        "actual_robot_voltage",
        "actual_robot_current",
        "standard_analog_input0",
        "standard_analog_input1",
        "standard_analog_output0",
        "standard_analog_output1",
        "io_current",
        "payload",
        "tool_analog_input0",
        "tool_analog_input1",
        "tool_output_current",
        "tool_temperature",
        "joint_position_deviation_ratio",
        "collision_detection_ratio",
    ):
        t[name] = ("DOUBLE", _const(0.0))
    for name in ("actual_digital_input_bits", "actual_digital_output_bits"):
        t[name] = ("UINT64", _const(0))
    for name in (
        "analog_io_types",
        "tool_mode",
        "tool_analog_input_types",
        "script_control_line",
        "output_bit_registers0_to_31",
        "output_bit_registers32_to_63",
        "input_bit_registers0_to_31",
        "input_bit_registers32_to_63",
    ):
        t[name] = ("UINT32", _const(0))
    t["tool_output_voltage"] = ("INT32", _const(0))
    for i in range(48):
        for io in ("output", "input"):
            t[f"{io}_int_register_{i}"] = ("INT32", _const(0))
            t[f"{io}_double_register_{i}"] = ("DOUBLE", _const(0.0))
    for i in range(64, 128):
        for io in ("output", "input"):
            t[f"{io}_bit_register_{i}"] = ("BOOL", _const(False))
    return t


def _input_table() -> dict[str, str]:
    """The input names accepted by 'I' (the values reach only the server's on_inputs, a simulated UR)."""
    t = {
        "speed_slider_mask": "UINT32",
        "speed_slider_fraction": "DOUBLE",
        "external_force_torque": "VECTOR6D",
        "standard_analog_output_0": "DOUBLE",
        "standard_analog_output_1": "DOUBLE",
        "input_bit_registers0_to_31": "UINT32",
        "input_bit_registers32_to_63": "UINT32",
    }
    for name in (
        "standard_digital_output_mask",
        "standard_digital_output",
        "configurable_digital_output_mask",
        "configurable_digital_output",
        "tool_digital_output_mask",
        "tool_digital_output",
        "standard_analog_output_mask",
        "standard_analog_output_type",
    ):
        t[name] = "UINT8"
    for i in range(48):
        t[f"input_int_register_{i}"] = "INT32"
        t[f"input_double_register_{i}"] = "DOUBLE"
    for i in range(64, 128):
        t[f"input_bit_register_{i}"] = "BOOL"
    return t


OUTPUTS = _output_table()
INPUTS = _input_table()


@dataclass(frozen=True)
class Recipe:
    recipe_id: int
    names: tuple[str, ...]
    packer: struct.Struct  # recipe id, then the fields in recipe order
    getters: tuple[tuple[Getter, bool], ...]  # (getter, is_vector)
    period_s: float  # 1 / frequency, on the robot clock

    def packet(self, s: RobotState, registers: Mapping[str, Any] | None = None) -> bytes:
        """registers: values served by name instead of the state's getter (a simulated UR's registers)."""
        values: list[Any] = [self.recipe_id]
        for name, (get, vector) in zip(self.names, self.getters, strict=True):
            v = registers[name] if registers and name in registers else get(s)
            values.extend(v) if vector else values.append(v)
        body = self.packer.pack(*values)
        return HEADER.pack(HEADER.size + len(body), ord("U")) + body


def output_recipe(recipe_id: int, names: list[str], frequency_hz: float) -> Recipe:
    types = [OUTPUTS[n][0] for n in names]
    return Recipe(
        recipe_id,
        tuple(names),
        struct.Struct(">B" + "".join(FORMATS[t] for t in types)),
        tuple((OUTPUTS[n][1], t in _VECTOR) for n, t in zip(names, types, strict=True)),
        1.0 / frequency_hz,
    )
