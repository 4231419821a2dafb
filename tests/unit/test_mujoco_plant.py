"""The MuJoCo UR10e stand-in: joint servo, F/T sensor, Coulomb pushing, the hrc person."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from upaa.common.config import Config
from upaa.common.model import ik
from upaa.common.model.kinematics import Ur10eKinematics
from upaa.services.robot.sim.human import human_force
from upaa.services.robot.sim.mujoco_plant import MujocoUr10ePlant

G = 9.81
DT = 0.002


def make_cfg(**scenario) -> Config:
    cfg = Config()
    return dataclasses.replace(cfg, scenario=dataclasses.replace(cfg.scenario, **scenario))


def quat_angle_deg(q0: np.ndarray, q1: np.ndarray) -> float:
    return float(np.degrees(2.0 * np.arccos(min(1.0, abs(float(q0 @ q1))))))


def test_reset_reading_is_at_home_and_the_sensor_reads_zero():
    plant = MujocoUr10ePlant(make_cfg(initial_gap_m=0.1))
    r = plant.reset()
    assert r.q.shape == r.qd.shape == (6,) and r.box_pos.shape == (3,)
    assert r.tcp_pose.shape == r.tcp_speed.shape == r.tcp_force.shape == (6,)
    assert np.allclose(r.tcp_pose[:3], (-0.7, -0.9, 0.07), atol=1e-5)
    assert np.allclose(plant.qd_max, np.deg2rad([120, 120, 180, 180, 180, 180]))
    for k in range(100):
        r = plant.step(np.zeros(6), DT, k * DT)
    assert np.abs(r.tcp_force).max() < 1e-6  # tool weight compensated, no contact
    assert np.abs(r.q - plant.layout.home_q).max() < 1e-6  # gravity compensated, held
    # the box starts initial_gap_m in front of the pushing face
    assert r.box_pos[1] - 0.1 - r.tcp_pose[1] == pytest.approx(0.1, abs=1e-4)


def test_joint_velocity_follows_a_constant_command():
    """Free motion (box 0.5 m away). The servo settles in ~40 ms (velocity time constant
    I/KV ~ 4 ms on the shoulder, critically damped position loop); 1e-3 rad/s is 1 % of a
    0.1 rad/s command and the steady-state error is far below it."""
    plant = MujocoUr10ePlant(make_cfg(initial_gap_m=0.5))
    plant.reset()
    cmd = np.array([0.1, -0.1, 0.15, 0.2, -0.2, 0.3])
    errs = []
    for k in range(150):
        r = plant.step(cmd, DT, k * DT)
        errs.append(np.abs(r.qd - cmd).max())
    assert max(errs[40:]) < 1e-3, max(errs[40:])  # after 80 ms
    assert max(errs[100:]) < 1e-5, max(errs[100:])  # steady state, after 200 ms


def test_joint_speed_limits_are_enforced_by_uniform_scaling():
    plant = MujocoUr10ePlant(make_cfg(initial_gap_m=0.5))
    plant.reset()
    cmd = np.array([4.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    for k in range(200):
        r = plant.step(cmd, DT, k * DT)
    scale = plant.qd_max[0] / 4.0
    assert np.allclose(r.qd, cmd * scale, atol=1e-3)


def push(cfg: Config, seconds: float, stop_s: float = 0.0, speed: float = 0.1, plant=None, readings=None):
    """Drive the TCP along +Y with the IK (no controller), then command zero speed (readings: a list
    to collect every PlantReading in)."""
    plant = plant or MujocoUr10ePlant(cfg)
    kin = Ur10eKinematics(plant.xml)
    r = plant.reset()
    quat0 = plant.data.qpos[9:13].copy()
    p0, R0 = kin.forward(r.q)
    v = np.array([0.0, speed, 0.0])
    log = []
    p_des = p0.copy()
    for k in range(int(round((seconds + stop_s) / DT))):
        t = k * DT
        moving = t < seconds
        vd = v if moving else np.zeros(3)
        res = ik.solve(kin, r.q, vd, p_des, R0)
        r = plant.step(res.qd, DT, t)
        if readings is not None:
            readings.append(r)
        if moving:
            p_des = p_des + v * DT
        tilt = quat_angle_deg(quat0, plant.data.qpos[9:13])
        log.append((t, r.tcp_force[1], r.box_pos[1], r.box_pos[2], tilt, r.tcp_pose[1]))
    return plant, np.array(log)


@pytest.mark.parametrize(("mass", "mu"), [(2.0, 0.3), (1.0, 0.2), (3.5, 0.4)])
def test_pushing_reads_coulomb_friction(mass, mu):
    cfg = make_cfg(box_mass=mass, box_friction=mu)
    plant, log = push(cfg, seconds=2.5, stop_s=0.4)
    t, fy, by, bz, tilt, ty = log.T
    sliding = (t >= 0.5) & (t < 2.5)
    ratio = -fy[sliding].mean() / (mu * mass * G)
    assert abs(ratio - 1.0) < 0.05, ratio
    assert tilt.max() < 2.0  # deg: the box does not tip
    assert np.abs(bz - bz[0]).max() < 1e-3  # m: nor lift
    # It stops when the pusher stops (mu g decelerates it in ~35 ms) and does not stick.
    stopped = t >= 2.5 + 0.2
    assert np.ptp(by[stopped]) < 1e-5
    assert np.abs(plant.data.qvel[6:9]).max() < 1e-3
    gap = by[-1] - cfg.scenario.box_size_m / 2 - ty[-1]
    assert gap > -1e-3  # no longer pressed into the tool (at most contact penetration)
    assert np.abs(fy[stopped]).max() < 0.05 * mu * mass * G


def test_hrc_person_force_appears_in_the_sensor():
    cfg = make_cfg(
        name="hrc", human_start_s=0.2, human_ramp_s=0.5, human_hold_s=0.3,
        human_release_s=0.3, human_peak_n=40.0,
    )  # fmt: skip
    sc = cfg.scenario
    plant, log = push(cfg, seconds=0.0, stop_s=1.5)  # pusher held still, box touching it
    t, fy = log[:, 0], log[:, 1]
    before = t < 0.2
    assert np.abs(fy[before]).max() < 0.5
    hold = (t > 0.75) & (t < 1.0)
    static = sc.box_friction * sc.box_mass * G  # friction can carry at most this much
    assert np.all(fy[hold] < -(40.0 - static) + 0.5), fy[hold].max()
    assert np.all(fy[hold] > -40.5)
    ramp = (t > 0.2) & (t < 0.7)
    profile = np.array([human_force(ti + DT / 2, sc) for ti in t[ramp]])
    assert np.corrcoef(-fy[ramp], profile)[0, 1] > 0.9
    # Released: what remains is the contact preload that static friction can still hold.
    assert np.abs(fy[t > 1.4]).max() < static + 0.5


def test_human_profile():
    sc = make_cfg(
        name="hrc", human_start_s=1.0, human_ramp_s=2.0, human_hold_s=1.0,
        human_release_s=1.0, human_peak_n=30.0,
    ).scenario  # fmt: skip
    values = [human_force(t, sc) for t in (0.5, 2.0, 3.5, 4.5, 6.0)]
    assert values == pytest.approx([0.0, 15.0, 30.0, 15.0, 0.0])
    assert human_force(2.0, make_cfg(name="pushing").scenario) == 0.0


def test_sensor_noise_is_seeded():
    cfg = make_cfg(initial_gap_m=0.1, ft_noise_n=1.0, seed=7)
    a, b = MujocoUr10ePlant(cfg), MujocoUr10ePlant(cfg)
    ra, rb = a.reset(), b.reset()
    fa, fb = [ra.tcp_force], [rb.tcp_force]
    for k in range(500):
        fa.append(a.step(np.zeros(6), DT, k * DT).tcp_force)
        fb.append(b.step(np.zeros(6), DT, k * DT).tcp_force)
    fa, fb = np.array(fa), np.array(fb)
    assert np.array_equal(fa, fb)
    assert np.allclose(fa[:, :3].mean(0), 0.0, atol=0.2)  # 501 samples of std 1: 5 sigma of the mean
    assert np.allclose(fa[:, :3].std(0), 1.0, atol=0.1)
    assert np.abs(fa[:, 3:]).max() < 1e-6  # torques carry neither
    a.reset()
    assert np.array_equal(a.step(np.zeros(6), DT, 0.0).tcp_force, fa[1])  # reset re-seeds


def test_a_friction_patch_and_a_mass_step_are_felt_by_the_sensor():
    """The patch is its own table geom and contact pair; the step changes the box body's mass.

    Away from the patch edges the pushing force reads mu m g within 5 % (as the Coulomb test above);
    fully on the patch MuJoCo's soft box-box contact reads 0.55-0.58 of mu = 0.6 here, so 10 %."""
    from upaa.common.config import FrictionPatch, MassStep

    cfg = make_cfg(friction_patches=(FrictionPatch(0.3, 0.6, 0.6),), mass_steps=(MassStep(7.5, 2.0),))
    plant, log = push(cfg, seconds=9.0)
    t, fy = log[:, 0], log[:, 1]

    def mu_m(a, b):  # mean friction force over [a, b) s, over g [kg]
        return -fy[(t >= a) & (t < b)].mean() / G

    assert mu_m(0.5, 1.5) == pytest.approx(0.3 * 2.0, rel=0.05)  # footprint [-0.05, 0.15]: off the patch
    assert mu_m(4.0, 5.0) == pytest.approx(0.6 * 2.0, rel=0.10)  # footprint [0.3, 0.5]: on it
    assert mu_m(7.0, 7.5) == pytest.approx(0.3 * 2.0, rel=0.05)  # footprint [0.65, 0.85]: past it
    assert mu_m(8.0, 9.0) == pytest.approx(0.3 * 4.0, rel=0.05)  # +2 kg
    box = plant.model.body("box").id
    assert plant.model.body_mass[box] == 4.0
    plant.reset()
    assert plant.model.body_mass[box] == 2.0  # a reset puts the load off again


