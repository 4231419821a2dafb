"""`upaa bench sim`'s reference, timed beside the run: it replays the run's own physics, or says not."""

from __future__ import annotations

from upaa.common.config import load_config
from upaa.services.bench.sim import BLOCK_TICKS, BesideTheRun
from upaa.services.runs.inprocess import run_inprocess


def beside_a_push(perturb_tick: int | None = None) -> tuple[BesideTheRun, int]:
    """A short MuJoCo push with its reference beside it; perturb_tick: that tick's recorded ctrl is
    changed before it is replayed (the negative control of the stray)."""
    cfg = load_config(None, ['robot.env="mujoco"', "task.distance=0.06"])
    beside = BesideTheRun(cfg)
    hook = beside.on_tick

    def on_tick(k: int) -> None:
        hook(k)
        if k == perturb_tick:
            beside.pending[-1][0][:] += 0.05  # rad/s on every joint's servo command

    ticks = run_inprocess(cfg, on_tick=on_tick, instrument=beside.instrument).summary["ticks"]
    beside.replay()
    return beside, ticks


def test_the_reference_replays_every_tick_of_the_run_to_the_bit_in_blocks():
    beside, ticks = beside_a_push()
    assert ticks > BLOCK_TICKS  # more than one block
    assert len(beside.times) == len(beside.starts) == ticks and beside.stray_m == 0.0
    assert beside.hook_s() > 0.0 and beside.physics_tick_us() > 0.0


def test_a_replay_of_other_commands_strays():
    beside, _ = beside_a_push(perturb_tick=10)
    assert beside.stray_m > 1e-9
