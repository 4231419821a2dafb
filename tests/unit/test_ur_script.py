"""ControlScript (ur_rtde's register protocol, a cycle a tick) and SimulatedUr's dashboard, over RtdeCore."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from upaa.common.config import Config
from upaa.common.wire import messages as T
from upaa.services.robot import ur_script as S
from upaa.services.robot.core import RtdeCore
from upaa.services.robot.sim.mujoco_plant import MujocoUr10ePlant
from upaa.services.robot.ur_standin import UNLOCK_REFUSED, SimulatedUr

DT = 0.002
SCRIPT = "def rtde_control():\n  global reg_offset_int = {off}\n  " + S.MARKER + '")\nend\n'


def loaded(offset: int = 0) -> S.ControlScript:
    script = S.ControlScript(DT)
    assert script.load(SCRIPT.format(off=offset))
    return script


def ints(offset: int = 0, **regs: float) -> dict[str, object]:
    return {f"input_int_register_{offset + int(k[1:])}": v for k, v in regs.items()}


def doubles(*values: float, offset: int = 0) -> dict[str, object]:
    return {f"input_double_register_{offset + i}": v for i, v in enumerate(values)}


def test_only_ur_rtdes_script_runs_and_its_register_offset_is_read() -> None:
    script = S.ControlScript(DT)
    assert not script.load("def other():\n  movej([0,0,0,0,0,0])\nend\n")
    assert not script.running and script.counters.foreign_programs == 1
    assert script.outputs() == {"output_int_register_0": 0}  # positive control for READY below
    script = loaded(offset=24)
    assert script.running and script.outputs() == {"output_int_register_24": S.READY}
    script.write({**ints(24, r0=S.SPEEDJ), **doubles(0, 0, 0, 0, 0, 0.2, 1.5, 0.0, offset=24)})
    assert script.cycle(0).speedj is not None


def test_speedj_is_reissued_every_cycle_until_speed_stop_and_the_stop_handshake() -> None:
    script = loaded()
    script.write({**ints(r0=S.SPEEDJ), **doubles(0.1, 0, 0, 0, 0, -0.2, 2.0, 0.0)})
    first = script.cycle(0)
    assert first.speedj is not None and first.speedj.a == 2.0
    np.testing.assert_allclose(first.speedj.qd, [0.1, 0, 0, 0, 0, -0.2])
    script.write(ints(r0=S.NO_CMD))  # a kick: the speed thread goes on
    assert all(script.cycle(k).speedj is not None for k in range(1, 20))
    assert script.out_int0 == S.READY
    script.write({**ints(r0=S.SPEED_STOP), **doubles(12.0)})
    stop = script.cycle(20)
    assert stop.stop_a == 12.0 and stop.speedj is None and script.out_int0 == S.DONE
    assert script.cycle(21).stop_a is None  # executed once while ur_rtde has not cleared it
    script.write(ints(r0=S.NO_CMD))
    script.cycle(22)
    assert script.out_int0 == S.READY


def test_the_watchdog_stops_the_program_after_one_over_f_without_a_write() -> None:
    script = loaded()
    script.write({**ints(r0=S.SET_WATCHDOG), **doubles(50.0)})
    script.cycle(0)
    script.write(ints(r0=S.NO_CMD))
    for k in range(1, 200):  # kicked every cycle: runs on (the positive control)
        script.write(ints(r0=S.NO_CMD))
        script.cycle(k)
    assert script.running
    ran = 0
    while script.running:
        script.cycle(200 + ran)
        ran += 1
    assert ran == 11  # the first cycle more than 1/50 Hz = 20 ms after the last write (22 ms) stops it
    assert script.counters.watchdog_stops == 1 and "watchdog" in script.stop_reason
    assert script.cycle(300) == S.Cycle(None, None, False)


def test_a_kick_written_before_the_cycle_overwrites_the_speedj_command() -> None:
    """The UR samples the registers once a cycle: speedJ then kickWatchdog within one cycle loses speedJ."""
    script = loaded()
    script.write({**ints(r0=S.SPEEDJ), **doubles(0, 0, 0, 0, 0, 0.2, 2.0, 0.0)})
    script.write(ints(r0=S.NO_CMD))
    assert script.cycle(0).speedj is None
    script.write({**ints(r0=S.SPEEDJ), **doubles(0, 0, 0, 0, 0, 0.2, 2.0, 0.0)})
    assert script.cycle(1).speedj is not None  # the same command alone in its cycle


@pytest.fixture(scope="module")
def ur() -> SimulatedUr:
    cfg = Config()
    cfg = dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, initial_gap_m=0.4))
    core = RtdeCore(MujocoUr10ePlant(cfg), cfg)
    return SimulatedUr(core)


def test_simulated_ur_moves_by_the_script_and_the_dashboard_unlocks_after_5_s(ur: SimulatedUr) -> None:
    assert ur.answer("PolyscopeVersion").startswith("URSoftware 5.")
    assert ur.answer("programState").startswith("STOPPED")
    ur.programs.append(SCRIPT.format(off=0))
    ur.inputs.append({**ints(r0=S.SPEEDJ), **doubles(0, 0, 0, 0, 0, 0.3, 3.0, 0.0)})
    for _ in range(100):
        state = ur.tick()
    assert state.runtime_state == T.RUNTIME_PLAYING and state.actual_qd[5] == pytest.approx(0.3, abs=1e-3)
    assert ur.answer("programState").startswith("PLAYING")
    ur.inputs.append(ints(r0=S.PROTECTIVE_STOP))
    state = ur.tick()
    assert state.safety_mode == T.SAFETY_MODE_PROTECTIVE_STOP and not ur.script.running
    assert ur.answer("safetystatus") == "Safetystatus: PROTECTIVE_STOP"
    ticks = 1
    while ur.answer("unlock protective stop") == UNLOCK_REFUSED:
        ur.tick()
        ticks += 1
    assert ticks * DT == pytest.approx(5.0, abs=2 * DT)  # robot.unlock_delay_s
    assert ur.tick().safety_mode == T.SAFETY_MODE_NORMAL
    assert ur.answer("safetystatus") == "Safetystatus: NORMAL"
    assert not ur.script.running  # the program stays stopped: ur_rtde must upload it again
    assert ur.answer("no such thing") == "could not understand: 'no such thing'"
