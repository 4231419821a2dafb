"""The simulated pushing scene: the UR10e of common/model/ur10e.py, its joint servos, a table and a box."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from upaa.common.config import Config
from upaa.common.model import ur10e
from upaa.common.model.ur10e import JOINT_NAMES, MJCF_DEFAULTS, MJCF_HEAD, Q_LIMIT, TCP_OFFSET, dh_flange

# Joint servo (a UR holds speedj stiffly): tau = KV (qd_ref - qd) + KP (q_ref - q), q_ref = int qd_ref.
# Our tuning against the joint inertia at home, I = (10.7, 11.2, 3.1, 0.14, 0.10, 0.05) kg m^2
# (mj_fullM, armature included): KV/I >= 280/s (velocity time constant <= 4 ms) and damping ratio
# KV / (2 sqrt(KP I)) in [0.9, 1.7].
SERVO_KV = (3000.0, 3000.0, 1000.0, 100.0, 100.0, 60.0)  # [Nm s/rad]
SERVO_KP = (2.5e5, 2.5e5, 1.0e5, 1.0e4, 1.0e4, 6.0e3)  # [Nm/rad]

# Home (our choice): tool straight down (flange z = -Z) with the face normal (flange x) = +Y, so
# R_tcp = [[0, 1, 0], [1, 0, 0], [0, 0, -1]] (a rotation by pi: its rotation vector may flip sign).
# The TCP sits at (-0.70, -0.90, 0.07) m, the back end of a 1.75 m line along +Y (1.57 m plus
# margin). Along that line with this orientation (IK): q1 = q6 in [-1.03, 0.77], q2 in [-1.34,
# -0.67], elbow q3 in [0.99, 2.09], q4 in [-2.32, -1.88], q5 = -pi/2; smallest singular value of
# the translational Jacobian 0.43 m: clear of the wrist, elbow and shoulder singularities and
# far from the +-2 pi limits.
HOME_Q = (0.769154, -0.672766, 0.985704, -1.883735, -1.570796, 0.769154)  # [rad]
PUSH_HEIGHT = 0.07  # TCP height above the table top [m]; below mid-height so the box cannot tip
TABLE_HALF = (0.6, 1.6, 0.02)  # [m]


class Layout(NamedTuple):
    """Where the generated scene puts things (base frame)."""

    home_q: np.ndarray  # (6,) [rad]
    tcp_home: np.ndarray  # (3,) [m]
    box_start: np.ndarray  # (3,) box centre [m]
    table_top_z: float  # [m]


def layout(cfg: Config) -> Layout:
    """Home pose, TCP at home, and the box start touching (plus initial_gap_m) the tool face."""
    q = np.array(HOME_Q)
    t = dh_flange(q)
    tcp = t[:3, :3] @ np.array(TCP_OFFSET) + t[:3, 3]
    s = cfg.scenario.box_size_m
    top = tcp[2] - PUSH_HEIGHT
    box = np.array([tcp[0], tcp[1] + cfg.scenario.initial_gap_m + s / 2, top + s / 2])
    return Layout(q, tcp, box, float(top))


def table_segments(cfg: Config) -> list[tuple[float, float, float]]:
    """(y_lo, y_hi, mu) tiling the table along the push (+Y) at scenario.friction_patches [m]."""
    sc, y0 = cfg.scenario, layout(cfg).box_start[1]  # patches are in box-centre travel from its start
    edges, y = [], -TABLE_HALF[1]
    for p in sc.friction_patches:
        lo, hi = y0 + p.start_m, y0 + p.end_m
        if hi > TABLE_HALF[1]:
            raise ValueError(f"friction patch {tuple(p)} ends at y = {hi:.3f} m, beyond the table's end")
        edges += [(y, lo, sc.box_friction), (lo, hi, p.mu)]
        y = hi
    edges.append((y, TABLE_HALF[1], sc.box_friction))
    return [e for e in edges if e[1] - e[0] > 1e-9]


def table_top_geoms(cfg: Config) -> tuple[str, str]:
    """The surface the box slides on, and its contact pairs with the box.

    One plane of mu box_friction; with friction patches, thin boxes instead, one per stretch of
    table with its own mu, each in its own contact pair with the box, their tops at the table top.
    """
    lay, x = layout(cfg), layout(cfg).box_start[0]
    mu, ztop = cfg.scenario.box_friction, lay.table_top_z
    if not cfg.scenario.friction_patches:
        geom = (
            f'<geom name="table" type="plane" size="{ur10e.fmt(TABLE_HALF[:2])} 0.1" '
            f'pos="{ur10e.fmt((x, 0.0, ztop))}" friction="{mu:.10g} 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>'
        )
        return geom, pair("box_table", "table", mu)  # fmt: skip
    geoms, pairs = [], []
    for k, (lo, hi, m) in enumerate(table_segments(cfg)):
        half = (TABLE_HALF[0], (hi - lo) / 2, 0.005)
        rgba = "0.55 0.45 0.35 1" if m == mu else f"{0.35 + 0.2 * (m < mu):.2f} 0.25 0.2 1"
        pos = ur10e.fmt((x, (lo + hi) / 2, ztop - half[2]))
        geoms.append(f'<geom name="table_{k}" type="box" size="{ur10e.fmt(half)}" pos="{pos}" '
                     f'friction="{m:.10g} 0.005 0.0001" rgba="{rgba}"/>')  # fmt: skip
        pairs.append(pair(f"box_table_{k}", f"table_{k}", m))
    return "\n".join(geoms), "\n".join(pairs)


def pair(name: str, table: str, mu: float) -> str:
    friction = f"{mu:.10g} {mu:.10g} 0.005 0.0001 0.0001"
    return f'<pair name="{name}" geom1="box" geom2="{table}" condim="3" friction="{friction}"/>'


def mjcf(cfg: Config) -> str:
    """The whole scene: arm + pusher, table, free box; only the explicit pairs below collide."""
    sc, lay = cfg.scenario, layout(cfg)
    mu, mt, s = sc.box_friction, sc.tool_box_friction, sc.box_size_m
    h = s / 2
    box_i = sc.box_mass * s * s / 6  # solid cube
    table_c = (lay.box_start[0], 0.0, lay.table_top_z - TABLE_HALF[2])
    top, top_pairs = table_top_geoms(cfg)
    tool_condim = 3 if mt > 0 else 1
    actuators = []
    for k, name in enumerate(JOINT_NAMES):
        actuators.append(f'<velocity name="{name}_v" joint="{name}" kv="{SERVO_KV[k]}"/>')
        actuators.append(
            f'<intvelocity name="{name}_p" joint="{name}" kp="{SERVO_KP[k]}" '
            f'actrange="{-Q_LIMIT:.10g} {Q_LIMIT:.10g}"/>'
        )
    return f"""<mujoco model="ur10e_push">
{MJCF_HEAD}
<option timestep="{cfg.robot.physics_substep_s:.10g}" integrator="implicitfast" cone="elliptic"
 impratio="10" gravity="0 0 -9.81"/>
{MJCF_DEFAULTS}
<worldbody>
<light pos="0 0 3" dir="0 0 -1"/>
{ur10e.arm_body()}
<geom class="vis" name="table_body" type="box" size="{ur10e.fmt(TABLE_HALF)}" pos="{ur10e.fmt(table_c)}"
 rgba="0.5 0.4 0.3 1"/>
{top}
<body name="box" pos="{ur10e.fmt(lay.box_start)}">
<freejoint name="box_free"/>
<inertial pos="0 0 0" mass="{sc.box_mass:.10g}" diaginertia="{ur10e.fmt([box_i] * 3)}"/>
<geom name="box" type="box" size="{ur10e.fmt([h] * 3)}" friction="{mu:.10g} 0.005 0.0001"
 rgba="0.2 0.4 0.8 1"/>
</body>
</worldbody>
<contact>
{top_pairs}
<pair name="tool_box" geom1="paddle" geom2="box" condim="{tool_condim}"
 friction="{mt:.10g} {mt:.10g} 0.005 0.0001 0.0001"/>
</contact>
<actuator>
{chr(10).join(actuators)}
</actuator>
<sensor>
<force name="ft_force" site="flange"/>
<torque name="ft_torque" site="flange"/>
</sensor>
</mujoco>
"""
