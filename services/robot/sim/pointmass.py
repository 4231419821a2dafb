"""The reference environment without MuJoCo: a Cartesian point tool pushing a Coulomb box."""

from __future__ import annotations

import numpy as np

from upaa.common.config import Config
from upaa.services.robot.sim.human import human_force
from upaa.services.robot.sim.plant import PlantReading
from upaa.services.robot.sim.varying import friction_under, mass_at

G = 9.81  # [m/s^2]
HOME = np.array([0.6, -0.8, 0.1])  # tool start [m], the same region the UR10e push uses
QD_MAX = np.full(3, 1.0)  # axis speed limits [m/s]


class PointmassPlant:
    """A 3-DoF Cartesian robot (q = tool position) that follows its velocity command exactly.

    The box slides along task.axis with Coulomb friction (stick when the net force is below
    mu m g) and rigid, inelastic, frictionless contact with the tool face: the contact impulse
    is whatever keeps the box from passing through the tool, and never pulls. mu is the mean under
    the box's footprint (scenario.friction_patches) and m follows scenario.mass_steps; a step keeps
    the box's velocity, as MuJoCo's body_mass change does (sim/varying.py).
    """

    n_joints = 3

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.axis = cfg.task.axis
        self.qd_max = QD_MAX.copy()
        self.rng = np.random.default_rng(cfg.scenario.seed)
        self.reset()

    def reset(self) -> PlantReading:
        s = self.cfg.scenario
        self.q = HOME.copy()
        self.qd = np.zeros(3)
        self.box_face = self.face_0 = HOME[self.axis] + s.initial_gap_m  # the face the tool pushes [m]
        self.box_v = 0.0
        self.contact_n = 0.0
        return self._reading()

    def step(self, qd_target: np.ndarray, dt: float, t: float) -> PlantReading:
        s, a = self.cfg.scenario, self.axis
        m, mu = mass_at(t, s), friction_under(self.box_face - self.face_0, s)
        v = self.box_v - dt * human_force(t, s) / m  # the person pushes against +axis
        v = np.sign(v) * max(abs(v) - mu * G * dt, 0.0)  # Coulomb: stick below mu m g
        self.qd = np.asarray(qd_target, dtype=float).copy()
        self.q = self.q + dt * self.qd
        face = self.box_face + dt * v
        impulse = 0.0
        if self.q[a] >= face:  # the tool would pass through the box: push it
            impulse = m * max(self.qd[a] - v, 0.0)
            v += impulse / m
            face = self.q[a]
        self.box_face, self.box_v = face, v
        self.contact_n = impulse / dt
        return self._reading()

    def _reading(self) -> PlantReading:
        s = self.cfg.scenario
        force = np.zeros(6)
        force[self.axis] = -self.contact_n  # the box pushes back on the tool
        force[:3] += s.ft_noise_n * self.rng.standard_normal(3)
        pose = np.concatenate([self.q, np.zeros(3)])
        speed = np.concatenate([self.qd, np.zeros(3)])
        box = HOME.copy()
        box[self.axis] = self.box_face + 0.5 * s.box_size_m
        return PlantReading(self.q.copy(), self.qd.copy(), pose, speed, force, box)
