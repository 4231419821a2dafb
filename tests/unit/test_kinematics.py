"""Pinocchio (controller) against MuJoCo (plant) on the one generated MJCF, and the DLS IK."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from upaa.common.config import Config
from upaa.common.model import ik
from upaa.common.model import ur10e as urm
from upaa.common.model.kinematics import CartesianKinematics, Ur10eKinematics
from upaa.services.robot.sim import scene as sim_scene


@pytest.fixture(scope="module")
def scene():
    xml = sim_scene.mjcf(Config())
    model = mujoco.MjModel.from_xml_string(xml)
    return xml, model, mujoco.MjData(model)


@pytest.mark.parametrize("site", ["tcp", "flange"])
def test_pinocchio_matches_mujoco(scene, site):
    xml, m, d = scene
    kin = Ur10eKinematics(xml, frame=site)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    rng = np.random.default_rng(1)
    worst = np.zeros(3)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 6)
        d.qpos[:6] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        p, R = kin.forward(q)
        J = kin.jacobian(q)
        st = kin.evaluate(q)
        mj_J = np.vstack([jacp[:, :6], jacr[:, :6]])
        errs = (
            np.abs(p - d.site_xpos[sid]).max(),
            np.abs(R - d.site_xmat[sid].reshape(3, 3)).max(),
            max(np.abs(J - mj_J).max(), np.abs(st.J - mj_J).max()),
        )
        worst = np.maximum(worst, errs)
        assert np.allclose(st.p, p, atol=1e-12) and np.allclose(st.R, R, atol=1e-12)
    assert np.all(worst < 1e-9), worst


def test_flange_at_zero_is_the_dh_result(scene):
    xml, m, d = scene
    a, dd = urm.DH_A, urm.DH_D
    expected = np.array([a[1] + a[2], -(dd[3] + dd[5]), dd[0] - dd[4]])
    assert np.allclose(expected, (-1.18425, -0.2907, 0.06085), atol=1e-12)
    d.qpos[:] = 0.0
    d.qpos[9] = 1.0
    mujoco.mj_kinematics(m, d)
    assert np.abs(d.site("flange").xpos - expected).max() < 1e-9
    p, _ = Ur10eKinematics(xml, frame="flange").forward(np.zeros(6))
    assert np.abs(p - expected).max() < 1e-9
    assert np.abs(urm.dh_flange(np.zeros(6))[:3, 3] - expected).max() < 1e-12


def test_the_arm_alone_gives_the_scenes_kinematics_to_the_bit(scene):
    """The controller builds its model from the arm's MJCF; the plant's scene holds the same arm."""
    arm, in_scene = Ur10eKinematics(), Ur10eKinematics(scene[0])
    assert arm.model.nq == in_scene.model.nq == 6
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        a, b = arm.evaluate(q), in_scene.evaluate(q)
        assert np.array_equal(a.p, b.p) and np.array_equal(a.R, b.R) and np.array_equal(a.J, b.J)
    assert not np.array_equal(arm.evaluate(np.zeros(6)).p, arm.evaluate(np.full(6, 0.1)).p)  # q matters


def test_ik_follows_the_whole_push_line_from_home():
    cfg = Config()
    c = cfg.controller
    kin = Ur10eKinematics()
    q = np.array(sim_scene.HOME_Q)
    p0, R0 = kin.forward(q)
    dt, v = cfg.robot.dt_s, np.array([0.0, cfg.task.speed, 0.0])
    n = int(round(cfg.task.distance / cfg.task.speed / dt))
    pos_err = rot_err = 0.0
    s_min, q_lo, q_hi = np.inf, q.copy(), q.copy()
    for k in range(n):
        res = ik.solve(kin, q, v, p0 + v * k * dt, R0, c.ik_damping, c.ik_pos_gain, c.ik_rot_gain)
        assert res.scale == 1.0  # 0.1 m/s never needs the joint speed limits
        q = q + res.qd * dt
        p, R = kin.forward(q)
        pos_err = max(pos_err, np.linalg.norm(p0 + v * (k + 1) * dt - p))
        cos = np.clip((np.trace(R0 @ R.T) - 1.0) / 2.0, -1.0, 1.0)
        rot_err = max(rot_err, np.degrees(np.arccos(cos)))
        if k % 50 == 0:
            s_min = min(s_min, np.linalg.svd(kin.jacobian(q)[:3], compute_uv=False)[-1])
        q_lo, q_hi = np.minimum(q_lo, q), np.maximum(q_hi, q)
    assert np.linalg.norm(kin.forward(q).p - p0 - [0, cfg.task.distance, 0]) < 1e-3
    assert rot_err < 1.0 and pos_err < 1e-3, (rot_err, pos_err)
    assert np.all(np.abs(q_lo) < urm.Q_LIMIT - 1.0) and np.all(np.abs(q_hi) < urm.Q_LIMIT - 1.0)
    assert np.all(np.abs(q_hi[[2]]) > 0.3) and np.all(np.abs(q_lo[[2]]) > 0.3)  # elbow bent
    assert s_min > 0.3  # m; far from any translational singularity


def test_ik_scales_uniformly_to_the_speed_limits():
    kin = Ur10eKinematics()
    q = np.array(sim_scene.HOME_Q)
    p, R = kin.forward(q)
    res = ik.solve(kin, q, np.array([0.0, 5.0, 0.0]), p, R)
    assert res.scale < 1.0
    assert np.max(np.abs(res.qd) / kin.qd_max) == pytest.approx(1.0)
    unscaled = ik.solve(kin, q, np.array([0.0, 5.0 * res.scale, 0.0]), p, R)
    assert np.allclose(unscaled.qd, res.qd, rtol=1e-9, atol=1e-12)


def test_cartesian_kinematics():
    kin = CartesianKinematics()
    q = np.array([0.1, -0.2, 0.3])
    p, R = kin.forward(q)
    assert np.array_equal(p, q) and np.array_equal(R, np.eye(3))
    assert np.array_equal(kin.jacobian(q), np.vstack([np.eye(3), np.zeros((3, 3))]))
    res = ik.solve(kin, q, np.array([0.0, 0.1, 0.0]), q, np.eye(3), damping=0.01)
    assert np.allclose(res.qd, [0.0, 0.1 / (1 + 1e-4), 0.0])


def test_fk_and_jacobian_are_cheap():
    kin = Ur10eKinematics()
    q = np.array(sim_scene.HOME_Q)
    kin.evaluate(q)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        kin.evaluate(q)
    per_call = (time.perf_counter() - t0) / n
    assert per_call < 100e-6, per_call  # a few us in pinocchio; the margin is for loaded CI
