"""`upaa tare` in the controller core: refused while the run is under way (RUNNING, a HOLD, its re-arming),
a new tare while vetoed; a short silence of the F/T source restarts the window, a long one refuses."""

import numpy as np

from upaa.common.config import load_config
from upaa.common.law.ft_filter import FtFilter
from upaa.common.tick import initial_limits
from upaa.common.wire.messages import Lifecycle, RobotState
from upaa.services.controller.core import RUNNING_REFUSAL, SILENT_REFUSAL, ControllerCore

CFG = load_config(overrides=['robot.env="pointmass"'])
N = CFG.ft.tare_ticks


def state(k: int, force_y: float) -> RobotState:
    force = np.array([0.0, force_y, 0.0, 0.0, 0.0, 0.0])
    return RobotState(k * 0.002, k, np.zeros(3), np.zeros(3), np.zeros(6), np.zeros(6), force)


def limits(lifecycle: Lifecycle, veto: bool = False):
    return initial_limits(CFG)._replace(seq=0, lifecycle=lifecycle, veto=veto)


def pushed(core: ControllerCore, k0: int, ticks: int, life: Lifecycle, force_y: float, veto=False):
    for k in range(k0, k0 + ticks):
        out = core.step(state(k, force_y), limits(life, veto))
    return out, k0 + ticks


def started_core() -> tuple[ControllerCore, int]:
    """A core tared at -2 N (the first window), then RUNNING for a while."""
    core = ControllerCore.for_robot(CFG)
    _, k = pushed(core, 0, N, Lifecycle.ARMED, -2.0)
    _, k = pushed(core, k, 100, Lifecycle.RUNNING, -2.0)
    assert core.ft.tare[1] == -2.0
    return core, k


def test_a_retare_averages_the_next_window_and_restarts_the_filter():
    f = FtFilter(3, 20.0, 0.002, 4)
    f.y[:] = [0.0, 1.0, 0.0]  # the tared estimate before
    f.begin_retare()
    done = [f.add_retare_sample(np.array([0.0, v, 0.0])) for v in (5.0, 7.0, 5.0, 7.0)]
    assert done == [False, False, False, True] and not f.retaring
    assert f.tare[1] == 6.0 and f.y[1] == 0.0


def test_tare_is_refused_while_running_and_the_tare_stays():
    core, k = started_core()
    core.tare_requests += 1
    out, _ = pushed(core, k, 1, Lifecycle.RUNNING, -9.0)
    assert core.tare_outcome == (k, False, RUNNING_REFUSAL, (0.0, -2.0, 0.0))
    assert not core.ft.retaring and out.telemetry.ft_bias[1] == -2.0


def test_tare_is_refused_in_a_hold_and_while_it_re_arms_and_allowed_after_a_veto():
    """A HOLD is a run that resumes by itself, maybe with the tool against the box: no tare there. The
    positive control: the same request while vetoed is taken."""
    for steps in ([Lifecycle.HOLD], [Lifecycle.HOLD, Lifecycle.ARMED]):
        core, k = started_core()
        for life in steps:
            _, k = pushed(core, k, 5, life, -17.0)
        core.tare_requests += 1
        pushed(core, k, 1, steps[-1], -17.0)
        assert core.tare_outcome == (k, False, RUNNING_REFUSAL, (0.0, -2.0, 0.0)), steps
        assert not core.ft.retaring
    core, k = started_core()
    _, k = pushed(core, k, 5, Lifecycle.HOLD, -17.0)
    core.tare_requests += 1
    out, k2 = pushed(core, k, N - 1, Lifecycle.STOPPED, -17.0, veto=True)
    assert core.tare_outcome is None and out.telemetry.ft_bias[1] == -2.0  # the window is not full
    out, _ = pushed(core, k2, 1, Lifecycle.STOPPED, -17.0, veto=True)
    assert core.tare_outcome == (k2, True, "", (0.0, -17.0, 0.0))
    assert out.telemetry.ft_bias[1] == -17.0 and not out.telemetry.running
    _, k3 = pushed(core, k2 + 1, 5, Lifecycle.ARMED, -17.0)  # after the reset: tare allowed again
    out, _ = pushed(core, k3, 1, Lifecycle.RUNNING, -17.0)  # resumed: the new bias is tared away
    assert abs(out.telemetry.w_ext[1]) < 1e-9


def test_running_before_the_window_is_full_keeps_the_old_tare():
    core, k = started_core()
    core.tare_requests += 1
    _, k = pushed(core, k, 10, Lifecycle.ARMED, -17.0)
    pushed(core, k, 1, Lifecycle.RUNNING, -17.0)
    assert core.tare_outcome.tick == k and not core.tare_outcome.accepted
    assert core.ft.tare[1] == -2.0 and "old tare stays" in core.tare_outcome.reason


def silent(core: ControllerCore, k0: int, ticks: int) -> int:
    for k in range(k0, k0 + ticks):
        core.step(state(k, -99.0), limits(Lifecycle.STOPPED, veto=True), ft_stale=True)  # a held wrench
    return k0 + ticks


def test_a_short_silence_in_the_window_restarts_it_on_fresh_samples_only():
    core, k = started_core()
    core.tare_requests += 1
    _, k = pushed(core, k, 10, Lifecycle.STOPPED, -5.0, veto=True)  # these samples are dropped
    k = silent(core, k, round(CFG.supervisor.hold_max_ms / 2.0 / 2.0))  # half of hold_max_ms
    assert core.ft.retaring and core.tare_outcome is None
    _, k = pushed(core, k, N, Lifecycle.STOPPED, -17.0, veto=True)
    assert core.tare_outcome == (k - 1, True, "", (0.0, -17.0, 0.0))  # neither -5 nor the held -99


def test_a_silence_longer_than_hold_max_ms_in_the_window_keeps_the_old_tare():
    core, k = started_core()
    core.tare_requests += 1
    _, k = pushed(core, k, 10, Lifecycle.STOPPED, -17.0, veto=True)
    ticks = round(CFG.supervisor.hold_max_ms / 2.0)  # 2 ms ticks: at hold_max_ms, still going on
    k = silent(core, k, ticks)
    assert core.ft.retaring and core.tare_outcome is None
    k = silent(core, k, 1)
    assert core.tare_outcome == (k - 1, False, SILENT_REFUSAL, (0.0, -2.0, 0.0))
    assert not core.ft.retaring and core.ft.tare[1] == -2.0
    pushed(core, k, N, Lifecycle.STOPPED, -17.0, veto=True)  # fresh again: no window goes on
    assert core.tare_outcome.tick == k - 1 and core.ft.tare[1] == -2.0
