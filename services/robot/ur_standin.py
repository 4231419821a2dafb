"""`upaa run robot --as-ur`: the MuJoCo stand-in as a bare simulated UR (RTDE, dashboard, script port)."""

from __future__ import annotations

import collections
import logging
import signal
import sys
import threading
import time

import numpy as np

from upaa.common.config import Config
from upaa.common.wire.messages import (
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_MODE_PROTECTIVE_STOP,
    RobotState,
)
from upaa.services.robot import ur_ports
from upaa.services.robot.core import RtdeCore
from upaa.services.robot.rtde_server import RtdeServer
from upaa.services.robot.ur_script import ControlScript

log = logging.getLogger("upaa.robot.as-ur")

RTDE_PORT = 30004  # fixed in ur_rtde 1.6.5
POLYSCOPE = (5, 20, 0, 0)  # the RTDE server's controller version, also the dashboard's PolyScope version
SERIAL = "20255300001"  # a made-up e-Series serial number
STILL_QD = 1e-3  # [rad/s] every joint slower than this: the arm is at rest
BOX_LOG_CYCLES = 25  # the box position is logged every 50 ms of controller time (there is no robot/truth)
UNLOCK_REFUSED = (
    "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop "
    "before unlocking"
)


class SimulatedUr:
    """RtdeCore driven as a UR controller drives its arm: ur_rtde's control script (ur_script.py) acts on
    the core once a cycle, the dashboard reads and unlocks it; one lock orders the cycle and the dashboard."""

    def __init__(self, core: RtdeCore) -> None:
        self.core = core
        self.script = ControlScript(core.dt)
        self.lock = threading.Lock()
        self.inputs: collections.deque[dict[str, object]] = collections.deque()  # from the RTDE thread
        self.programs: collections.deque[str] = collections.deque()  # from the script port
        self.state = core.reset()
        self.stopped_t: float | None = None  # controller time of the last program stop, until the arm rests
        self.stop_lead = 0.0  # the leading joint's commanded speed when that stop began [rad/s]
        self.zero_t: float | None = None  # controller time at which the stop's command reached zero

    # -- one controller cycle --------------------------------------------------------------------
    def tick(self, late: bool = False) -> RobotState:
        """One controller cycle; late: it ran after its deadline (see ControlScript.cycle)."""
        with self.lock:
            while self.programs:
                program = self.programs.popleft()
                if self.core.protective:  # a UR does not start a program while protective stopped
                    continue
                if not self.script.load(program):
                    log.warning("script port: not ur_rtde's control script, not run (%d B)", len(program))
            while self.inputs:
                self.script.write(self.inputs.popleft())
            was_running, qd_before = self.script.running, self.core.qd_cmd  # the ramp makes a new array
            cycle = self.script.cycle(self.core.seq, late)
            if cycle.protective:
                self.core.protective_stop()
            if cycle.stop_a is not None:
                self.core.speed_stop(cycle.stop_a)
            state = self.core.tick(cycle.speedj, self.script.running, False)
            if self.core.protective:
                self.script.stop("protective stop")  # the program stops with the arm
            self._log_stop(was_running, state, qd_before)
            runtime = RUNTIME_PLAYING if self.script.running else RUNTIME_STOPPED
            self.state = state._replace(runtime_state=runtime)
            return self.state

    def _log_stop(self, was_running: bool, state: RobotState, qd_before: np.ndarray) -> None:
        """A program stop, and then when the arm is at rest (its command at zero, every joint measured
        still), in controller time, with the command's ramp: the tests read these lines."""
        s, dt = self.script, self.core.dt
        if was_running and not s.running:
            self.stopped_t, self.stop_lead = s.seq * dt, float(np.abs(qd_before).max())
            log.info("program stopped at t=%.3f s (%s); watchdog counted from t=%.3f s; last command "
                     "register write at t=%.3f s; %d late cycles so far", s.seq * dt, s.stop_reason,
                     s.kick_seq * dt, s.write_seq * dt, s.counters.late_cycles)  # fmt: skip
        if self.stopped_t is None:
            return
        t = (self.core.seq - 1) * dt  # the start of the tick that ended in this state, as s.seq * dt is taken
        if self.zero_t is None and not self.core.qd_cmd.any():
            self.zero_t = t
        if self.zero_t is not None and np.all(np.abs(state.actual_qd) < STILL_QD):
            log.info("arm at rest at t=%.3f s, %.1f ms after the program stop at t=%.3f s (the command "
                     "ramped from %.4f rad/s to zero in %.1f ms)", t, 1e3 * (t - self.stopped_t),
                     self.stopped_t, self.stop_lead, 1e3 * (self.zero_t - self.stopped_t))  # fmt: skip
            self.stopped_t = self.zero_t = None

    # -- the dashboard ---------------------------------------------------------------------------
    def answer(self, line: str) -> str:
        """A UR10e e-Series dashboard server's reply to one command line (the subset ur_rtde uses)."""
        cmd = line.strip()
        with self.lock:
            s, running = self.state, self.script.running
            if cmd == "unlock protective stop":
                return self._unlock()
            if cmd == "stop":
                if not running:
                    return "Failed to execute: stop"
                self.script.stop("dashboard stop")
                return "Stopped"
        fixed = {
            "PolyscopeVersion": "URSoftware {}.{}.{}.{} (stand-in)".format(*POLYSCOPE),
            "get serial number": SERIAL,
            "get robot model": "UR10",
            "is in remote control": "true",
            "robotmode": "Robotmode: " + ("RUNNING" if s.robot_mode == ROBOT_MODE_RUNNING else "IDLE"),
            "safetymode": "Safetymode: " + _safety(s),
            "safetystatus": "Safetystatus: " + _safety(s),
            "programState": ("PLAYING" if running else "STOPPED") + " <unnamed>",
            "running": f"Program running: {str(running).lower()}",
            "close popup": "closing popup",
            "close safety popup": "closing safety popup",
            "quit": "Disconnected",
        }
        if cmd in fixed:
            return fixed[cmd]
        if cmd.startswith("addToLog"):
            return "Added log message"
        return f"could not understand: '{cmd}'"

    def _unlock(self) -> str:
        if not self.core.protective:
            return "Cannot unlock protective stop: robot is not protective stopped"
        return "Protective stop releasing" if self.core.unlock_protective_stop() else UNLOCK_REFUSED


