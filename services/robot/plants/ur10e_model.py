"""MJCF generator for the UR10e box-pushing stand-in, from the published UR10e parameters."""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from common.config import Config

# Official DH parameters (reference/UR10E.md, "Kinematics: official DH parameters").
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)  # [m]
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)  # [m]
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)  # [rad]

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINK_NAMES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")

# Dynamics (reference/UR10E.md, "Dynamics": ur_description physical_parameters.yaml).
BASE_MASS = 4.0  # [kg]
LINK_MASS = (7.369, 13.051, 3.989, 2.1, 1.98, 0.615)  # [kg]
# CoM in the URDF link frames. URDF link k = DH frame k-1, turned by q_k, then moved d_k along z
# (derived from ur_description's default_kinematics.yaml), so in body k it sits at com + (0, 0, d_k).
LINK_COM = (
    (0.021, -0.027, 0.0),
    (-0.2327, 0.0, 0.158),
    (-0.33155, 0.0, 0.068),
    (0.0, -0.018, 0.007),
    (0.0, 0.018, -0.007),
    (0.0, 0.0, -0.026),
)
# (ixx, ixy, ixz, iyy, iyz, izz) [kg m^2], about the CoM, in the inertia frame.
LINK_INERTIA = (
    (0.03408, 0.00002, -0.00425, 0.03529, 0.00008, 0.02156),
    (0.02814, 0.00005, -0.01561, 0.77068, 0.00002, 0.76943),
    (0.01014, 0.00008, 0.00916, 0.30928, 0.0, 0.30646),
    (0.00296, -0.00001, 0.0, 0.00222, -0.00024, 0.00258),
    (0.00296, -0.00001, 0.0, 0.00222, -0.00024, 0.00258),
    (0.00040, 0.0, 0.0, 0.00041, 0.0, 0.00034),
)
# Inertia-frame roll about the link x axis: shoulder pi/2, wrist_1 pi/2, wrist_2 -pi/2.
LINK_INERTIA_ROLL = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

# Joint limits (reference/UR10E.md, "Joint limits": joint_limits.yaml, UR10e user manual).
Q_LIMIT = 2.0 * math.pi  # +-360 deg
QD_MAX = np.deg2rad([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])  # [rad/s]
TORQUE_MAX = (330.0, 330.0, 150.0, 54.0, 54.0, 54.0)  # [Nm]

# Joint servo (a UR holds speedj stiffly): tau = KV (qd_ref - qd) + KP (q_ref - q), q_ref = int qd_ref.
# Our tuning against the joint inertia at home, I = (10.7, 11.2, 3.1, 0.14, 0.10, 0.05) kg m^2
# (mj_fullM, armature included): KV/I >= 280/s (velocity time constant <= 4 ms) and damping ratio
# KV / (2 sqrt(KP I)) in [0.9, 1.7]. The armature stands for the reflected rotor inertia (assumed,
# UR does not publish it).
SERVO_KV = (3000.0, 3000.0, 1000.0, 100.0, 100.0, 60.0)  # [Nm s/rad]
SERVO_KP = (2.5e5, 2.5e5, 1.0e5, 1.0e4, 1.0e4, 6.0e3)  # [Nm/rad]
ARMATURE = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [kg m^2]

# Pusher tool on the flange (our design): an aluminium rod along the flange z axis carrying a
# paddle whose flat face looks along flange +x. Mass 0.2 + 0.3 = 0.5 kg.
ROD_RADIUS, ROD_LENGTH, ROD_MASS = 0.02, 0.15, 0.2  # [m], [m], [kg]
PADDLE_HALF = (0.02, 0.08, 0.05)  # half sizes x (thickness), y (width), z (height) [m]
PADDLE_MASS = 0.3  # [kg]
PADDLE_CENTER = (0.0, 0.0, ROD_LENGTH + PADDLE_HALF[2])  # flange frame [m]
TCP_OFFSET = (PADDLE_HALF[0], 0.0, PADDLE_CENTER[2])  # centre of the pushing face, flange frame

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


