"""The robot + skin + human body-part model and its metadata; the robot comes from a
description (``model.robots``, docs/method.md §15), the UR10e by default."""
from __future__ import annotations

import copy
import dataclasses
import functools
import pathlib

import mujoco
import numpy as np

from skinjax import defaults as D
from skinjax.errors import InputError
from skinjax.model import build, robots, tasks
from skinjax.model.build import MASS_SETS_KG
from skinjax.model.robots import ROBOTS, RobotDescription

MJCF_PATH: pathlib.Path = build.MJCF_PATH
DEFAULT_ROBOT = "nominal"  # the UR10e


@dataclasses.dataclass(frozen=True)
class ModelMeta:
    """Ids and constants of the compiled model (numpy, static under jit)."""

    n_pads: int
    pad_geom_ids: np.ndarray  # (P,)
    pad_site_ids: np.ndarray  # (P,) pad contact-point sites
    pad_frame_site_ids: np.ndarray  # (P,) URDF pad frames
    pad_body_ids: np.ndarray  # (P,)
    pad_body_part: np.ndarray  # (P,) index into defaults.BODY_PARTS (the policies' parts)
    pad_chain_len: np.ndarray  # (P,) moving bodies from base to the pad's body, inclusive
    pad_normal_local: np.ndarray  # (P, 3) outward normal in the pad's body frame
    pad_axis_local: np.ndarray  # (P, 3) capsule long axis in the pad's body frame
    pad_radius_m: float | np.ndarray  # one radius for all pads (the UR10e's), or (P,) per pad (the iiwa's links)
    pad_half_length_m: np.ndarray  # (P,)
    human_radius_m: float
    pad_touch_sensor_adr: np.ndarray  # (P,)
    joint_qpos_adr: np.ndarray  # (n,) n joints: 6 on the UR10e
    joint_dof_adr: np.ndarray  # (n,)
    tcp_site_id: int
    chain_body_ids: np.ndarray  # (B,) the description's chain_bodies: 7 on the UR10e
    chain_body_mass_kg: np.ndarray  # (B,)
    # (B, 3) where the paper-compat policies put each chain body's centre of mass, body frame: the
    # true COM, except on the authors' robot, where their KDL parser rotates it (build.kdl_com_local_m)
    chain_com_local_m: np.ndarray
    base_mass_kg: float
    human_body_id: int
    human_qpos_adr: int  # free joint: 7 qpos
    human_dof_adr: int  # free joint: 6 dofs
    spring_qpos_adr: int
    spring_dof_adr: int
    spring_joint_id: int
    spring_sensor_adr: int
    human_touch_sensor_adr: int
    human_pos_sensor_adr: int  # framepos of the body part's origin: 3 values
    mass_set: str
    robot: str = "nominal"  # robots.ROBOTS key: "authors" is their URDF (paper-compat)
    link_geom_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (G,) contact geoms
    link_geom_link: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (G,) their joint index
    description: RobotDescription = ROBOTS[DEFAULT_ROBOT]
    link_pad: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))  # (n,) pad of each link, -1 none

    @property
    def n_joints(self) -> int:
        return len(self.joint_dof_adr)

    @property
    def link_masses_kg(self) -> dict[str, float]:
        return {n: float(mm) for n, mm in zip(self.description.chain_bodies, self.chain_body_mass_kg)}


def _sensor_adr(m: mujoco.MjModel, name: str) -> int:
    return int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)])


def robot_for(paper_compat: bool, robot: str = DEFAULT_ROBOT) -> str:
    """The robot model a mode simulates: the authors' URDF in paper-compat (docs/method.md §14),
    else ``robot`` (``SimConfig.robot``)."""
    return "authors" if paper_compat else robot


