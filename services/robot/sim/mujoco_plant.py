"""MuJoCo stand-in for a UR10e in speedj, pushing a box on a table, with a flange F/T sensor."""

from __future__ import annotations

import math
import weakref

import mujoco
import numpy as np

from upaa.common.config import Config
from upaa.common.model import ur10e
from upaa.services.robot.sim import scene
from upaa.services.robot.sim.human import human_force
from upaa.services.robot.sim.plant import PlantReading
from upaa.services.robot.sim.varying import mass_edges

# Anti-windup: the integrated position reference may lead q by at most this much [rad]. Normal
# tracking errors are ~1e-4 rad; the window only matters once a joint saturates its torque.
REF_WINDOW = 0.01
SENSORS_OFF = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
_latest: weakref.ref[MujocoUr10ePlant] | None = None  # the newest plant; the viewer attaches to it


def latest_plant() -> MujocoUr10ePlant | None:
    """The most recently built plant, alive (the per-tick viewer hook finds its model and data here)."""
    return _latest() if _latest is not None else None


class MujocoUr10ePlant:
    """Plant protocol (sim/plant.py) on the scene of scene.mjcf(cfg).

    Joint servo, per joint, inside MuJoCo (scene.SERVO_KV/SERVO_KP):
    tau = KV (qd_cmd - qd) + KP (q_ref - q), with q_ref the integral of qd_cmd (an intvelocity
    actuator's activation) plus gravity compensation (gravcomp on every moving arm body and the
    tool). The velocity term is integrated implicitly by implicitfast, so the stiff servo is
    stable at 0.5 ms; the position term removes the steady lag a pure velocity loop would leave
    under load. After a step in qd_cmd the joints are within 1e-3 rad/s in < 80 ms and within
    1e-5 rad/s in steady state (a UR is as stiff in speedj), while the box's motion and the
    contact forces come from MuJoCo's contact solver. Readings are taken after one mj_forward
    at the new state, so sensors, sites and q agree; dt is rounded up to whole sub-steps.

    Friction patches are stretches of the table with their own geom and contact pair (scene.py).
    A mass step changes the box body's mass and inertia in the model, as a load fixed on it, and
    mj_setConst recomputes what MuJoCo derives from them (dof_M0, body/dof_invweight0, which scale
    the contact solver's regularisation); the box keeps its velocity.
    """

    n_joints = 6

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.layout = scene.layout(cfg)
        self.xml = scene.mjcf(cfg)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qd_max = ur10e.QD_MAX.copy()
        self.h = float(m.opt.timestep)
        self._opt = m.opt
        self._flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "flange")
        self._tcp = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
        tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "tool")
        self._tool_weight_n = (m.body_mass[tool] * m.opt.gravity).tolist()  # [N], world frame
        self._tool_com = m.body_ipos[tool].copy()  # CoM in the tool (= flange) frame [m]
        fs = m.sensor("ft_force").id
        ts = m.sensor("ft_torque").id
        self._f_adr, self._t_adr = int(m.sensor_adr[fs]), int(m.sensor_adr[ts])
        self._act = m.actuator_actadr[1::2].copy()  # activations of the intvelocity actuators
        self._push = np.zeros(3)
        self._push[cfg.task.axis] = 1.0
        self._quat = np.zeros(4)
        self._rotvec = np.zeros(3)
        self._vel = np.zeros(6)
        self._inv_qd_max = (1.0 / self.qd_max).tolist()
        self._xfrc_maybe_set = False  # the box's xfrc_applied may be non-zero (a push, a viewer)
        self._views()
        self._mass_edges = mass_edges(cfg.scenario.mass_steps, cfg.scenario.box_mass)
        self._next_mass = 0
        self._scratch = mujoco.MjData(m) if self._mass_edges else None  # mj_setConst's workspace
        self._forwarded = False  # the last mj_forward ran at data's qpos, qvel and act, on this model
        self.rng = np.random.default_rng(cfg.scenario.seed)
        global _latest
        _latest = weakref.ref(self)

    def _views(self) -> None:
        """Views into MjData, taken once: each attribute access costs ~0.5 us on the 500 Hz path.

        MjData's buffers live as long as the MjData (mj_resetData does not move them)."""
        d = self.data
        self._ctrl_v, self._ctrl_p = d.ctrl[0::2], d.ctrl[1::2]
        self._act_v = d.act[self._act[0] : self._act[-1] + 1] if np.all(np.diff(self._act) == 1) else None
        self._q_v, self._qd_v, self._box_v = d.qpos[:6], d.qvel[:6], d.qpos[6:9]
        self._xfrc_v = d.xfrc_applied[self._box, :3]
        self._tcp_xmat, self._tcp_xpos = d.site_xmat[self._tcp], d.site_xpos[self._tcp]
        self._flange_rot = d.site_xmat[self._flange].reshape(3, 3)
        self._f_v = d.sensordata[self._f_adr : self._f_adr + 3]
        self._t_v = d.sensordata[self._t_adr : self._t_adr + 3]
        self._ft = np.empty((3, 3))  # columns: sensed force, sensed torque, tool CoM (flange frame)
        self._ft[:, 2] = self._tool_com

    def reset(self) -> PlantReading:
        m, d = self.model, self.data
        if self._next_mass:
            self._set_box_mass(self.cfg.scenario.box_mass)
            self._next_mass = 0
        mujoco.mj_resetData(m, d)
        d.qpos[:6] = self.layout.home_q
        d.qpos[6:9] = self.layout.box_start
        d.qpos[9:13] = (1.0, 0.0, 0.0, 0.0)
        d.act[self._act] = self.layout.home_q
        mujoco.mj_forward(m, d)
        self._forwarded, self._xfrc_maybe_set = True, False  # mj_resetData zeroed xfrc_applied
        self.rng = np.random.default_rng(self.cfg.scenario.seed)
        return self._read()

    def step(self, qd_target: np.ndarray, dt: float, t: float) -> PlantReading:
        """ceil(dt / physics_substep_s) sub-steps holding qd_target (scaled into qd_max)."""
        m, d = self.model, self.data
        while self._next_mass < len(self._mass_edges) and self._mass_edges[self._next_mass][0] <= t:
            self._set_box_mass(self._mass_edges[self._next_mass][2])
            self._next_mass += 1
        qd = np.asarray(qd_target, dtype=float)
        # in floats, as float((np.abs(qd) * (1 / qd_max)).max()) for finite qd, all that the contract admits
        ratio = max([abs(v) * w for v, w in zip(qd.tolist(), self._inv_qd_max, strict=True)])
        if ratio > 1.0:
            qd = qd / ratio
        self._ctrl_v[:] = qd
        self._ctrl_p[:] = qd
        n = self.substeps(dt)
        push = human_force(t + 0.5 * dt, self.cfg.scenario)
        if push or self._xfrc_maybe_set:  # the box's applied force is read only when it may be set
            self._xfrc_maybe_set = bool(push)
            if push or self._xfrc_v.any():
                self._xfrc_v[:] = -push * self._push
        if self._forwarded and self._first_substep():
            n -= 1
        if n:
            self._substeps_unsensed(n)
        self.window_reference()
        mujoco.mj_forward(m, d)  # sensors and sites at the new state, not one sub-step old
        self._forwarded = True
        return self._read()

    def substeps(self, dt: float) -> int:
        """The physics sub-steps of one tick of dt [s], rounded up."""
        return max(1, math.ceil(dt / self.h - 1e-9))

    def window_reference(self) -> None:
        """Anti-windup: keep each servo's integrated position reference within REF_WINDOW of q."""
        q = self._q_v
        if self._act_v is not None:  # in place: np.clip with fancy indexing costs ~5 us
            act = self._act_v
            np.minimum(np.maximum(act, q - REF_WINDOW, out=act), q + REF_WINDOW, out=act)
        else:
            d = self.data
            d.act[self._act] = np.clip(d.act[self._act], q - REF_WINDOW, q + REF_WINDOW)

    def _substeps_unsensed(self, n: int) -> None:
        """n mj_step sub-steps with MuJoCo's sensor stages off: nothing reads their sensors (mj_forward
        after them takes the readings), and the F/T sensors' stage runs mj_rnePostConstraint, whose
        outputs (cacc, cfrc_int, cfrc_ext) no dynamics stage uses, so qpos, qvel and act are the same."""
        opt = self._opt
        flags = opt.disableflags  # as they are now (a viewer may change them)
        opt.disableflags = flags | SENSORS_OFF
        try:
            mujoco.mj_step(self.model, self.data, n)
        finally:
            opt.disableflags = flags

    def _first_substep(self) -> bool:
        """mj_step's first sub-step without its position and velocity stages, bit for bit the same.

        The last tick's mj_forward computed them at this qpos, qvel and act on this model; since then
        only ctrl and xfrc_applied changed, which enter at the actuation and acceleration stages that
        run here. False (nothing done) when mj_checkPos/mj_checkVel reset a diverged state."""
        m, d = self.model, self.data
        t = d.time
        mujoco.mj_checkPos(m, d)
        mujoco.mj_checkVel(m, d)
        if d.time != t:  # reset by the checks (to time 0; at time 0 the state is reset()'s, finite)
            return False
        mujoco.mj_forwardSkip(m, d, mujoco.mjtStage.mjSTAGE_VEL, 1)  # no sensors: mj_forward follows
        mujoco.mj_checkAcc(m, d)
        mujoco.mj_implicit(m, d)  # implicitfast, as mj_step integrates (scene.py)
        return True

    def _set_box_mass(self, mass_kg: float) -> None:
        """The box body's mass and its solid-cube inertia, then MuJoCo's derived constants again."""
        size = self.cfg.scenario.box_size_m
        self.model.body_mass[self._box] = mass_kg
        self.model.body_inertia[self._box] = mass_kg * size * size / 6
        mujoco.mj_setConst(self.model, self._scratch)
        self.forget_forward()  # the position stage depends on the mass

    def forget_forward(self) -> None:
        """The model or data changed outside a step (a mass step, a viewer): the next step recomputes
        every stage (and reads the box's applied force again)."""
        self._forwarded, self._xfrc_maybe_set = False, True

    def tool_wrench(self) -> np.ndarray:
        """World-on-tool wrench at the flange, base frame, tool weight removed (noise-free).

        MuJoCo's force/torque sensors give the wrench the tool exerts on wrist_3 (the child
        on its parent) in the flange frame. The tool's balance, F_wrist + F_env + m g = m a,
        gives F_env - m a = -F_wrist - m g: tool inertia stays in, as on a real sensor.
        """
        ft = self._ft
        ft[:, 0] = self._f_v
        ft[:, 1] = self._t_v
        base = self._flange_rot @ ft  # one product for the force, the torque and the lever
        (f0, t0, lx), (f1, t1, ly), (f2, t2, lz) = base.tolist()
        wx, wy, wz = self._tool_weight_n
        # -F_wrist - m g and -T_wrist - lever x weight, per component in numpy's operations
        tx, ty, tz = ly * wz - lz * wy, lz * wx - lx * wz, lx * wy - ly * wx  # lever x weight
        return np.array((-f0 - wx, -f1 - wy, -f2 - wz, -t0 - tx, -t1 - ty, -t2 - tz))

    def _read(self) -> PlantReading:
        sc = self.cfg.scenario
        mujoco.mju_mat2Quat(self._quat, self._tcp_xmat)
        mujoco.mju_quat2Vel(self._rotvec, self._quat, 1.0)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tcp, self._vel, 0)
        wrench = self.tool_wrench()
        if sc.ft_noise_n > 0.0:
            wrench[:3] += self.rng.normal(0.0, sc.ft_noise_n, 3)
        pose = np.concatenate((self._tcp_xpos, self._rotvec))
        speed = np.concatenate((self._vel[3:], self._vel[:3]))
        return PlantReading(self._q_v.copy(), self._qd_v.copy(), pose, speed, wrench, self._box_v.copy())
