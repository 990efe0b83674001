"""Generate the UR10e + AIRSKIN + human body-part MJCF from published parameters.

The kinematic chain follows Universal Robots' ``ur_description`` (``base_link`` is the
world frame; ``base_link_inertia`` is rotated 180 deg about z; joint origins use the
URDF's xyz/rpy, written here with ``eulerseq="XYZ"`` so rpy reads exactly as in a URDF).
Only primitive geoms are used. Only pad-human contacts exist (contype 2 on the pads,
conaffinity 2 on the human contact sphere).

Run ``python -m skinjax.model.build`` to rewrite ``ur10e_airskin.xml``.
"""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from skinjax import defaults as D
from skinjax.errors import InputError

# DH parameters of the UR10e (m).
D1, A2, A3, D4, D5, D6 = 0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655
TCP_OFFSET_M = 0.1667  # gripper_link along the tool axis from the flange
# OnRobot RG6 from its datasheet (OnRobot, "RG6 Flexible 2-Finger Gripper", technical sheet): product
# weight 1.25 kg, envelope H x W x D 262 x 180 x 75 mm. Modelled as a uniform solid box of that
# envelope on the flange (docs/method.md §1, "Gripper and TCP").
GRIPPER_MASS_KG = 1.25
GRIPPER_ENVELOPE_M = (0.075, 0.180, 0.262)  # tool0 x (depth), y (width, the fingers' stroke), z (height)


def gripper_inertia_kg_m2(mass_kg: float = GRIPPER_MASS_KG, envelope_m=GRIPPER_ENVELOPE_M) -> np.ndarray:
    """Principal moments (kg m^2) of a uniform solid box about its centre, in tool0 axes."""
    a, b, c = envelope_m
    return mass_kg / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
LINK_NAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
EFFORT_LIMIT_NM = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)
VELOCITY_LIMIT_RAD_S = (2.094, 2.094, 3.142, 3.142, 3.142, 3.142)
# Velocity-servo gains (N m s / rad): a tracking time constant of about 5-10 ms at the start pose,
# low enough that ordinary stops stay inside the torque limits.
SERVO_KV = (400.0, 400.0, 250.0, 10.0, 10.0, 2.0)

MASS_SETS_KG = {
    # masses of the authors' URDF (shoulder .. wrist_3)
    "paper": (7.778, 12.93, 3.87, 1.96, 1.96, 0.202),
    # UR's newer published values
    "ur": (7.369, 13.051, 3.989, 2.1, 1.98, 0.615),
}
BASE_MASS_KG = 4.0  # fixed base; counted only by the paper-compatible "moving mass" quirk

BODY_PARTS = D.BODY_PARTS

