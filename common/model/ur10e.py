"""The UR10e: published DH, dynamics and limits (docs/ur10e.md), its pusher tool, and the arm's MJCF."""

from __future__ import annotations

import math

import numpy as np

# Official DH parameters (docs/ur10e.md, "Kinematics: DH parameters").
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)  # [m]
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)  # [m]
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)  # [rad]

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINK_NAMES = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")

# Dynamics (docs/ur10e.md, "Dynamics": ur_description physical_parameters.yaml).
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

# Joint limits (docs/ur10e.md, "Joint limits": joint_limits.yaml, UR10e user manual).
Q_LIMIT = 2.0 * math.pi  # +-360 deg
QD_MAX = np.deg2rad([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])  # [rad/s]
TORQUE_MAX = (330.0, 330.0, 150.0, 54.0, 54.0, 54.0)  # [Nm]

# The armature stands for the reflected rotor inertia (assumed: UR does not publish it).
ARMATURE = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)  # [kg m^2]

# Pusher tool on the flange (our design): an aluminium rod along the flange z axis carrying a
# paddle whose flat face looks along flange +x. Mass 0.2 + 0.3 = 0.5 kg.
ROD_RADIUS, ROD_LENGTH, ROD_MASS = 0.02, 0.15, 0.2  # [m], [m], [kg]
PADDLE_HALF = (0.02, 0.08, 0.05)  # half sizes x (thickness), y (width), z (height) [m]
PADDLE_MASS = 0.3  # [kg]
PADDLE_CENTER = (0.0, 0.0, ROD_LENGTH + PADDLE_HALF[2])  # flange frame [m]
TCP_OFFSET = (PADDLE_HALF[0], 0.0, PADDLE_CENTER[2])  # centre of the pushing face, flange frame


def dh_flange(q: np.ndarray) -> np.ndarray:
    """4x4 base->flange transform from the DH table: prod Rz(q) Tz(d) Tx(a) Rx(alpha)."""
    t = np.eye(4)
    for qi, a, d, al in zip(q, DH_A, DH_D, DH_ALPHA, strict=True):
        c, s, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array(
            [[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return t


def fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.atleast_1d(v))


def _quat_x(angle: float) -> str:
    return fmt((math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0))


def mat2quat(r: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix, by its largest component (w >= 0 when
    the trace is positive), as MuJoCo's compiler reads <inertial quat>."""
    t = r[0, 0] + r[1, 1] + r[2, 2]
    if t > 0.0:
        w = 0.5 * math.sqrt(1.0 + t)
        q = (
            w,
            0.25 * (r[2, 1] - r[1, 2]) / w,
            0.25 * (r[0, 2] - r[2, 0]) / w,
            0.25 * (r[1, 0] - r[0, 1]) / w,
        )
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        x = 0.5 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = (
            0.25 * (r[2, 1] - r[1, 2]) / x,
            x,
            0.25 * (r[0, 1] + r[1, 0]) / x,
            0.25 * (r[0, 2] + r[2, 0]) / x,
        )
    elif r[1, 1] > r[2, 2]:
        y = 0.5 * math.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        q = (
            0.25 * (r[0, 2] - r[2, 0]) / y,
            0.25 * (r[0, 1] + r[1, 0]) / y,
            y,
            0.25 * (r[1, 2] + r[2, 1]) / y,
        )
    else:
        z = 0.5 * math.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        q = (
            0.25 * (r[1, 0] - r[0, 1]) / z,
            0.25 * (r[0, 2] + r[2, 0]) / z,
            0.25 * (r[1, 2] + r[2, 1]) / z,
            z,
        )
    q = np.array(q)
    return q / np.linalg.norm(q)


def _inertial(mass: float, com, inertia6, roll: float) -> str:
    """<inertial> with the tensor turned into the body frame and diagonalised (quat + diag)."""
    ixx, ixy, ixz, iyy, iyz, izz = inertia6
    i_frame = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    c, s = math.cos(roll), math.sin(roll)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    w, v = np.linalg.eigh(rot @ i_frame @ rot.T)
    if np.linalg.det(v) < 0:
        v[:, 0] = -v[:, 0]
    quat = mat2quat(v)
    return f'<inertial pos="{fmt(com)}" quat="{fmt(quat)}" mass="{mass:.10g}" diaginertia="{fmt(w)}"/>'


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


def arm_body() -> str:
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
        out.append(f'<body name="{LINK_NAMES[k]}_link" pos="{fmt(pos)}" quat="{quat}" gravcomp="1">')
        out.append(
            f'<joint name="{JOINT_NAMES[k]}" axis="0 0 1" range="{-Q_LIMIT:.10g} {Q_LIMIT:.10g}" '
            f'armature="{ARMATURE[k]}" actuatorfrcrange="{-TORQUE_MAX[k]} {TORQUE_MAX[k]}"/>'
        )
        out.append(_inertial(LINK_MASS[k], com, LINK_INERTIA[k], LINK_INERTIA_ROLL[k]))
        a, d = DH_A[k], DH_D[k]
        if d != 0.0:
            out.append(f'<geom class="vis" type="capsule" size="0.05" fromto="0 0 0 0 0 {fmt(d)}"/>')
        if a != 0.0:
            out.append(
                f'<geom class="vis" type="capsule" size="0.05" fromto="0 0 {fmt(d)} {fmt(a)} 0 {fmt(d)}"/>'
            )
        pos, quat = (a, 0.0, d), _quat_x(DH_ALPHA[k])
        closing.append("</body>")
    out.append(_tool(pos, quat))
    return "\n".join(out + closing + ["</body>"])


def _tool(pos, quat) -> str:
    return "\n".join(
        [
            f'<body name="tool" pos="{fmt(pos)}" quat="{quat}" gravcomp="1">',
            _tool_inertial(),
            '<site name="flange" pos="0 0 0" size="0.01"/>',
            f'<geom class="vis" name="rod" type="cylinder" size="{ROD_RADIUS} {ROD_LENGTH / 2}" '
            f'pos="0 0 {ROD_LENGTH / 2}"/>',
            f'<geom name="paddle" type="box" size="{fmt(PADDLE_HALF)}" pos="{fmt(PADDLE_CENTER)}" '
            'contype="0" conaffinity="0" rgba="0.9 0.5 0.1 1"/>',
            f'<site name="tcp" pos="{fmt(TCP_OFFSET)}" size="0.01"/>',
            "</body>",
        ]
    )


# Every geom of the arm is visual only; the scene declares the contacts it wants as explicit pairs.
MJCF_HEAD = """<compiler angle="radian" autolimits="true" inertiafromgeom="false"/>"""
MJCF_DEFAULTS = """<default>
<geom contype="0" conaffinity="0"/>
<default class="vis"><geom contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/></default>
</default>"""


def arm_mjcf() -> str:
    """The arm alone (base at the origin, the pusher on the flange, sites "flange" and "tcp"):
    the model the controller's kinematics are built from, and the arm of the simulated scene."""
    return f"""<mujoco model="ur10e">
{MJCF_HEAD}
{MJCF_DEFAULTS}
<worldbody>
{arm_body()}
</worldbody>
</mujoco>
"""
