"""Robot descriptions: everything robot-specific, as data (docs/method.md §15).

A robot is a ``RobotDescription`` plus its MJCF. ``ROBOTS`` holds the built-in ones: the UR10e
from published data (``"nominal"``, the default), the UR10e of the authors' URDF (``"authors"``,
paper-compat, docs/method.md §14) and the KUKA LBR iiwa 14 R820 (``"iiwa14"``). ``validate``
checks one against itself and ``check_model`` against its compiled MJCF; both run in
``model.load_model``. A wrong field raises ``InputError(field, reason)`` (one line on the CLI).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from collections.abc import Callable, Mapping

import mujoco
import numpy as np

from skinjax import defaults as D
from skinjax.errors import InputError
from skinjax.model import build, iiwa14, tasks
from skinjax.model.build import PadSpec

SENSING = ("skin", "joint_torque")  # how contacts are detected: pads, or external joint torques (§15.3)


@dataclasses.dataclass(frozen=True)
class RobotDescription:
    """One robot. n = number of joints; one hinge joint moves each of ``link_names``.

    Attributes:
      key: registry name, ``ModelMeta.robot``.
      title: what the robot is, for people.
      mjcf: mass set -> MJCF text (robot, its sensors, and the human body part of docs/method.md §1).
      mjcf_path: the committed MJCF of the first mass set (read instead of generated), or None.
      mass_sets: names ``mjcf`` accepts; the first is the default.
      joint_names: (n,) MJCF joint names, base to tip.
      link_names: (n,) MJCF bodies moved by those joints, in the same order.
      chain_bodies: the moving bodies the policies sum over: ``link_names`` then bodies rigidly on the
        last link (the UR10e's RG6).
      base_body: the fixed body the chain starts from.
      joint_range_rad: (n,) symmetric joint range +- this, rad.
      velocity_limit_rad_s: (n,) joint speed limits, rad/s (servo command range).
      effort_limit_nm: (n,) joint torque limits, N m (servo force range).
      servo_kv: (n,) velocity-servo gains, N m s/rad.
      start_pose_rad: (n,) joint configuration at the start of the task, rad.
      task: the robot's task (``tasks.Task``: waypoints, speeds, dwell; §2); a run may take another.
      tcp_offset_m: TCP (site ``tcp``) along the tool axis from the flange, m.
      sensing: one of ``SENSING``.
      tcp_orientation: the task's controller holds the TCP's orientation (a 6-D twist); False for an
        arm of fewer than 6 joints, which tracks the TCP's position only.
      pads: the skin's pads (``build.PadSpec``); empty without a skin. Site and geom ``pad{i}``.
      frame_bodies: pad parent frames that are not MJCF bodies -> the chain body they are rigid on.
      body_parts: names of the robot's body parts; every pad's ``body_part`` is one of them.
      policy_com_local_m: (len(chain_bodies), 3) where the paper-compat policies put each chain body's
        centre of mass (body frame, m); None: the true COM.
      sources: where the numbers come from.
    """

    key: str
    title: str
    mjcf: Callable[[str], str]
    mjcf_path: pathlib.Path | None
    mass_sets: tuple[str, ...]
    joint_names: tuple[str, ...]
    link_names: tuple[str, ...]
    chain_bodies: tuple[str, ...]
    base_body: str
    joint_range_rad: tuple[float, ...]
    velocity_limit_rad_s: tuple[float, ...]
    effort_limit_nm: tuple[float, ...]
    servo_kv: tuple[float, ...]
    start_pose_rad: tuple[float, ...]
    task: tasks.Task
    tcp_offset_m: float
    sensing: str
    tcp_orientation: bool = True
    pads: tuple[PadSpec, ...] = ()
    frame_bodies: tuple[tuple[str, str], ...] = ()  # (frame, body) pairs
    body_parts: tuple[str, ...] = ()
    policy_com_local_m: tuple[tuple[float, float, float], ...] | None = None
    sources: str = ""

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def pad_body(self, pad: PadSpec) -> str:
        """The chain body a pad is rigid on."""
        return dict(self.frame_bodies).get(pad.parent, pad.parent)


REQUIRED = tuple(f.name for f in dataclasses.fields(RobotDescription)
                 if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)


def _fail(field: str, reason: str):
    raise InputError(field, reason)


def validate(r: RobotDescription) -> RobotDescription:
    """Check a description against itself; returns it. The first wrong field raises ``InputError``."""
    def need(field, ok, reason):
        if not ok:
            _fail(field, reason)

    def names(field, v, allow_empty=False):
        need(field, isinstance(v, tuple) and (allow_empty or len(v) > 0)
             and all(isinstance(x, str) and x for x in v), "must be a list of non-empty names")
        need(field, len(set(v)) == len(v), "has a repeated name")

    def per_joint(field, positive=True):
        v = getattr(r, field)
        need(field, isinstance(v, tuple) and len(v) == n, f"needs one value per joint ({n}), got "
             f"{len(v) if isinstance(v, tuple) else type(v).__name__}")
        need(field, all(isinstance(x, (int, float)) and math.isfinite(x) for x in v), "must be finite numbers")
        if positive:
            bad = [j for j, x in zip(r.joint_names, v) if x <= 0]
            need(field, not bad, f"must be > 0 (joint {bad[0] if bad else ''!r})")

    need("key", isinstance(r.key, str) and r.key.isidentifier(), f"must be an identifier (got {r.key!r})")
    need("mjcf", callable(r.mjcf), "must be a mass set -> MJCF text function")
    names("mass_sets", r.mass_sets)
    names("joint_names", r.joint_names)
    n = len(r.joint_names)
    names("link_names", r.link_names)
    need("link_names", len(r.link_names) == n, f"needs one link per joint ({n}), got {len(r.link_names)}")
    names("chain_bodies", r.chain_bodies)
    need("chain_bodies", r.chain_bodies[:n] == r.link_names, "must start with link_names, in order")
    need("base_body", isinstance(r.base_body, str) and r.base_body and r.base_body not in r.chain_bodies,
         "must name a fixed body outside the chain")
    for field in ("joint_range_rad", "velocity_limit_rad_s", "effort_limit_nm", "servo_kv"):
        per_joint(field)
    per_joint("start_pose_rad", positive=False)
    out = [j for j, q, lim in zip(r.joint_names, r.start_pose_rad, r.joint_range_rad) if abs(q) > lim]
    need("start_pose_rad", not out, f"outside the joint range at {out[0] if out else ''!r}")
    need("task", isinstance(r.task, tasks.Task) and len(r.task.segments) > 0, "must be a task (tasks.Task)")
    need("tcp_orientation", isinstance(r.tcp_orientation, bool), "must be true or false")
    need("tcp_orientation", not r.tcp_orientation or n >= 6,
         f"holding the TCP's orientation needs >= 6 joints (has {n}): set tcp_orientation = false")
    need("tcp_offset_m", isinstance(r.tcp_offset_m, (int, float)) and math.isfinite(r.tcp_offset_m)
         and r.tcp_offset_m >= 0, f"must be a finite distance >= 0 m (got {r.tcp_offset_m!r})")
    need("sensing", r.sensing in SENSING, f"unknown {r.sensing!r}; choose one of {', '.join(SENSING)}")
    names("body_parts", r.body_parts, allow_empty=True)
    odd = [p for p in r.body_parts if p not in D.BODY_PARTS]
    need("body_parts", not odd, f"{odd[0] if odd else ''!r} is not a part the policies know; choose from "
         f"{', '.join(D.BODY_PARTS)} (their levels are the *_level columns, docs/method.md §5.2)")
    need("pads", isinstance(r.pads, tuple) and all(isinstance(p, PadSpec) for p in r.pads), "must be pads")
    need("pads", r.sensing != "skin" or len(r.pads) > 0, "sensing 'skin' needs at least one pad")
    # joint torques name a link: its pad (the link's contact capsule) must be the only one on it
    per_link = [r.pad_body(p) for p in r.pads]
    need("pads", r.sensing != "joint_torque" or len(set(per_link)) == len(per_link),
         "sensing 'joint_torque' takes at most one pad per link")
    for f, body in r.frame_bodies:
        need("frame_bodies", body in r.chain_bodies, f"{f!r} is on {body!r}, not a chain body")
    vec3 = lambda v: (isinstance(v, tuple) and len(v) == 3
                      and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v))
    for i, p in enumerate(r.pads):
        for f in ("frame_xyz", "frame_rpy", "center", "axis"):
            need(f"pads[{i}].{f}", vec3(getattr(p, f)), "must be 3 finite numbers")
        need(f"pads[{i}].half_length_m", isinstance(p.half_length_m, (int, float)), "must be a number")
        need(f"pads[{i}].parent", r.pad_body(p) in r.chain_bodies, f"unknown link {p.parent!r}")
        need(f"pads[{i}].body_part", p.body_part in r.body_parts,
             f"unknown body part {p.body_part!r}; choose one of {', '.join(r.body_parts)}")
        need(f"pads[{i}].half_length_m", math.isfinite(p.half_length_m) and p.half_length_m > 0, "must be > 0 m")
        need(f"pads[{i}].axis", abs(float(np.linalg.norm(p.axis)) - 1.0) < 1e-9, "must be a unit vector")
    if r.policy_com_local_m is not None:
        try:
            c = np.asarray(r.policy_com_local_m, float)
        except (TypeError, ValueError):  # ragged rows or text
            c = np.zeros(0)
        need("policy_com_local_m", c.shape == (len(r.chain_bodies), 3) and np.isfinite(c).all(),
             f"needs a finite (x, y, z) per chain body ({len(r.chain_bodies)})")
    return r


def check_model(r: RobotDescription, m: mujoco.MjModel) -> None:
    """Check the compiled MJCF against the description: the names exist, and the joints and servos
    have the description's ranges and gains."""
    def find(field, kind, name):
        i = mujoco.mj_name2id(m, kind, name)
        if i < 0:
            _fail(field, f"{name!r} is not in the MJCF")
        return i

    for b in (*r.chain_bodies, r.base_body):
        find("chain_bodies" if b != r.base_body else "base_body", mujoco.mjtObj.mjOBJ_BODY, b)
    for k, (j, link) in enumerate(zip(r.joint_names, r.link_names)):
        jid = find("joint_names", mujoco.mjtObj.mjOBJ_JOINT, j)
        if m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE or m.body(m.jnt_bodyid[jid]).name != link:
            _fail("joint_names", f"{j!r} is not the hinge of {link!r}")
        for field, value in (("joint_range_rad", m.jnt_range[jid, 1]),):
            if not np.isclose(value, getattr(r, field)[k], rtol=1e-5):
                _fail(field, f"{j!r}: the MJCF has {value:g}, the description {getattr(r, field)[k]:g}")
        act = [a for a in range(m.nu) if m.actuator_trnid[a, 0] == jid]
        if len(act) != 1:
            _fail("joint_names", f"{j!r} needs exactly one servo in the MJCF, has {len(act)}")
        a = act[0]
        if a != k:  # the backends write the command to ctrl by joint index
            _fail("joint_names", f"{j!r} is joint {k} but its servo is actuator {a} in the MJCF")
        for field, value in (("velocity_limit_rad_s", m.actuator_ctrlrange[a, 1]),
                             ("effort_limit_nm", m.actuator_forcerange[a, 1]),
                             ("servo_kv", m.actuator_gainprm[a, 0])):
            if not np.isclose(value, getattr(r, field)[k], rtol=1e-6):
                _fail(field, f"{j!r}: the MJCF has {value:g}, the description {getattr(r, field)[k]:g}")
    for name in ("tcp", *(f"pad{i}" for i in range(len(r.pads))), *(f"pad{i}_frame" for i in range(len(r.pads)))):
        find("pads" if name != "tcp" else "tcp_offset_m", mujoco.mjtObj.mjOBJ_SITE, name)
    for i in range(len(r.pads)):
        find("pads", mujoco.mjtObj.mjOBJ_SENSOR, f"pad{i}_touch")
    # the body part (build.human_xml): its joints and sensors, looked up by name in make_meta
    for j in ("human_free", "human_spring"):
        find("mjcf", mujoco.mjtObj.mjOBJ_JOINT, j)
    for sname in ("human_spring", "human_touch", "human_pos"):
        find("mjcf", mujoco.mjtObj.mjOBJ_SENSOR, sname)


def from_mapping(d: Mapping) -> RobotDescription:
    """A description from plain data (a parsed TOML table): lists become tuples, pads tables become
    ``PadSpec``, ``mjcf`` is a path to an MJCF file (relative paths from ``base_dir``, if given).
    Missing and unknown fields raise ``InputError`` naming them; then ``validate``."""
    fields = {f.name for f in dataclasses.fields(RobotDescription)}
    for k in d:
        if k not in fields and k != "base_dir":
            _fail(str(k), "unknown field of a robot description")
    for k in REQUIRED:
        if k not in d and k != "mjcf_path":
            _fail(k, "missing from the robot description")
    tup = lambda v: tuple(tup(x) for x in v) if isinstance(v, (list, tuple)) else v
    kw = {k: tup(v) for k, v in d.items() if k != "base_dir"}
    path = pathlib.Path(str(d["mjcf"]))
    if not path.is_absolute() and "base_dir" in d:
        path = pathlib.Path(d["base_dir"]) / path
    if not path.is_file():
        _fail("mjcf", f"no MJCF file at {str(path)!r}")
    try:  # read now, so a binary or unreadable file is refused here rather than when it compiles
        tasks.read_text(path)  # once per version of the file: the compile reads the same text
    except (OSError, UnicodeDecodeError) as e:
        _fail("mjcf", f"cannot read {str(path)!r} as MJCF text ({getattr(e, 'strerror', None) or type(e).__name__})")
    kw["mjcf"] = lambda mass_set, path=path: tasks.read_text(path)
    kw["mjcf_path"] = path
    pads = []
    if not isinstance(d.get("pads", ()), (list, tuple)):
        _fail("pads", "must be a list of pad tables ([[pads]])")
    for i, p in enumerate(d.get("pads", ())):
        if not isinstance(p, dict):
            _fail(f"pads[{i}]", "must be a table of pad fields")
        if not isinstance(p.get("parent", ""), str):
            _fail(f"pads[{i}].parent", "must be a body name (a string)")
        try:
            pads.append(PadSpec(**{k: tup(v) for k, v in p.items()}))
        except TypeError as e:
            _fail(f"pads[{i}]", str(e).replace("PadSpec.__init__() ", ""))
    kw["pads"] = tuple(pads)
    frames = d.get("frame_bodies", {})
    if not (isinstance(frames, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in frames.items())):
        _fail("frame_bodies", "must be a table of frame name = body name")
    kw["frame_bodies"] = tuple(sorted(frames.items()))
    task = d["task"]
    if isinstance(task, str):  # a task file, relative to the description, or a built-in task's name
        tp = pathlib.Path(task)
        if tp.suffix == ".toml" and not tp.is_absolute() and "base_dir" in d:
            tp = pathlib.Path(d["base_dir"]) / tp
        kw["task"] = tasks.get(tp if tp.suffix == ".toml" else task)
    else:
        kw["task"] = tasks.from_mapping(task)
    return validate(RobotDescription(**kw))


def load_file(path: str | pathlib.Path) -> RobotDescription:
    """A description from a TOML file (``from_mapping``; its ``mjcf`` relative to the file), read once
    per version of the file (``tasks.load_toml``)."""
    path = pathlib.Path(path)
    data = tasks.load_toml(path, "robot")
    return from_mapping({**data, "base_dir": str(path.parent)})


_UR10E_COMMON = dict(
    title="Universal Robots UR10e with AIRSKIN pads and an OnRobot RG6",
    joint_names=build.JOINT_NAMES,
    link_names=build.LINK_NAMES,
    chain_bodies=build.LINK_NAMES + ("rg6",),
    base_body="base_link_inertia",
    joint_range_rad=(2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi),
    effort_limit_nm=build.EFFORT_LIMIT_NM,
    servo_kv=build.SERVO_KV,
    start_pose_rad=tuple(build.START_POSE_RAD.tolist()),
    task=tasks.get("pick_place_ur10e"),
    tcp_offset_m=build.TCP_OFFSET_M,
    sensing="skin",
    pads=build.PADS,
    frame_bodies=(("rg6_base", "rg6"),),  # pad 10's frame is the RG6 base (= tool0)
    body_parts=build.BODY_PARTS,
)

UR10E = RobotDescription(
    key="nominal",
    mjcf=lambda mass_set: build.build_mjcf(mass_set, "nominal"),
    mjcf_path=build.MJCF_PATH,
    mass_sets=tuple(build.MASS_SETS_KG),
    velocity_limit_rad_s=build.VELOCITY_LIMIT_RAD_S,
    sources="Universal Robots ur_description (DH, frames); the authors' URDF masses; docs/method.md §1",
    **_UR10E_COMMON,
)
UR10E_AUTHORS = RobotDescription(
    key="authors",
    mjcf=lambda mass_set: build.build_mjcf(mass_set, "authors"),
    mjcf_path=None,
    mass_sets=("paper",),
    velocity_limit_rad_s=build.AUTHORS_VELOCITY_LIMIT_RAD_S,
    policy_com_local_m=tuple(tuple(build.kdl_com_local_m(n).tolist()) for n in _UR10E_COMMON["chain_bodies"]),
    sources="ctu-vras/adaptive-skin ur10e.urdf (their calibrated UR10e); docs/method.md §14",
    **_UR10E_COMMON,
)
IIWA14 = RobotDescription(
    key="iiwa14",
    title="KUKA LBR iiwa 14 R820, no skin (external joint torques)",
    mjcf=iiwa14.build_mjcf,
    mjcf_path=iiwa14.MJCF_PATH,
    mass_sets=iiwa14.MASS_SETS,
    joint_names=iiwa14.JOINT_NAMES,
    link_names=iiwa14.LINK_NAMES,
    chain_bodies=iiwa14.LINK_NAMES,
    base_body=iiwa14.BASE_BODY,
    joint_range_rad=iiwa14.JOINT_RANGE_RAD,
    velocity_limit_rad_s=iiwa14.VELOCITY_LIMIT_RAD_S,
    effort_limit_nm=iiwa14.EFFORT_LIMIT_NM,
    servo_kv=iiwa14.SERVO_KV,
    start_pose_rad=iiwa14.START_POSE_RAD,
    task=tasks.get("pick_place_iiwa14"),
    tcp_offset_m=0.0,  # the TCP is the flange: no tool
    sensing="joint_torque",
    pads=iiwa14.PADS,
    body_parts=iiwa14.BODY_PARTS,
    sources="KUKA LBR iiwa 14 R820 specification; Drake iiwa14_primitive_collision.urdf; docs/method.md §15",
)
ROBOTS: dict[str, RobotDescription] = {r.key: validate(r) for r in (UR10E, UR10E_AUTHORS, IIWA14)}


def is_file(robot) -> bool:
    """Whether ``robot`` names a description file (a TOML path) rather than a registry key."""
    return isinstance(robot, (str, pathlib.Path)) and pathlib.Path(robot).suffix == ".toml"


def file_stamp(path: str | pathlib.Path) -> tuple[int, ...]:
    """Modification times of a description file and of the files it names (its MJCF, its task file):
    a change to any of them is another description. -1 for one that cannot be read (loading it
    then raises the one-line error)."""
    path = pathlib.Path(path)
    mtime = lambda p: p.stat().st_mtime_ns if p.is_file() else -1
    stamps = [mtime(path)]
    try:
        data = tasks.load_toml(path, "robot")  # read once per version of the file, as ``load_file`` reads it
    except InputError:
        return tuple(stamps)
    for key in ("mjcf", "task"):
        v = data.get(key)
        if isinstance(v, str) and (key == "mjcf" or v.endswith(".toml")):
            p = pathlib.Path(v)
            stamps.append(mtime(p if p.is_absolute() else path.parent / p))
    return tuple(stamps)


@functools.lru_cache(maxsize=32)
def _load_file_cached(path: str, stamp: tuple[int, ...]) -> RobotDescription:
    return load_file(path)


def get(robot: str | pathlib.Path | RobotDescription) -> RobotDescription:
    """The description of a registry key, of a TOML file (``load_file``; read again when the file
    changes), or a description itself, validated. A user's robot is one such file."""
    if isinstance(robot, RobotDescription):
        return validate(robot)
    if is_file(robot):
        path = pathlib.Path(robot).resolve()
        try:
            path.stat()
        except OSError as e:
            _fail("robot", f"cannot read {str(robot)!r}: {e.strerror}")
        return _load_file_cached(str(path), file_stamp(path))
    if robot not in ROBOTS:
        _fail("robot", f"unknown robot {robot!r}; choose one of {', '.join(ROBOTS)} or a FILE.toml")
    return ROBOTS[robot]