# --- the authors' robot (paper-compat, docs/method.md §14): their URDF verbatim,
# ctu-vras/adaptive-skin src/ur10e_simulator/bullet_ros/urdf/ur10e.urdf (the robot_description of
# their simulation.launch). Joint origins (xyz m, rpy rad) of their calibrated UR10e:
ROBOTS = ("nominal", "authors")
AUTHORS_JOINTS = {
    "shoulder_link": ("shoulder_pan", (0.0, 0.0, 0.1809877580908094), (0.0, 0.0, -1.90097651550647e-07)),
    "upper_arm_link": ("shoulder_lift", (0.0001654711577649769, 0.0, 0.0),
                       (1.570460766672098, 0.0, -3.944537106944846e-06)),
    "forearm_link": ("elbow", (-0.6123211101113366, 0.0, 0.0),
                     (3.1398871213204, -3.14132430956149, -3.141592613259764)),
    "wrist_1_link": ("wrist_1", (-0.5711103346125506, 0.0006004070349949782, 0.1746033163278061),
                     (3.138153975097802, 3.141169145914082, -3.141586795892695)),
    "wrist_2_link": ("wrist_2", (0.0001127593189565299, -0.1197786351506083, -1.792208295275806e-05),
                     (1.570945953502502, 0.0, -2.84695771717025e-06)),
    "wrist_3_link": ("wrist_3", (7.250097681839555e-05, 0.115643181850237, -0.0001160681323719041),
                     (1.569792652461999, 3.141592653589793, 3.141592621107618)),
}
# link inertials: mass kg, COM xyz m, inertial rpy rad, principal moments (ixx, iyy, izz) kg m^2
_W = (1.96, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.005108247956699999, 0.005108247956699999, 0.005512499999999999))
AUTHORS_INERTIALS = {
    "shoulder_link": (7.778, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                      (0.03147431257693659, 0.03147431257693659, 0.021875624999999996)),
    "upper_arm_link": (12.93, (-0.306, 0.0, 0.175), (0.0, 1.5707963267948966, 0.0),
                       (0.42175380379841093, 0.42175380379841093, 0.03636562499999999)),
    "forearm_link": (3.87, (-0.285775, 0.0, 0.0393), (0.0, 1.5707963267948966, 0.0),
                     (0.11079302548902206, 0.11079302548902206, 0.010884375)),
    "wrist_1_link": _W,
    "wrist_2_link": _W,
    "wrist_3_link": (0.202, (0.0, 0.0, -0.025), (0.0, 0.0, 0.0),
                     (0.00014434577559500002, 0.00014434577559500002, 0.00020452500000000002)),
}
AUTHORS_BASE_INERTIA = (0.0061063308908, 0.0061063308908, 0.01125)  # base_link_inertia, 4.0 kg
AUTHORS_VELOCITY_LIMIT_RAD_S = (2.2863813201125716, 2.2863813201125716) + (3.3335788713091694,) * 4
# onrobot_rg6_base_link: rg6_ur10_joint rpy from the flange; 0.7 kg, COM at its origin (the flange),
# full inertia (ixx, iyy, izz, ixy, ixz, iyz). The finger links hang off it on their own joints
# (outside every pad's KDL chain); here they are welded at finger_joint = 0.
AUTHORS_RG6_RPY = (0.0, 1.57, 0.0)
AUTHORS_RG6_MASS_KG = 0.7
AUTHORS_FINGER_MASS_KG = 0.05
AUTHORS_RG6_INERTIA = (0.001, 0.001, 0.001, 1e-06, 1e-06, 1e-06)  # the fingers' too
# (name, parent, xyz, rpy) in the URDF
AUTHORS_FINGERS = (
    ("left_outer_knuckle", "rg6", (0.0, -0.024112, 0.136813), (0.0, 0.0, 0.0)),
    ("left_inner_knuckle", "rg6", (0.0, -0.01272, 0.1595), (0.0, 0.0, 0.0)),
    ("left_inner_finger", "left_outer_knuckle", (0.0, -0.047334999999999995, 0.064495), (0.0, 0.0, 0.0)),
    ("right_outer_knuckle", "rg6", (0.0, 0.024112, 0.136813), (0.0, 0.0, 3.141592653589793)),
    ("right_inner_knuckle", "rg6", (0.0, 0.01272, 0.1595), (0.0, 0.0, -3.141592653589793)),
    ("right_inner_finger", "right_outer_knuckle", (0.0, -0.047334999999999995, 0.064495), (0.0, 0.0, 0.0)),
)


def velocity_limits_rad_s(robot: str = "nominal") -> tuple[float, ...]:
    return AUTHORS_VELOCITY_LIMIT_RAD_S if robot == "authors" else VELOCITY_LIMIT_RAD_S


def kdl_com_local_m(link: str) -> np.ndarray:
    """Centre of mass of an authors' link as their Python URDF->KDL parser places it (quirk f):
    rotated with the inertia by the inertial rpy (kdl_parser_py ``_toKdlInertia``:
    ``origin.M * RigidBodyInertia(m, origin.p, I)``), so upper_arm's (-0.306, 0, 0.175) becomes
    (0.175, 0, 0.306). In the link frame, m."""
    if link not in AUTHORS_INERTIALS:  # the RG6: COM at its origin, on the flange
        return np.zeros(3)
    _, com, rpy, _ = AUTHORS_INERTIALS[link]
    return rpy_matrix(rpy) @ np.asarray(com, float)


@dataclasses.dataclass(frozen=True)
class PadSpec:
    """One AIRSKIN pad: URDF frame plus our primitive shell (both in the parent link frame)."""

    parent: str
    frame_xyz: tuple[float, float, float]
    frame_rpy: tuple[float, float, float]
    center: tuple[float, float, float]  # capsule centre = the pad's contact point, m
    axis: tuple[float, float, float]  # capsule long axis (unit)
    half_length_m: float
    body_part: str

    @property
    def normal(self) -> np.ndarray:
        """Outward normal: the local z axis of the URDF pad frame."""
        return rpy_matrix(self.frame_rpy)[:, 2]


