"""ur_rtde's control-script register protocol, run natively (no URScript) by a simulated UR."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from upaa.common.wire.messages import SpeedJ

# The protocol (docs/real_ur10e.md, "The simulated UR"): ur_rtde writes a command code into
# input_int_register_0 and its arguments into input_double_register_0.., the script answers in
# output_int_register_0: READY for a command, DONE after a non-realtime one until ur_rtde writes
# NO_CMD again. Registers are offset by the script's reg_offset_int / reg_offset_float (0 or 24).
READY, DONE = 1, 2
NO_CMD, SPEEDJ, PROTECTIVE_STOP, SPEED_STOP, SET_WATCHDOG, STOP_SCRIPT = 0, 9, 31, 15, 35, 255
# codes the script answers READY right away, without the DONE handshake (its realtime commands)
REALTIME = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
MARKER = 'textmsg("RTDE Control Script Loaded'  # the line that identifies ur_rtde's script
_OFFSET = re.compile(r"global reg_offset_int\s*=\s*(\d+)")


@dataclass
class ScriptCounters:
    programs: int = 0  # ur_rtde control scripts started
    foreign_programs: int = 0  # other programs received: not run
    commands: int = 0  # commands acted on (realtime ones once per arrival)
    unsupported: int = 0  # codes this emulation does not carry out (answered DONE, as the script does)
    watchdog_stops: int = 0  # rtde_set_watchdog tripped: the program stopped
    late_cycles: int = 0  # cycles run after their deadline, which the watchdog does not count


class Cycle(NamedTuple):
    """What one controller cycle asks of the arm."""

    speedj: SpeedJ | None  # the speed thread's speedj(qd, a, t), re-issued every cycle while speeding
    stop_a: float | None  # speedStop's stopj(a) [rad/s^2]
    protective: bool  # triggerProtectiveStop


def is_control_script(program: str) -> bool:
    return MARKER in program


class ControlScript:
    """The state of ur_rtde's control script on a simulated UR; pure: the caller brings the registers.

    - load(program): a new program replaces the running one; only ur_rtde's script runs;
    - write(values): one RTDE input packet; any write of the command register kicks the watchdog;
    - cycle(seq): one 2 ms controller cycle, as the script's main loop and speed thread.
    """

    def __init__(self, dt_s: float) -> None:
        self.dt = dt_s
        self.counters = ScriptCounters()
        self.registers: dict[str, object] = {}
        self.offset = 0
        self.running = False
        self.stop_reason = "no program"
        self.seq = 0  # the current cycle
        self.kick_seq = 0  # the watchdog counts from this cycle: the last write seen, or a late cycle
        self.write_seq = 0  # the last cycle that saw a write of the command register
        self._reset()

    def _reset(self) -> None:
        self.executing = False
        self.out_int0 = 0
        self.watchdog_hz = 0.0
        self.kicked = False  # the command register was written since the last cycle
        self.speed: tuple[np.ndarray, float, float] | None = None  # the speed thread's (qd, a, t)

    # -- inputs ---------------------------------------------------------------------------------
    def load(self, program: str) -> bool:
        """Start ur_rtde's control script (True), or refuse any other program (False)."""
        self.stop("replaced by a new program")
        if not is_control_script(program):
            self.counters.foreign_programs += 1
            return False
        match = _OFFSET.search(program)
        self.offset = int(match.group(1)) if match else 0
        self.running, self.stop_reason = True, ""
        self.counters.programs += 1
        self.out_int0 = READY
        return True

    def stop(self, reason: str) -> None:
        """The program ends (dashboard stop, watchdog, protective stop, stopScript): no more motion."""
        if self.running:
            self.running, self.stop_reason = False, reason
        self._reset()

    def write(self, values: dict[str, object]) -> None:
        self.registers.update(values)
        if self._int_name(0) in values:
            self.kicked = True

    def outputs(self) -> dict[str, object]:
        return {f"output_int_register_{self.offset}": self.out_int0}

    # -- one controller cycle -------------------------------------------------------------------
    def cycle(self, seq: int, late: bool = False) -> Cycle:
        """late: this cycle ran a whole cycle or more after its deadline (the simulated controller
        stalled: its host is loaded). It counts as a kick: a stalled controller cannot tell a late
        client from itself, as the packets that came meanwhile may still be unread."""
        self.seq = seq
        if self.kicked:
            self.write_seq = seq
        if self.kicked or late:
            self.kick_seq, self.kicked = seq, False
            self.counters.late_cycles += int(late)
        if not self.running:
            return Cycle(None, None, False)
        if self.watchdog_hz > 0.0 and (seq - self.kick_seq) * self.dt > 1.0 / self.watchdog_hz + 1e-9:
            self.counters.watchdog_stops += 1
            self.stop(f"watchdog: no update of {self._int_name(0)} within 1/{self.watchdog_hz:g} s")
            return Cycle(None, None, False)
        cmd = int(self._int(0))
        stop_a, protective = None, False
        if cmd in REALTIME:
            self._realtime(cmd)
            self.out_int0 = READY
        elif cmd == NO_CMD:
            self.executing, self.out_int0 = False, READY
        elif not self.executing:
            self.executing = True
            self.counters.commands += 1
            stop_a, protective = self._command(cmd)
            self.out_int0 = DONE
        speedj = None
        if self.speed is not None and self.running:
            qd, a, t = self.speed
            speedj = SpeedJ(seq, qd, a, t)
        return Cycle(speedj, stop_a, protective)

    def _realtime(self, cmd: int) -> None:
        if cmd != SPEEDJ:
            self.counters.unsupported += 1
            return
        self.counters.commands += 1
        qd = np.array([self._double(i) for i in range(6)])
        self.speed = (qd, self._double(6), self._double(7))

    def _command(self, cmd: int) -> tuple[float | None, bool]:
        if cmd == SPEED_STOP:
            self.speed = None
            return self._double(0), False
        if cmd == SET_WATCHDOG:
            hz = self._double(0)
            self.watchdog_hz = hz if math.isfinite(hz) and hz > 0.0 else 0.0
            self.kick_seq = self.seq
        elif cmd == PROTECTIVE_STOP:
            self.speed = None
            return None, True
        elif cmd == STOP_SCRIPT:
            self.stop("stopScript")
        else:
            self.counters.unsupported += 1
        return None, False

    # -- registers ------------------------------------------------------------------------------
    def _int_name(self, i: int) -> str:
        return f"input_int_register_{self.offset + i}"

    def _int(self, i: int) -> int:
        return int(self.registers.get(self._int_name(i), 0))  # type: ignore[call-overload]

    def _double(self, i: int) -> float:
        return float(self.registers.get(f"input_double_register_{self.offset + i}", 0.0))  # type: ignore[arg-type]
