"""``System``: what a run simulates, built once from a ``SimConfig`` and read by every path.

The analogue of MJX's ``Model``: the robot's description and compiled model, its task, its sensing
and the contact vocabulary, static under jit and hashable (by the config that names them). The
rollout stages, both backends, the parameter vocabulary (``skinjax params``), sweeps, ``serve`` /
``run`` and the paper package take a ``System`` (or a ``SimConfig``, through ``of``); nothing
outside ``skinjax/model/`` holds a robot's constants. docs/architecture.md draws where it sits.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import pathlib

import mujoco
import numpy as np

from skinjax import defaults as D
from skinjax.config import SimConfig
from skinjax.errors import InputError
from skinjax.model import ModelMeta, load_model, robots, tasks
from skinjax.model.robots import RobotDescription

# how a scenario names a body part: the short names of the policies' three parts (docs/method.md §3)
PART_ALIASES = {"upper": "upper_arm", "upper_arm": "upper_arm", "lower": "lower_arm", "lower_arm": "lower_arm",
                "hand": "hand"}
PART_SHORT = {"upper_arm": "upper", "lower_arm": "lower", "hand": "hand"}


@dataclasses.dataclass(frozen=True, eq=False)
class System:
    """Attributes:
    cfg: the ``SimConfig`` it was built from (rates, limits, paper-compat mode, mass set, robot, task).
    robot: the simulated ``RobotDescription`` (the authors' UR10e in paper-compat mode, docs/method.md §14).
    task: the ``tasks.Task`` the rollouts do (``cfg.task``, else the robot's own).
    model: the compiled ``mujoco.MjModel`` (shared: copy it before writing into it).
    meta: its ``ModelMeta`` (ids and constants, numpy).
    digest: hash of the MJCF, the description and the task: resumable runs refuse chunks of another.
    """

    cfg: SimConfig
    robot: RobotDescription
    task: tasks.Task
    model: mujoco.MjModel
    meta: ModelMeta
    digest: str

    def __hash__(self) -> int:
        return hash((self.cfg, self.digest))

    def __eq__(self, other) -> bool:  # the digest too: an edited robot or task file is another System
        return isinstance(other, System) and (other.cfg, other.digest) == (self.cfg, self.digest)

    @property
    def paper_compat(self) -> bool:
        return self.cfg.paper_compat

    @property
    def variant(self):
        """The ``config.Variant`` (ours or the authors') the stages follow."""
        return self.cfg.variant

    @property
    def dt_s(self) -> float:
        return self.cfg.dt_s

    @functools.cached_property
    def estimation(self):
        """The policies' estimation rules (a ``policies.Estimation``), chosen once from the variant:
        the default mode's, or paper-compat mode's quirks (docs/method.md §5.6)."""
        from skinjax import policies  # jax: only where a path estimates, not to build a System

        return policies.estimation_for(self.variant.policy_quirks)

    @property
    def sensing(self) -> str:
        """How contacts are detected, from the robot description: "skin" (the pads) or
        "joint_torque" (no skin: the external joint torques, docs/method.md §15.3); the rollout's
        detection stage runs ``rollout.detection.SENSINGS[sensing]``."""
        return self.robot.sensing

    @property
    def n_joints(self) -> int:
        return self.meta.n_joints

    @property
    def n_pads(self) -> int:
        return self.meta.n_pads

    @functools.cached_property
    def task_arrays(self) -> dict[str, np.ndarray]:
        """``tasks.Task.arrays`` of the task (static under jit)."""
        return self.task.arrays()

    @property
    def body_parts(self) -> tuple[str, ...]:
        return self.robot.body_parts

    @functools.cached_property
    def scenarios(self) -> tuple[str, ...]:
        """Every ``PHASE:PART`` scenario of this task and robot (docs/method.md §3)."""
        parts = [PART_SHORT.get(p, p) for p in self.robot.body_parts]
        return tuple(f"{ph}:{pt}" for ph in self.task.scenario_phases for pt in parts)

    @property
    def default_scenario(self) -> str:
        """The scenario a row takes where none is given: the task's first contact segment on the
        robot's last body part, the one nearest the tool (the UR10e's: ``+y:hand``)."""
        return self.scenarios[len(self.robot.body_parts) - 1]

    @property
    def task_length_m(self) -> float:
        """The task's length from the start pose's TCP, every segment (the UR10e's: 2.05 m)."""
        return float(self.nominal_lengths_m().sum())

    def parse_scenario(self, text: str) -> tuple[int, int]:
        """'+y:hand' -> (task phase, index into the robot's body parts); 'none' -> (-1, -1)."""
        if str(text).strip().lower() == "none":
            return -1, -1
        try:
            ph, part = str(text).split(":")
        except ValueError:
            raise InputError("scenario", f"{text!r} is not PHASE:PART (e.g. +y:hand)") from None
        phases = self.task.scenario_phases
        if ph not in phases:
            raise InputError("scenario", f"unknown phase {ph!r}; choose one of {', '.join(phases)}")
        name = PART_ALIASES.get(part, part)
        if name not in self.robot.body_parts:
            short = ", ".join(PART_SHORT.get(p, p) for p in self.robot.body_parts)
            raise InputError("scenario", f"unknown body part {part!r}; choose {short}")
        return phases[ph], D.BODY_PARTS.index(name)  # as ``ModelMeta.pad_body_part``

    def pads_of_part(self, part: int) -> np.ndarray:
        """The model indices of the pads of body part ``part`` (index into ``defaults.BODY_PARTS``), in
        model order: what a row's ``spawn_pad`` counts."""
        return np.flatnonzero(np.asarray(self.meta.pad_body_part) == part)

    def nominal_lengths_m(self) -> np.ndarray:
        """(K,) each task segment's length from the start pose's TCP (absolute segments included)."""
        d = mujoco.MjData(self.model)
        d.qpos[self.meta.joint_qpos_adr] = self.robot.start_pose_rad
        mujoco.mj_kinematics(self.model, d)
        return self.task.nominal_lengths_m(d.site_xpos[self.meta.tcp_site_id])


def _digest(m_xml: str, robot: RobotDescription, task: tasks.Task) -> str:
    data = {f.name: getattr(robot, f.name) for f in dataclasses.fields(robot)
            if not callable(getattr(robot, f.name)) and not isinstance(getattr(robot, f.name), pathlib.Path)}
    data["task"] = task
    return hashlib.sha256((m_xml + repr(sorted(data.items()))).encode()).hexdigest()[:16]


def _stamp(path: str) -> tuple[int, ...]:
    """The versions of a robot or task file and of the files it names (() for a built-in name)."""
    p = pathlib.Path(path)
    if p.suffix != ".toml":
        return ()
    return robots.file_stamp(p)


def build(cfg: SimConfig = SimConfig()) -> System:
    """The ``System`` of a config: its robot and task resolved, the model compiled once and checked
    against the description (docs/method.md §15.1). Cached per config and per version of the files it
    names (a robot's TOML, its MJCF and its task file; a task file)."""
    return _build(cfg, _stamp(cfg.robot_key), _stamp(cfg.task))


@functools.lru_cache(maxsize=64)
def _build(cfg: SimConfig, robot_stamp: tuple, task_stamp: tuple) -> System:
    from skinjax.model import _model_xml

    robot = robots.get(cfg.robot_key)
    task = tasks.get(cfg.task) if cfg.task else robot.task
    m, meta = load_model(cfg.mass_set, robot)  # compiled once per process (model.load_model)
    _, xml = _model_xml(cfg.mass_set, robot)
    system = System(cfg=cfg, robot=robot, task=task, model=m, meta=meta, digest=_digest(xml, robot, task))
    from skinjax.model.tasks import PHASE_END_M

    short = np.flatnonzero(system.nominal_lengths_m() < 2 * PHASE_END_M)  # it would end on its first tick
    if short.size:
        raise InputError(f"task.segment[{short[0]}]", f"shorter than {2e3 * PHASE_END_M:g} mm from where the "
                         "previous segment ends (a phase ends 7.5 mm before its target)")
    return system


def of(x: SimConfig | System | None = None) -> System:
    """A ``System`` from a ``System``, a ``SimConfig`` or None (the default: the UR10e's task)."""
    if isinstance(x, System):
        return x
    return build(SimConfig() if x is None else x)