START_POSE_RAD = np.array((0.143, -1.785, 2.148, -0.338, 0.142, -0.032))  # the task's start (docs/method.md §2)
PAD_RADIUS_M = 0.03
PADS = (
    # upper arm: tube along -x at z=0.176, radius ~0.075
    PadSpec("upper_arm_link", (0, 0, 0), (0, 0, 0), (-0.06, 0, 0.28), (1, 0, 0), 0.06, "upper_arm"),
    PadSpec("upper_arm_link", (-0.325, 0, 0.175), (-1.57, 0, 0), (-0.325, 0.105, 0.176), (1, 0, 0), 0.16, "upper_arm"),
    PadSpec("upper_arm_link", (-0.325, 0, 0.175), (1.57, 0, 0), (-0.325, -0.105, 0.176), (1, 0, 0), 0.16, "upper_arm"),
    PadSpec("upper_arm_link", (-0.625, 0, 0.175), (0, 0, 0), (-0.58, 0, 0.28), (1, 0, 0), 0.06, "upper_arm"),
    # forearm: tube along -x at z=0.04, radius ~0.06
    PadSpec("forearm_link", (-0.01, 0, 0.04), (0, 3.14, 0), (-0.04, 0, -0.06), (1, 0, 0), 0.05, "lower_arm"),
    PadSpec("forearm_link", (-0.325, 0, 0.04), (-1.57, 0, 0), (-0.3, 0.09, 0.04), (1, 0, 0), 0.16, "lower_arm"),
    PadSpec("forearm_link", (-0.325, 0, 0.04), (1.57, 0, 0), (-0.3, -0.09, 0.04), (1, 0, 0), 0.16, "lower_arm"),
    PadSpec("forearm_link", (-0.575, 0, 0.04), (0, 3.14, 0), (-0.54, 0, -0.05), (1, 0, 0), 0.05, "lower_arm"),
    # wrists: housings along their joint axis z, radius ~0.05
    PadSpec("wrist_1_link", (0, 0, 0), (-1.57, 0, 0), (0, 0.08, 0), (0, 0, 1), 0.04, "lower_arm"),
    PadSpec("wrist_2_link", (0, 0, 0), (1.57, 0, 0), (0, -0.08, 0), (0, 0, 1), 0.04, "lower_arm"),
    # RG6 cover; frame given in the gripper base (= tool0) frame, converted below
    PadSpec("rg6_base", (0, 0, 0.1), (0, 1.57, 0), (0.075, 0, 0.1), (0, 0, 1), 0.05, "hand"),
)

HUMAN_PARK_POS = (0.0, 0.0, -5.0)  # where the body part waits before and after its contact
HUMAN_CONTACT_RADIUS_M = 0.04
HUMAN_PLATE_MASS_KG = 0.05  # light plate between pad and tissue spring
HUMAN_INERTIA_KG_M2 = 0.02  # of the body part's free body, about each axis
TIMESTEP_S = 0.0005  # physics step; with defaults.SUBSTEPS and the solver <option> below: docs/method.md §12
# Compiler, solver and contact defaults of every robot's MJCF (the UR10e's and the iiwa's): the
# convergence study of docs/method.md §12 (bench/convergence.py).
SIM_OPTIONS_XML = f"""<compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
<option timestep="{TIMESTEP_S}" gravity="0 0 0" integrator="implicitfast" solver="Newton" iterations="4" ls_iterations="8">
<flag eulerdamp="disable"/>
</option>
<default>
<geom solref="0.001 1" solimp="0.95 0.99 0.001"/>
</default>
"""


def rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


# tool0 (= RG6 base) in the wrist_3_link frame: wrist_3 -> flange -> tool0 of ur_description.
TOOL0_R = rpy_matrix((0, -np.pi / 2, -np.pi / 2)) @ rpy_matrix((np.pi / 2, 0, np.pi / 2))


def _mat_to_quat(r: np.ndarray) -> np.ndarray:
    w = np.sqrt(max(1e-12, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])


def _frame_site(i: int, pos, rot, fmt) -> str:
    return f'<site name="pad{i}_frame" pos="{fmt(pos)}" quat="{fmt(_mat_to_quat(rot))}" size="0.005" group="4"/>'


def _rpy_quat(rpy) -> np.ndarray:
    return _mat_to_quat(rpy_matrix(rpy))


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _vec_exact(v) -> str:
    """Full precision: the authors' values verbatim."""
    return " ".join(repr(float(x)) for x in v)