def make_meta(m: mujoco.MjModel, mass_set: str = "paper", robot: str | RobotDescription = DEFAULT_ROBOT) -> ModelMeta:
    r = robots.get(robot)
    sid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n)
    bid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
    jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
    P = len(r.pads)
    pad_sites = np.array([sid(f"pad{i}") for i in range(P)], int)
    pad_bodies = m.site_bodyid[pad_sites]
    chain_ids = np.array([bid(n) for n in r.chain_bodies])
    chain_len = [r.chain_bodies.index(r.pad_body(pad)) + 1 for pad in r.pads]
    normals = []
    for i in range(P):
        q = m.site_quat[pad_sites[i]]
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        normals.append(mat.reshape(3, 3)[:, 2])
    joints = [jid(j) for j in r.joint_names]
    spring = jid("human_spring")
    free = jid("human_free")
    # the robot's contact geoms (contype 2: pads, or the links' collision capsules) and the joint
    # that moves each: the link a torque-based detection has to name (docs/method.md §15.3)
    link_body = {bid(n): k for k, n in enumerate(r.link_names)}
    geoms, geom_link = [], []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        while b not in link_body and b > 0:
            b = int(m.body_parentid[b])
        if m.geom_contype[g] & 2 and b in link_body:
            geoms.append(g)
            geom_link.append(link_body[b])
    # a pad without its own geom ``pad{i}`` is its link's collision capsule (the iiwa's, §15.5)
    pad_geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"pad{i}") for i in range(P)]
    pad_geoms = np.array([g if g >= 0 else next(c for c in geoms if m.geom_bodyid[c] == pad_bodies[i])
                          for i, g in enumerate(pad_geoms)], int)
    radii = m.geom_size[pad_geoms, 0] if P else np.zeros(0)
    pad_body_link = [link_body.get(int(b), -1) for b in pad_bodies]
    return ModelMeta(
        n_pads=P,
        pad_geom_ids=pad_geoms,
        pad_site_ids=pad_sites,
        pad_frame_site_ids=np.array([sid(f"pad{i}_frame") for i in range(P)], int),
        pad_body_ids=pad_bodies,
        pad_body_part=np.array([D.BODY_PARTS.index(p.body_part) for p in r.pads], int),
        pad_chain_len=np.array(chain_len, int),
        pad_normal_local=np.array(normals).reshape(P, 3),
        pad_axis_local=np.array([build.pad_in_link_frame(p)[4] for p in r.pads]).reshape(P, 3),
        pad_radius_m=build.PAD_RADIUS_M if P == 0 or np.all(radii == build.PAD_RADIUS_M) else radii.copy(),
        pad_half_length_m=np.array([p.half_length_m for p in r.pads]),
        human_radius_m=build.HUMAN_CONTACT_RADIUS_M,
        pad_touch_sensor_adr=np.array([_sensor_adr(m, f"pad{i}_touch") for i in range(P)], int),
        joint_qpos_adr=m.jnt_qposadr[joints].copy(),
        joint_dof_adr=m.jnt_dofadr[joints].copy(),
        tcp_site_id=sid("tcp"),
        chain_body_ids=chain_ids,
        chain_body_mass_kg=m.body_mass[chain_ids].copy(),
        chain_com_local_m=(np.asarray(r.policy_com_local_m, float) if r.policy_com_local_m is not None
                           else m.body_ipos[chain_ids].copy()),
        base_mass_kg=float(m.body_mass[bid(r.base_body)]),
        human_body_id=bid("human"),
        human_qpos_adr=int(m.jnt_qposadr[free]),
        human_dof_adr=int(m.jnt_dofadr[free]),
        spring_qpos_adr=int(m.jnt_qposadr[spring]),
        spring_dof_adr=int(m.jnt_dofadr[spring]),
        spring_joint_id=int(spring),
        spring_sensor_adr=_sensor_adr(m, "human_spring"),
        human_touch_sensor_adr=_sensor_adr(m, "human_touch"),
        human_pos_sensor_adr=_sensor_adr(m, "human_pos"),
        mass_set=mass_set,
        robot=r.key,
        link_geom_ids=np.array(geoms, int),
        link_geom_link=np.array(geom_link, int),
        description=r,
        link_pad=np.array([pad_body_link.index(k) if pad_body_link.count(k) == 1 else -1
                           for k in range(len(r.link_names))], int),
    )


@functools.lru_cache(maxsize=8)
def _compiled_xml(mass_set: str, robot: str) -> str:
    return ROBOTS[robot].mjcf(mass_set)


def _model_xml(mass_set: str | None, r: RobotDescription) -> tuple[str, str]:
    """The mass set and the exact MJCF text ``load_model`` compiles for description ``r``."""
    if mass_set is None:
        mass_set = r.mass_sets[0]
    if r.key == "authors" and mass_set in MASS_SETS_KG and mass_set not in r.mass_sets:
        raise InputError("mass_set", "paper-compat uses the authors' URDF masses: mass_set must be 'paper'")
    if mass_set not in r.mass_sets:
        raise InputError("mass_set", f"unknown {mass_set!r}; choose one of {sorted(r.mass_sets)}")
    if r.mjcf_path is not None and mass_set == r.mass_sets[0]:
        return mass_set, tasks.read_text(r.mjcf_path)  # once per version of the file
    return mass_set, (_compiled_xml(mass_set, r.key) if ROBOTS.get(r.key) is r else r.mjcf(mass_set))


def load_model(mass_set: str | None = None,
               robot: str | RobotDescription = DEFAULT_ROBOT) -> tuple[mujoco.MjModel, ModelMeta]:
    """Compile a robot's MJCF and collect its ids. ``robot`` is a description or a ``robots.ROBOTS``
    key: ``"nominal"`` (the UR10e, default), ``"authors"`` (their URDF verbatim, the paper-compat
    model) or ``"iiwa14"``; ``mass_set`` one of its ``mass_sets`` (None: the first; the UR10e's
    ``"paper"``, the authors' URDF masses, or ``"ur"``). The description is checked against itself
    and against the MJCF (docs/method.md §15.1)."""
    r = robots.get(robot)
    mass_set, xml = _model_xml(mass_set, r)
    # compiled once per process (a sweep's option check, its backend and its worker share one);
    # every caller gets its own copy to write into (solver caps, the body part's fields)
    key = (mass_set, xml, r)
    try:
        hash(key)
    except TypeError:  # a description that cannot be a cache key: compiled each time
        m, meta = _compile_model(mass_set, xml, r)
    else:
        m, meta = _cached_model(*key)
    return copy.copy(m), meta


def _compile_model(mass_set: str, xml: str, r: RobotDescription) -> tuple[mujoco.MjModel, ModelMeta]:
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        raise InputError("mjcf", f"MuJoCo cannot compile it: {str(e).splitlines()[0]}") from None
    robots.check_model(r, m)
    return m, make_meta(m, mass_set, r)


_cached_model = functools.lru_cache(maxsize=8)(_compile_model)  # keyed on the MJCF text itself


def series_stiffness(stiffness_n_m, pad_stiffness_n_m):
    """Stiffness (N/m) of the body part's tissue spring and the pad's compliance in series."""
    return 1.0 / (1.0 / stiffness_n_m + 1.0 / pad_stiffness_n_m)
