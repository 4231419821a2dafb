"""Nothing grows with the run: the controller core (tracemalloc growth <= 64 KiB over 10^5 ticks), the
services' answers kept for re-sending."""

import gc
import time
import tracemalloc

import numpy as np

from upaa.common.config import load_config
from upaa.common.model.kinematics import CartesianKinematics
from upaa.common.wire.messages import Lifecycle, Limits, RobotState
from upaa.services.controller.core import ControllerCore
from upaa.services.shell.node import Replies

TICKS = 100_000
WARMUP = 2_000  # tare, start-up and the first caches, before the baseline is taken
BUDGET_B = 64 * 1024
MU_M_G = 0.3 * 2.0 * 9.81  # the default box's Coulomb friction [N]


def test_controller_core_does_not_grow_over_1e5_ticks():
    cfg = load_config(overrides=['robot.env="pointmass"', "task.back_and_forth=true", "task.distance=0.5"])
    core = ControllerCore.for_robot(cfg)
    assert isinstance(core.kin, CartesianKinematics)
    dt, axis = cfg.robot.dt_s, cfg.task.axis
    limits = Limits(0, np.full(3, 0.4), 1.0, 1.0, 25.0, Lifecycle.RUNNING)
    q, qd = np.array([-1.18, -0.29, 0.06]), np.zeros(3)

    def tick(k: int) -> None:
        """The point mass follows speedj; the box pushes back with Coulomb friction while moving."""
        nonlocal q, qd
        w = np.zeros(6)
        w[axis] = -MU_M_G * np.sign(qd[axis])
        tcp = np.concatenate((q, np.zeros(3)))
        state = RobotState(k * dt, k, q, qd, tcp, np.concatenate((qd, np.zeros(3))), w)
        out = core.step(state, limits)
        qd = out.speedj.qd
        q = q + qd * dt

    gc.collect()
    tracemalloc.start()
    try:
        for k in range(WARMUP):
            tick(k)
        gc.collect()
        base, _ = tracemalloc.get_traced_memory()
        t0 = time.monotonic()
        for k in range(WARMUP, WARMUP + TICKS):
            tick(k)
        gc.collect()
        now, _ = tracemalloc.get_traced_memory()
        elapsed = time.monotonic() - t0
    finally:
        tracemalloc.stop()
    assert core.started and core.tau > 10.0  # it ran: the task clock advanced, the push went on
    growth = now - base
    assert growth <= BUDGET_B, f"grew {growth} B over {TICKS} ticks ({elapsed:.0f} s)"


def test_the_answers_kept_for_resending_stay_bounded_when_seqs_skip():
    """Realtime, a tick's input may never come (a stall): every third seq is skipped here. Before, each
    skipped seq left one answer behind for good (it was dropped only at exactly seq + keep)."""
    sent: list[int] = []
    replies = Replies(sent.append, keep=8)
    answered = [k for k in range(30_000) if k % 3]
    for k in answered:
        replies.send(k, k)
    assert len(replies._sent) == 8
    for k in answered[-8:] + answered[:8]:
        replies.resend(k)
    assert sent[len(answered) :] == answered[-8:]  # the newest 8 are sent again, the old ones are gone