def _sym6(r: np.ndarray, full) -> str:
    """fullinertia (ixx iyy izz ixy ixz iyz) of a URDF inertia given in a frame rotated by r."""
    ixx, iyy, izz, ixy, ixz, iyz = full
    i = r @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ r.T
    return _vec_exact((i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]))


# the authors' RG6 base in the wrist_3_link frame: wrist_3 -> flange (their wrist_3_flange) -> rg6_ur10_joint.
# Its z axis is the tool axis within 0.8 mrad (their 1.57 for pi/2); its x axis is 90 deg from tool0's.
AUTHORS_RG6_R = rpy_matrix((0.0, -np.pi / 2, -np.pi / 2)) @ rpy_matrix(AUTHORS_RG6_RPY)


def pad_frame_in_link_frame(pad: PadSpec, robot: str = "nominal") -> tuple[np.ndarray, np.ndarray]:
    """(position, rotation) of a pad's URDF frame in its MJCF body frame; the authors' hand pad
    hangs off their RG6 base frame."""
    if robot == "authors" and pad.parent == "rg6_base":
        return AUTHORS_RG6_R @ np.array(pad.frame_xyz, float), AUTHORS_RG6_R @ rpy_matrix(pad.frame_rpy)
    _, fxyz, frot, _, _ = pad_in_link_frame(pad)
    return fxyz, frot


def pad_in_link_frame(pad: PadSpec) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(link, frame position, frame rotation, centre, axis) of a pad in its MJCF body frame."""
    rot = rpy_matrix(pad.frame_rpy)
    xyz, center, axis = np.array(pad.frame_xyz, float), np.array(pad.center, float), np.array(pad.axis, float)
    if pad.parent == "rg6_base":
        return "wrist_3_link", TOOL0_R @ xyz, TOOL0_R @ rot, TOOL0_R @ center, TOOL0_R @ axis
    return pad.parent, xyz, rot, center, axis


def _cylinder_inertia(mass: float, radius: float, length: float, axis: int) -> np.ndarray:
    """Diagonal inertia (kg m^2) of a solid cylinder along the given axis index."""
    i_ax = 0.5 * mass * radius**2
    i_tr = mass * (3 * radius**2 + length**2) / 12
    d = np.full(3, i_tr)
    d[axis] = i_ax
    return d


def human_xml() -> str:
    """The body part's free body, its plate on the tissue spring and its contact sphere (worldbody
    children, docs/method.md §1): the same on every robot."""
    k_series = 1.0 / (1.0 / D.STIFFNESS_N_M + 1.0 / D.PAD_STIFFNESS_N_M)
    return f"""<body name="human" pos="{_vec(HUMAN_PARK_POS)}">
