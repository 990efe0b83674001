"""Generate the KUKA LBR iiwa 14 R820 + human body-part MJCF from published data (docs/method.md §15).

Sources, each value written once here:

* Kinematics: the joint origins (xyz m, rpy rad, URDF convention) of Drake's
  ``manipulation/models/iiwa_description/urdf/iiwa14_primitive_collision.urdf`` (RobotLocomotion/drake,
  BSD-3), which splits KUKA's published link lengths d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m
  (LBR iiwa 14 R820 specification) at the housings: 0.1575 + 0.2025, 0.2045 + 0.2155,
  0.1845 + 0.2155, 0.081 + 0.045 m.
* Joint ranges (±170, ±120, ±170, ±120, ±170, ±120, ±175 deg), maximum speeds (85, 85, 100, 75, 130,
  135, 135 deg/s) and maximum torques (320, 320, 176, 176, 110, 40, 40 N m): KUKA's LBR iiwa 14 R820
  specification sheet, the same values as that URDF's ``<limit>`` tags.
* Inertials (mass, centre of mass, principal moments): the same Drake URDF (its identified values;
  it notes the CAD masses beside them).
* Collision geometry: one capsule per link, of the length and radius of that URDF's primitive
  cylinders (links 1-5) or sized to the housings (links 6, 7, where it uses meshes). They carry
  ``contype="2"`` like the UR10e's pads, so only link-human contacts exist.

As on the UR10e model (docs/method.md §1, §10): no gravity, no joint damping or armature, one
velocity servo per joint. Run ``python -m skinjax.model.iiwa14`` to rewrite ``iiwa14.xml``.
"""
from __future__ import annotations

import pathlib

import numpy as np

from skinjax.errors import InputError
from skinjax.model import build

JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
LINK_NAMES = tuple(f"iiwa_link_{i}" for i in range(1, 8))
BASE_BODY = "iiwa_link_0"
_PI = 3.141592653589793
_HALF_PI = 1.570796326794897
# joint origins in the parent link's frame (Drake's iiwa14 URDF): xyz m, rpy rad
JOINT_ORIGINS = {
    "iiwa_link_1": ((0.0, 0.0, 0.1575), (0.0, 0.0, 0.0)),
    "iiwa_link_2": ((0.0, 0.0, 0.2025), (_HALF_PI, 0.0, _PI)),
    "iiwa_link_3": ((0.0, 0.2045, 0.0), (_HALF_PI, 0.0, _PI)),
    "iiwa_link_4": ((0.0, 0.0, 0.2155), (_HALF_PI, 0.0, 0.0)),
    "iiwa_link_5": ((0.0, 0.1845, 0.0), (-_HALF_PI, _PI, 0.0)),
    "iiwa_link_6": ((0.0, 0.0, 0.2155), (_HALF_PI, 0.0, 0.0)),
    "iiwa_link_7": ((0.0, 0.081, 0.0), (-_HALF_PI, _PI, 0.0)),
}
FLANGE_M = 0.045  # iiwa_link_7 origin to the media flange, along its z axis
JOINT_RANGE_RAD = tuple(np.deg2rad((170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)).tolist())
VELOCITY_LIMIT_RAD_S = tuple(np.deg2rad((85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)).tolist())
EFFORT_LIMIT_NM = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
# Velocity-servo gains (N m s/rad): a tracking time constant M_jj / kv of about 7.5 ms at the first
# start pose, (-0.6, 0.6, 0, -1.6, 0, 0.9, 0) (M_jj 2.19, 2.90, 0.845, 0.826, 0.0194, 0.0168, 0.001 kg m^2),
# like the UR10e's
# (docs/method.md §1)
SERVO_KV = (300.0, 400.0, 110.0, 110.0, 2.5, 2.2, 0.15)
# the flange at (0.668, -0.282, 0.367) m. The first pose, (-0.6, 0.6, 0, -1.6, 0, 0.9, 0) (flange
# 0.57 m from A2), folded A4 onto its 120 deg limit on the -x line (the limit's constraint force
# then reads as an external torque); from this one A4 stays 0.25 rad inside it
START_POSE_RAD = (-0.4, 0.9, 0.0, -1.0, 0.0, 1.1, 0.0)
# the pick-and-place lines (docs/method.md §2) scaled into the iiwa's reach (0.82 m from A2)
# link inertials (Drake's iiwa14 URDF): mass kg, COM xyz m, principal moments (ixx, iyy, izz) kg m^2,
# principal axes along the link frame
INERTIALS = {
    "iiwa_link_1": (5.76, (0.0, -0.03, 0.12), (0.033, 0.0333, 0.0123)),
    "iiwa_link_2": (6.35, (0.0003, 0.059, 0.042), (0.0305, 0.0304, 0.011)),
    "iiwa_link_3": (3.5, (0.0, 0.03, 0.13), (0.025, 0.0238, 0.0076)),
    "iiwa_link_4": (3.5, (0.0, 0.067, 0.034), (0.017, 0.0164, 0.006)),
    "iiwa_link_5": (3.5, (0.0001, 0.021, 0.076), (0.01, 0.0087, 0.00449)),
    "iiwa_link_6": (1.8, (0.0, 0.0006, 0.0004), (0.0049, 0.0047, 0.0036)),
    "iiwa_link_7": (1.2, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
}
BASE_INERTIAL = (5.0, (-0.1, 0.0, 0.07), (0.05, 0.06, 0.03))  # iiwa_link_0, fixed
# Drake's primitive collision cylinders of links 1-5 (centre xyz m, rpy rad, length m, radius m in
# the link frame), each written here as the capsule of the same length and radius
COLLISION_CYLINDERS = {
    "iiwa_link_1": ((0.0, -0.014, 0.14), (0.0, 0.0, 0.0), 0.29, 0.101),
    "iiwa_link_2": ((0.0, 0.056, 0.035), (_HALF_PI, 0.0, 0.0), 0.29, 0.101),
    "iiwa_link_3": ((0.0, 0.025, 0.137), (0.0, 0.0, 0.0), 0.29, 0.092),
    "iiwa_link_4": ((0.0, 0.056, 0.025), (_HALF_PI, 0.0, 0.0), 0.25, 0.092),
    "iiwa_link_5": ((0.0, 0.03, 0.13), (-0.3, 0.0, 0.0), 0.29, 0.07),
}
# links 6 and 7 (meshes in that URDF): the A6 housing towards A7 (0.081 m on), and the A7 housing
# up to the flange (0.045 m past A7) (from, to xyz m, radius m); they overlap only at the joint, so the
# body part can touch either alone
HOUSING_CAPSULES = {
    "iiwa_link_6": ((0.0, 0.0, 0.0), (0.0, 0.04, 0.0), 0.06),
    "iiwa_link_7": ((0.0, 0.0, 0.02), (0.0, 0.0, 0.03), 0.045),
}


def collision_capsule(link: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(from, to, radius) of a link's collision capsule in its frame, m."""
    if link in HOUSING_CAPSULES:
        a, b, r = HOUSING_CAPSULES[link]
        return np.asarray(a, float), np.asarray(b, float), r
    center, rpy, length, r = COLLISION_CYLINDERS[link]
    half = build.rpy_matrix(rpy)[:, 2] * (length / 2 - r)
    return np.asarray(center) - half, np.asarray(center) + half, r


# Contact locations of the rollouts (docs/method.md §15.5): a "pad" per link a person can meet, its
# link's collision capsule (no skin: the pads only place the body part and book the contact; the
# detection is the joint torques'). Links 1 and 2, the shoulder housings, turn nearly in place
# about A1 / A2, and a body part placed at link 2 also meets link 1's capsule: no pads. Body
# parts as the UR10e's: A3 to the elbow housing the upper arm, the forearm and the A6 housing the
# lower arm, the flange housing (A7) the hand.
PAD_LINKS = {"iiwa_link_3": "upper_arm", "iiwa_link_4": "upper_arm", "iiwa_link_5": "lower_arm",
             "iiwa_link_6": "lower_arm", "iiwa_link_7": "hand"}
BODY_PARTS = build.BODY_PARTS
PAD_FRAME_RPY = (0.0, _HALF_PI, 0.0)  # pad normal (frame z) = the link frame's x, normal to every capsule's axis


def link_pad(link: str, body_part: str) -> build.PadSpec:
    """The pad of a link: its collision capsule's centre (the pad point), axis and half-length."""
    a, b, _ = collision_capsule(link)
    c, half = (a + b) / 2, float(np.linalg.norm(b - a)) / 2
    axis = (b - a) / (2 * half)
    vec = lambda x: tuple(float(v) for v in x)
    return build.PadSpec(link, vec(c), PAD_FRAME_RPY, vec(c), vec(axis), half, body_part)


PADS = tuple(link_pad(link, part) for link, part in PAD_LINKS.items())
MASS_SETS = ("drake",)
MJCF_PATH = pathlib.Path(__file__).with_name("iiwa14.xml")


def build_mjcf(mass_set: str = "drake") -> str:
    """Return the MJCF text of the iiwa 14 and the human body part."""
    if mass_set not in MASS_SETS:
        raise InputError("mass_set", f"unknown {mass_set!r} for the iiwa14; choose one of {', '.join(MASS_SETS)}")
    v = build._vec_exact
    vis = 'contype="0" conaffinity="0" group="1" rgba="1 0.42 0.04 1"'

    def link_xml(idx: int) -> str:
        name = LINK_NAMES[idx]
        pos, rpy = JOINT_ORIGINS[name]
        mass, com, diag = INERTIALS[name]
        rng = JOINT_RANGE_RAD[idx]
        a, b, r = collision_capsule(name)
        geoms = (f'<geom name="{name}_collision" type="capsule" fromto="{build._vec(a)} {build._vec(b)}" size="{r!r}"'
                 f' contype="2" conaffinity="0" condim="1" group="2" rgba="1 0.42 0.04 1"/>\n')
        if name in PAD_LINKS:  # the pad's point, touch volume and frame on the capsule
            i = list(PAD_LINKS).index(name)
            pad = PADS[i]
            q = build._vec(build._rpy_quat(pad.frame_rpy))
            geoms += (f'<site name="pad{i}" pos="{build._vec(pad.center)}" quat="{q}" size="0.01"/>\n'
                      f'<site name="pad{i}_touch" type="capsule" fromto="{build._vec(a)} {build._vec(b)}"'
                      f' size="{r + 0.004:.6g}" group="4" rgba="0 0 0 0"/>\n'
                      f'<site name="pad{i}_frame" pos="{build._vec(pad.center)}" quat="{q}" size="0.005" group="4"/>\n')
        tail = ""
        if idx == len(LINK_NAMES) - 1:
            tail = (f'<site name="tcp" pos="0.0 0.0 {FLANGE_M!r}" size="0.01"/>\n'
                    f'<site name="tool0" pos="0.0 0.0 {FLANGE_M!r}" size="0.005"/>\n')
        inner = link_xml(idx + 1) if idx + 1 < len(LINK_NAMES) else ""
        return (f'<body name="{name}" pos="{v(pos)}" euler="{v(rpy)}">\n'
                f'<inertial pos="{v(com)}" mass="{mass!r}" diaginertia="{v(diag)}"/>\n'
                f'<joint name="{JOINT_NAMES[idx]}" axis="0 0 1" range="{-rng!r} {rng!r}"/>\n'
                f'<site name="{name}_origin" pos="0 0 0" size="0.005" group="4"/>\n'
                + geoms + tail + inner + "</body>\n")

    actuators = "\n".join(
        f'<velocity name="{j}" joint="{j}" kv="{kv!r}" ctrlrange="{-vl!r} {vl!r}" forcerange="{-e!r} {e!r}"/>'
        for j, kv, vl, e in zip(JOINT_NAMES, SERVO_KV, VELOCITY_LIMIT_RAD_S, EFFORT_LIMIT_NM))
    touch = "\n".join(f'<touch name="pad{i}_touch" site="pad{i}_touch"/>' for i in range(len(PADS)))
    bm, bcom, bdiag = BASE_INERTIAL
    return f"""<mujoco model="iiwa14">
<!-- generated by skinjax/model/iiwa14.py (mass set: {mass_set}); do not edit by hand -->
{build.SIM_OPTIONS_XML}<worldbody>
<body name="{BASE_BODY}" pos="0 0 0">
<inertial pos="{v(bcom)}" mass="{bm!r}" diaginertia="{v(bdiag)}"/>
<geom type="cylinder" fromto="0 0 0 0 0 0.1575" size="0.11" {vis}/>
{link_xml(0)}</body>
{build.human_xml()}</worldbody>
<actuator>
{actuators}
</actuator>
<sensor>
{touch}
{build.HUMAN_SENSORS_XML}</sensor>
</mujoco>
"""


def main() -> None:
    MJCF_PATH.write_text(build_mjcf())
    print(MJCF_PATH)


if __name__ == "__main__":
    main()