def dh_flange(q: np.ndarray) -> np.ndarray:
    """4x4 base->flange transform from the DH table: prod Rz(q) Tz(d) Tx(a) Rx(alpha)."""
    t = np.eye(4)
    for qi, a, d, al in zip(q, DH_A, DH_D, DH_ALPHA, strict=True):
        c, s, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array(
            [[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return t


def layout(cfg: Config) -> Layout:
    """Home pose, TCP at home, and the box start touching (plus initial_gap_m) the tool face."""
    q = np.array(HOME_Q)
    t = dh_flange(q)
    tcp = t[:3, :3] @ np.array(TCP_OFFSET) + t[:3, 3]
    s = cfg.scenario.box_size_m
    top = tcp[2] - PUSH_HEIGHT
    box = np.array([tcp[0], tcp[1] + cfg.scenario.initial_gap_m + s / 2, top + s / 2])
    return Layout(q, tcp, box, float(top))


def _f(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.atleast_1d(v))


def _quat_x(angle: float) -> str:
    return _f((math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0))


def _inertial(mass: float, com, inertia6, roll: float) -> str:
    """<inertial> with the tensor turned into the body frame and diagonalised (quat + diag)."""
    ixx, ixy, ixz, iyy, iyz, izz = inertia6
    i_frame = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    c, s = math.cos(roll), math.sin(roll)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    w, v = np.linalg.eigh(rot @ i_frame @ rot.T)
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, v.flatten())
    return f'<inertial pos="{_f(com)}" quat="{_f(quat)}" mass="{mass:.10g}" diaginertia="{_f(w)}"/>'


def _tool_inertial() -> str:
    """Rod (solid cylinder) plus paddle (solid cuboid), about the joint CoM, flange frame."""
    r, h = ROD_RADIUS, ROD_LENGTH
    rod_c = np.array([0.0, 0.0, h / 2])
    rod_i = np.diag([ROD_MASS * (3 * r * r + h * h) / 12] * 2 + [ROD_MASS * r * r / 2])
    x, y, z = (2 * v for v in PADDLE_HALF)
    pad_c = np.array(PADDLE_CENTER)
    pad_i = PADDLE_MASS / 12 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    m = ROD_MASS + PADDLE_MASS
    com = (ROD_MASS * rod_c + PADDLE_MASS * pad_c) / m
    inertia = np.zeros((3, 3))
    for mi, ci, ii in ((ROD_MASS, rod_c, rod_i), (PADDLE_MASS, pad_c, pad_i)):
        d = ci - com
        inertia += ii + mi * (d @ d * np.eye(3) - np.outer(d, d))
    six = (inertia[0, 0], inertia[0, 1], inertia[0, 2], inertia[1, 1], inertia[1, 2], inertia[2, 2])
    return _inertial(m, com, six, 0.0)


def _arm() -> str:
    """The DH chain: body k holds hinge k on its z axis; its child sits at (a_k, 0, d_k), Rx(alpha_k)."""
    closing = []
    out = [
        f'<body name="base" pos="0 0 0"><inertial pos="0 0 0.02" mass="{BASE_MASS}" '
        'diaginertia="0.0061 0.0061 0.0113"/>',
        '<geom class="vis" type="cylinder" size="0.075 0.019" pos="0 0 0.019"/>',
    ]
    pos, quat = (0.0, 0.0, 0.0), _quat_x(0.0)
    for k in range(6):
        com = np.add(LINK_COM[k], (0.0, 0.0, DH_D[k]))
        out.append(f'<body name="{LINK_NAMES[k]}_link" pos="{_f(pos)}" quat="{quat}" gravcomp="1">')
        out.append(
            f'<joint name="{JOINT_NAMES[k]}" axis="0 0 1" range="{-Q_LIMIT:.10g} {Q_LIMIT:.10g}" '
            f'armature="{ARMATURE[k]}" actuatorfrcrange="{-TORQUE_MAX[k]} {TORQUE_MAX[k]}"/>'
        )
        out.append(_inertial(LINK_MASS[k], com, LINK_INERTIA[k], LINK_INERTIA_ROLL[k]))
        a, d = DH_A[k], DH_D[k]
        if d != 0.0:
            out.append(f'<geom class="vis" type="capsule" size="0.05" fromto="0 0 0 0 0 {_f(d)}"/>')
        if a != 0.0:
            out.append(
                f'<geom class="vis" type="capsule" size="0.05" fromto="0 0 {_f(d)} {_f(a)} 0 {_f(d)}"/>'
            )
        pos, quat = (a, 0.0, d), _quat_x(DH_ALPHA[k])
        closing.append("</body>")
    out.append(_tool(pos, quat))
    return "\n".join(out + closing + ["</body>"])


def _tool(pos, quat) -> str:
    return "\n".join(
        [
            f'<body name="tool" pos="{_f(pos)}" quat="{quat}" gravcomp="1">',
            _tool_inertial(),
            '<site name="flange" pos="0 0 0" size="0.01"/>',
            f'<geom class="vis" name="rod" type="cylinder" size="{ROD_RADIUS} {ROD_LENGTH / 2}" '
            f'pos="0 0 {ROD_LENGTH / 2}"/>',
            f'<geom name="paddle" type="box" size="{_f(PADDLE_HALF)}" pos="{_f(PADDLE_CENTER)}" '
            'contype="0" conaffinity="0" rgba="0.9 0.5 0.1 1"/>',
            f'<site name="tcp" pos="{_f(TCP_OFFSET)}" size="0.01"/>',
            "</body>",
        ]
    )


def mjcf(cfg: Config) -> str:
    """The whole scene: arm + pusher, table, free box; only the explicit pairs below collide."""
    sc, lay = cfg.scenario, layout(cfg)
    mu, mt, s = sc.box_friction, sc.tool_box_friction, sc.box_size_m
    h = s / 2
    box_i = sc.box_mass * s * s / 6  # solid cube
    table_c = (lay.box_start[0], 0.0, lay.table_top_z - TABLE_HALF[2])
    table_top = (lay.box_start[0], 0.0, lay.table_top_z)  # the plane the box slides on
    tool_condim = 3 if mt > 0 else 1
    actuators = []
    for k, name in enumerate(JOINT_NAMES):
        actuators.append(f'<velocity name="{name}_v" joint="{name}" kv="{SERVO_KV[k]}"/>')
        actuators.append(
            f'<intvelocity name="{name}_p" joint="{name}" kp="{SERVO_KP[k]}" '
            f'actrange="{-Q_LIMIT:.10g} {Q_LIMIT:.10g}"/>'
        )
    return f"""<mujoco model="ur10e_push">
<compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
<option timestep="{cfg.robot.physics_substep_s:.10g}" integrator="implicitfast" cone="elliptic"
 impratio="10" gravity="0 0 -9.81"/>
<default>
<geom contype="0" conaffinity="0"/>
<default class="vis"><geom contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/></default>
</default>
<worldbody>
<light pos="0 0 3" dir="0 0 -1"/>
{_arm()}
<geom class="vis" name="table_body" type="box" size="{_f(TABLE_HALF)}" pos="{_f(table_c)}"
 rgba="0.5 0.4 0.3 1"/>
<geom name="table" type="plane" size="{_f(TABLE_HALF[:2])} 0.1" pos="{_f(table_top)}"
 friction="{mu:.10g} 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
<body name="box" pos="{_f(lay.box_start)}">
<freejoint name="box_free"/>
<inertial pos="0 0 0" mass="{sc.box_mass:.10g}" diaginertia="{_f([box_i] * 3)}"/>
<geom name="box" type="box" size="{_f([h] * 3)}" friction="{mu:.10g} 0.005 0.0001"
 rgba="0.2 0.4 0.8 1"/>
</body>
</worldbody>
<contact>
<pair name="box_table" geom1="box" geom2="table" condim="3"
 friction="{mu:.10g} {mu:.10g} 0.005 0.0001 0.0001"/>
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