<freejoint name="human_free"/>
<inertial pos="0 0 0" mass="{D.HUMAN_MASS_KG}" diaginertia="{HUMAN_INERTIA_KG_M2} {HUMAN_INERTIA_KG_M2} {HUMAN_INERTIA_KG_M2}"/>
<body name="human_plate" pos="0 0 0">
<joint name="human_spring" type="slide" axis="1 0 0" stiffness="{k_series:.6g}" range="-0.2 0.2" limited="false"/>
<inertial pos="0 0 0" mass="{HUMAN_PLATE_MASS_KG}" diaginertia="2e-5 2e-5 2e-5"/>
<geom name="human_contact" type="sphere" size="{HUMAN_CONTACT_RADIUS_M}" contype="0" conaffinity="2" condim="1" rgba="0.9 0.6 0.5 1"/>
<site name="human_contact" pos="0 0 0" size="{HUMAN_CONTACT_RADIUS_M + 0.004}" group="4"/>
</body>
</body>
"""


HUMAN_SENSORS_XML = """<jointpos name="human_spring" joint="human_spring"/>
<touch name="human_touch" site="human_contact"/>
<framepos name="human_pos" objtype="body" objname="human"/>
"""


def build_mjcf(mass_set: str = "paper", robot: str = "nominal") -> str:
    """Return the MJCF text of the robot, its skin and the human body part. ``robot="authors"``:
    the authors' URDF verbatim (paper-compat; their masses, so ``mass_set`` must be "paper")."""
    if mass_set not in MASS_SETS_KG:
        raise InputError("mass_set", f"unknown {mass_set!r}; choose one of {sorted(MASS_SETS_KG)}")
    if robot not in ROBOTS:
        raise InputError("robot", f"unknown {robot!r}; choose one of {', '.join(ROBOTS)}")
    if robot == "authors" and mass_set != "paper":
        raise InputError("mass_set", "paper-compat uses the authors' URDF masses: mass_set must be 'paper'")
    authors = robot == "authors"
    m = MASS_SETS_KG[mass_set]
    # Link inertials: UR-style cylinder approximations (COM in link frame).
    inertials = {
        "shoulder_link": ((0, 0, 0), _cylinder_inertia(m[0], 0.075, 0.178, 2)),
        "upper_arm_link": ((A2 / 2, 0, 0.176), _cylinder_inertia(m[1], 0.075, abs(A2), 0)),
        "forearm_link": ((A3 / 2, 0, 0.04), _cylinder_inertia(m[2], 0.06, abs(A3), 0)),
        "wrist_1_link": ((0, 0, 0), _cylinder_inertia(m[3], 0.06, 0.12, 2)),
        "wrist_2_link": ((0, 0, 0), _cylinder_inertia(m[4], 0.06, 0.12, 2)),
        "wrist_3_link": ((0, 0, -0.0229), _cylinder_inertia(m[5], 0.0375, 0.0345, 2)),
    }
    vis = 'contype="0" conaffinity="0" group="1" rgba="0.7 0.7 0.75 1"'
    visuals = {
        "shoulder_link": f'<geom type="capsule" fromto="0 0 -0.08 0 0 0.08" size="0.075" {vis}/>',
        "upper_arm_link": f'<geom type="capsule" fromto="0 0 0.176 {A2} 0 0.176" size="0.075" {vis}/>',
        "forearm_link": f'<geom type="capsule" fromto="0 0 0.04 {A3} 0 0.04" size="0.06" {vis}/>',
        "wrist_1_link": f'<geom type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.05" {vis}/>',
        "wrist_2_link": f'<geom type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.05" {vis}/>',
        "wrist_3_link": f'<geom type="cylinder" fromto="0 0 -0.03 0 0 0" size="0.045" {vis}/>',
    }
    joints = {
        "shoulder_link": ("shoulder_pan", (0, 0, D1), (0, 0, 0)),
        "upper_arm_link": ("shoulder_lift", (0, 0, 0), (np.pi / 2, 0, 0)),
        "forearm_link": ("elbow", (A2, 0, 0), (0, 0, 0)),
        "wrist_1_link": ("wrist_1", (A3, 0, D4), (0, 0, 0)),
        "wrist_2_link": ("wrist_2", (0, -D5, 0), (np.pi / 2, 0, 0)),
        "wrist_3_link": ("wrist_3", (0, D6, 0), (np.pi / 2, np.pi, np.pi)),
    }
    pads_by_link: dict[str, list[str]] = {n: [] for n in LINK_NAMES}
    for i, pad in enumerate(PADS):
        link, fxyz, frot, center, axis = pad_in_link_frame(pad)
        a = axis * pad.half_length_m
        pads_by_link[link].append(
            f'<geom name="pad{i}" type="capsule" fromto="{_vec(center - a)} {_vec(center + a)}" size="{PAD_RADIUS_M}"'
            f' contype="2" conaffinity="0" condim="1" group="2" rgba="0.2 0.4 0.9 0.6"/>\n'
            f'<site name="pad{i}" pos="{_vec(center)}" quat="{_vec(_mat_to_quat(frot))}" size="0.01"/>\n'
            f'<site name="pad{i}_touch" type="capsule" fromto="{_vec(center - a)} {_vec(center + a)}"'
            f' size="{PAD_RADIUS_M + 0.004}" group="4" rgba="0 0 0 0"/>\n'
            + _frame_site(i, *pad_frame_in_link_frame(pad, robot), _vec_exact if authors else _vec)
        )
    tool = TOOL0_R
    gripper_com = tool @ np.array([0, 0, GRIPPER_ENVELOPE_M[2] / 2])
    if authors:
        rg6_r = AUTHORS_RG6_R

        def finger_xml(parent):
            out = ""
            for name, par, xyz, rpy in AUTHORS_FINGERS:
                if par == parent:
                    out += (f'<body name="{name}" pos="{_vec_exact(xyz)}" euler="{_vec_exact(rpy)}">\n'
                            f'<inertial pos="0 0 0" mass="{AUTHORS_FINGER_MASS_KG}"'
                            f' fullinertia="{_sym6(np.eye(3), AUTHORS_RG6_INERTIA)}"/>\n'
                            + finger_xml(name) + '</body>\n')
            return out
        rg6 = (f'<body name="rg6" pos="0 0 0" quat="{_vec_exact(_mat_to_quat(rg6_r))}">\n'
               f'<inertial pos="0 0 0" mass="{AUTHORS_RG6_MASS_KG}"'
               f' fullinertia="{_sym6(np.eye(3), AUTHORS_RG6_INERTIA)}"/>\n'
               + finger_xml("rg6") + '</body>\n')
    else:
        rg6 = (f'<body name="rg6" pos="0 0 0">\n'
               f'<inertial pos="{_vec(gripper_com)}" mass="{GRIPPER_MASS_KG}"'
               f' diaginertia="{_vec(gripper_inertia_kg_m2())}"/>\n'
               f'<geom type="box" pos="{_vec(gripper_com)}" size="{_vec(np.array(GRIPPER_ENVELOPE_M) / 2)}" {vis}/>\n'
               f'</body>\n')
    extra = {
        "wrist_3_link": (
            rg6
            + (f'<site name="tcp" pos="{_vec_exact(AUTHORS_RG6_R @ np.array([0, 0, TCP_OFFSET_M]))}" size="0.01"/>\n'
               if authors else f'<site name="tcp" pos="{_vec(tool @ np.array([0, 0, TCP_OFFSET_M]))}" size="0.01"/>\n')
            + f'<site name="tool0" pos="0 0 0" quat="{_vec(_mat_to_quat(tool))}" size="0.005"/>'
        )
    }

    def inertial_xml(idx: int, name: str) -> str:
        if not authors:
            com, inertia = inertials[name]
            return f'<inertial pos="{_vec(com)}" mass="{m[idx]}" diaginertia="{_vec(inertia)}"/>\n'
        mass, com, rpy, diag = AUTHORS_INERTIALS[name]
        return (f'<inertial pos="{_vec_exact(com)}" quat="{_vec_exact(_rpy_quat(rpy))}" mass="{mass!r}"'
                f' diaginertia="{_vec_exact(diag)}"/>\n')

    def link_xml(idx: int) -> str:
        name = LINK_NAMES[idx]
        jname, pos, rpy = AUTHORS_JOINTS[name] if authors else joints[name]
        fmt = _vec_exact if authors else _vec
        inner = link_xml(idx + 1) if idx + 1 < len(LINK_NAMES) else ""
        rng = 2 * np.pi if idx != 2 else np.pi
        return (
            f'<body name="{name}" pos="{fmt(pos)}" euler="{fmt(rpy)}">\n'
            + inertial_xml(idx, name) +
            f'<joint name="{jname}" axis="0 0 1" range="{-rng:.6g} {rng:.6g}"/>\n'
            f'<site name="{name}_origin" pos="0 0 0" size="0.005" group="4"/>\n'
            + visuals[name] + "\n"
            + "\n".join(pads_by_link[name]) + "\n"
            + extra.get(name, "") + "\n"
            + inner
            + "</body>\n"
        )

    actuators = "\n".join(
        f'<velocity name="{j}" joint="{j}" kv="{kv}" ctrlrange="{-v} {v}" forcerange="{-e} {e}"/>'
        for j, kv, v, e in zip(JOINT_NAMES, SERVO_KV, velocity_limits_rad_s(robot), EFFORT_LIMIT_NM)
    )
    touch = "\n".join(f'<touch name="pad{i}_touch" site="pad{i}_touch"/>' for i in range(len(PADS)))
    return f"""<mujoco model="ur10e_airskin">
<!-- generated by skinjax/model/build.py (mass set: {mass_set}{"; the authors' URDF" if authors else ""}); do not edit by hand -->
{SIM_OPTIONS_XML}<worldbody>
<body name="base_link_inertia" pos="0 0 0" euler="0 0 3.14159265358979">
<inertial pos="0 0 0" mass="{BASE_MASS_KG}" diaginertia="{_vec_exact(AUTHORS_BASE_INERTIA) if authors else "0.0061 0.0061 0.011"}"/>
<geom type="cylinder" fromto="0 0 0 0 0 0.09" size="0.09" {vis}/>
{link_xml(0)}</body>
{human_xml()}</worldbody>
<actuator>
{actuators}
</actuator>
<sensor>
{touch}
{HUMAN_SENSORS_XML}</sensor>
</mujoco>
"""


MJCF_PATH = pathlib.Path(__file__).with_name("ur10e_airskin.xml")


def main() -> None:
    MJCF_PATH.write_text(build_mjcf("paper"))
    print(MJCF_PATH)


if __name__ == "__main__":
    main()