def _safety(s: RobotState) -> str:
    return "PROTECTIVE_STOP" if s.safety_mode == SAFETY_MODE_PROTECTIVE_STOP else "NORMAL"


def serve(cfg: Config, stop: threading.Event, host: str = "127.0.0.1") -> int:
    """Run the simulated UR until stop is set; RTDE on 30004, dashboard on 29999, script port 30003."""
    from upaa.services.robot.sim import make_plant
    from upaa.services.shell.realtime import Deadline, tune_process

    core = RtdeCore(make_plant(cfg), cfg)
    if core.n != 6:
        print(f"upaa run robot --as-ur: a UR has 6 joints; robot.env={cfg.robot.env!r} has {core.n}",
              file=sys.stderr)  # fmt: skip
        return 2
    ur = SimulatedUr(core)
    axis, box0 = cfg.task.axis, float(core.reading.box_pos[cfg.task.axis])
    servers: list = []
    try:
        rtde = RtdeServer(host, RTDE_PORT, controller_version=POLYSCOPE, on_inputs=ur.inputs.append)
        servers.append(rtde)
        servers.append(ur_ports.dashboard_server(ur, host))
        servers.append(ur_ports.script_server(ur.programs.append, host))
        log.info("simulated UR on %s: RTDE %d, dashboard %d, script %d", host, RTDE_PORT,
                 ur_ports.DASHBOARD_PORT, ur_ports.SCRIPT_PORT)  # fmt: skip
        tune_process("robot")  # SCHED_FIFO where permitted, the servers' threads included, as the stand-in
        clock = Deadline(cfg.robot.dt_s)
        start = time.monotonic()
        while not stop.is_set():
            clock.wait()
            late = time.monotonic() - clock.next > cfg.robot.dt_s  # a whole cycle behind: catching up
            state = ur.tick(late)
            rtde.publish(state, ur.script.outputs())
            if state.seq % BOX_LOG_CYCLES == 0:
                log.info("box at t=%.3f s: travel %.5f m", state.timestamp, core.reading.box_pos[axis] - box0)
        travel = float(core.reading.box_pos[axis]) - box0  # no robot/truth here: the figure is logged
        log.info("stopped: %d cycles (%.1f s of controller time) in %.1f s, %d late cycles; box travel "
                 "%.4f m along axis %d", core.seq, core.t, time.monotonic() - start,
                 ur.script.counters.late_cycles, travel, axis)  # fmt: skip
    except OSError as exc:
        print(f"upaa run robot --as-ur: cannot serve on {host}: {exc}", file=sys.stderr)
        return 1
    finally:
        for server in reversed(servers):
            server.close()
    return 0


def main(cfg: Config) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return serve(cfg, stop)