def test_the_first_substep_from_the_last_forward_is_bit_for_bit_mj_step():
    """Each tick's first sub-step reuses the position and velocity stages of the previous tick's
    mj_forward (_first_substep). Against plain mj_step sub-steps the readings and MuJoCo's state are
    the same bits, over contact, a person's push (xfrc_applied) and a mass step. The control: if the
    mass step did not make the plant forget its forward, the comparison would see it."""
    from upaa.common.config import MassStep

    cfg = make_cfg(initial_gap_m=0.01, mass_steps=(MassStep(0.3, 1.5),), name="hrc", human_start_s=0.1,
                   human_ramp_s=0.1, human_hold_s=0.1, human_release_s=0.1, human_peak_n=20.0)  # fmt: skip

    def run(patch=None):
        plant, readings = MujocoUr10ePlant(cfg), []
        if patch is not None:
            patch(plant)
        push(cfg, seconds=0.5, plant=plant, readings=readings)
        rows = [np.concatenate(r) for r in readings]
        d = plant.data
        return np.array(rows), np.concatenate((d.qpos, d.qvel, d.act, d.qacc_warmstart, d.sensordata))

    def plain(plant):
        plant._first_substep = lambda: False  # every sub-step through mj_step

    calls = []

    def counted(plant):
        first = plant._first_substep
        plant._first_substep = lambda: calls.append(1) or first()

    reused, reused_end = run(counted)
    assert len(calls) == 249  # every tick but the mass step's (its changed model: mj_step alone)
    stepped, stepped_end = run(plain)
    assert np.array_equal(reused, stepped) and np.array_equal(reused_end, stepped_end)
    assert np.abs(reused[:, -3:] - reused[0, -3:]).max() > 1e-3  # the box was pushed

    def keeps_forward(plant):  # the control: the mass step does not clear the flag
        set_mass = plant._set_box_mass

        def stale(mass_kg):
            set_mass(mass_kg)
            plant._forwarded = True

        plant._set_box_mass = stale

    wrong, _ = run(keeps_forward)
    assert not np.array_equal(wrong, stepped)


def test_the_sub_steps_without_sensors_give_the_same_bits(monkeypatch):
    """The full sub-steps run with MuJoCo's sensor stages off (_substeps_unsensed): the readings and
    MuJoCo's state are the bits of sub-steps with the sensors on, over contact and a person's push.
    The control: the sub-steps really skip the sensors (sensordata stays as it was)."""
    import upaa.services.robot.sim.mujoco_plant as mp

    cfg = make_cfg(initial_gap_m=0.01, name="hrc", human_start_s=0.1, human_ramp_s=0.1, human_hold_s=0.1,
                   human_release_s=0.1, human_peak_n=20.0)  # fmt: skip

    def run():
        plant, readings = MujocoUr10ePlant(cfg), []
        push(cfg, seconds=0.5, plant=plant, readings=readings)
        d = plant.data
        return np.array([np.concatenate(r) for r in readings]), np.concatenate((d.qpos, d.qvel, d.act))

    unsensed, unsensed_end = run()
    monkeypatch.setattr(mp, "SENSORS_OFF", 0)
    sensed, sensed_end = run()
    assert np.array_equal(unsensed, sensed) and np.array_equal(unsensed_end, sensed_end)
    assert np.abs(sensed[:, -3:] - sensed[0, -3:]).max() > 1e-3  # the box was pushed
    monkeypatch.undo()
    plant = MujocoUr10ePlant(cfg)
    push(cfg, seconds=0.2, plant=plant, readings=[])
    before = plant.data.sensordata.copy()
    plant._substeps_unsensed(3)
    assert np.array_equal(plant.data.sensordata, before)
    mp.mujoco.mj_step(plant.model, plant.data, 3)
    assert not np.array_equal(plant.data.sensordata, before)
