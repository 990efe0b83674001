"""A run's static configuration: ``SimConfig`` (rates, limits, the robot, the task, paper-compat) and
the ``Variant`` it selects. Below ``system`` (built from it) and ``rollout`` (whose stages read it).
"""
from __future__ import annotations

import dataclasses
import math
import numbers

from skinjax import defaults as D


@dataclasses.dataclass(frozen=True)
class Variant:
    """Where the authors' simulation and ours behave differently (docs/method.md §14), chosen once
    from ``SimConfig.paper_compat`` (as MJX's ``Impl``); the stages read these fields, not the flag.

    Attributes:
      name: "ours" or "paper_compat" (paper-compat mode).
      cross_track_gain_1_s: the task pulls the TCP back onto its phase's line (§2): ours 5 /s, theirs none.
      targets_from_previous: a phase's target is the previous target plus its offset (theirs), not
        where the TCP ended the previous phase (ours, §2).
      trigger_by_delay: the body part appears a fixed time after its phase began (theirs), not at a
        fraction of the phase (ours, §3).
      stop_hold_s: STOP holds at least this long after a detection (theirs 1 s, §6); 0: while it fires.
      avoid_from_detection: AVOID takes its direction from the detected pad's frame and its speed from
        the task at the detection, moves the pad's chain, and returns on the joint tolerance only
        (theirs, §6); ours: the hit pad's motion at impact.
      policy_quirks: the policies' estimation quirks (a)-(e) (§5.6); the System holds the rules it
        picks (``System.estimation``, a ``policies.Estimation``), the policies read those.
      contact_types: the contact types ``skinjax reproduce`` runs (§3): theirs the static obstacle
        alone (a quasi-static contact), ours the free body part (transient) first, then that.
      skin_model: the skin ``skinjax reproduce`` simulates: theirs their simulated skin ("distance",
        §14), ours the pads' force ("force").
    """

    name: str
    cross_track_gain_1_s: float
    targets_from_previous: bool
    trigger_by_delay: bool
    stop_hold_s: float
    avoid_from_detection: bool
    policy_quirks: bool
    contact_types: tuple[str, ...]
    skin_model: str


OURS = Variant("ours", cross_track_gain_1_s=5.0, targets_from_previous=False, trigger_by_delay=False,
               stop_hold_s=0.0, avoid_from_detection=False, policy_quirks=False,
               contact_types=("transient", "quasi_static"), skin_model="force")
PAPER = Variant("paper_compat", cross_track_gain_1_s=0.0, targets_from_previous=True, trigger_by_delay=True,
                stop_hold_s=D.PAPER_STOP_HOLD_S, avoid_from_detection=True, policy_quirks=True,
                contact_types=("quasi_static",), skin_model="distance")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings (changing one recompiles the MJX path)."""

    control_hz: float = D.CONTROL_RATE_HZ
    substeps: int = D.SUBSTEPS
    max_time_s: float = D.MAX_TIME_S
    policy_hz: float = D.POLICY_RATE_HZ
    skin_hz: float = D.SKIN_RATE_HZ
    paper_compat: bool = False
    mass_set: str = "paper"
    release_delay_s: float = D.RELEASE_DELAY_S
    contact_threshold_n: float = D.CONTACT_THRESHOLD_N
    return_timeout_s: float = D.RETURN_TIMEOUT_S
    max_joint_accel_rad_s2: float = D.MAX_JOINT_ACCEL_RAD_S2
    # the servo's position hold while STOPPED (docs/method.md §6, ``rollout.servo``), 1/s; None: the
    # variant's (ours D.SERVO_KP_1_S; paper-compat 0, the authors' velocity servo alone)
    servo_kp_1_s: float | None = None
    # validation only (docs/method.md §7.1): the servos are switched off from the tick the body part
    # appears, so a torque-free arm coasts into the contact; MuJoCo C backend only
    passive_arm: bool = False
    # the simulated robot (docs/method.md §15): a robots.ROBOTS key or a robot description file
    # (FILE.toml); paper-compat simulates the authors' UR10e instead. The task: a task file or a
    # built-in task's name (model/tasks/), "" = the robot's own. Not in repr: a run's model digest
    # names the robot and the task (``System.digest``), and the UR10e runs' grid hashes stay as they were.
    robot: str = dataclasses.field(default="nominal", repr=False)
    task: str = dataclasses.field(default="", repr=False)

    def __post_init__(self):
        from skinjax.errors import InputError

        def need(field, ok, reason):
            if not ok:
                raise InputError(field, f"{reason} (got {getattr(self, field)!r})")

        # a real number (numpy's too), never a bool; ints and numpy floats are stored as float below
        fin = lambda x: isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)
        need("control_hz", fin(self.control_hz) and 0 < self.control_hz <= 10_000, "must be in (0, 10000] Hz")
        need("substeps", isinstance(self.substeps, int) and not isinstance(self.substeps, bool)
             and 1 <= self.substeps <= 1000,
             "must be an integer in [1, 1000]")
        need("max_time_s", fin(self.max_time_s) and 0 < self.max_time_s <= D.MAX_TIME_LIMIT_S,
             f"must be in (0, {D.MAX_TIME_LIMIT_S:g}] s")
        need("policy_hz", fin(self.policy_hz) and self.policy_hz > 0, "must be > 0 Hz")
        need("skin_hz", fin(self.skin_hz) and self.skin_hz > 0, "must be > 0 Hz")
        need("release_delay_s", fin(self.release_delay_s) and self.release_delay_s >= 0, "must be >= 0 s")
        need("contact_threshold_n", fin(self.contact_threshold_n) and self.contact_threshold_n > 0, "must be > 0 N")
        need("return_timeout_s", fin(self.return_timeout_s) and self.return_timeout_s > 0, "must be > 0 s")
        need("passive_arm", isinstance(self.passive_arm, bool), "must be True or False")
        need("paper_compat", isinstance(self.paper_compat, bool), "must be True or False")
        need("mass_set", not self.paper_compat or self.mass_set == "paper",
             "paper-compat simulates the authors' URDF with its own masses: must be 'paper'")
        need("max_joint_accel_rad_s2", fin(self.max_joint_accel_rad_s2) and self.max_joint_accel_rad_s2 > 0,
             "must be > 0 rad/s^2")
        # None stays None (``hold_kp_1_s`` resolves it): dataclasses.replace(cfg, paper_compat=True) or
        # a new control_hz then gets that config's default, not the one resolved before
        kp = self.servo_kp_1_s
        need("servo_kp_1_s", kp is None or (fin(kp) and 0 <= kp <= 0.5 * self.control_hz),
             "must be in [0, control_hz / 2] 1/s (the hold, sampled at the control rate, is stable below that)")
        # a TOML integer (max_time_s = 30) or a numpy float is the float it stands for: the same repr,
        # the same run's hash (validated above: every float field holds a real number or None)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type.startswith("float") and v is not None and type(v) is not float:
                object.__setattr__(self, f.name, float(v))
        from skinjax.model import DEFAULT_ROBOT, robots, tasks

        need("robot", isinstance(self.robot, str), "must be a robot's name or a FILE.toml")
        need("robot", not self.paper_compat or self.robot == DEFAULT_ROBOT,
             f"paper-compat simulates the authors' UR10e: leave the robot at {DEFAULT_ROBOT!r}")
        need("task", isinstance(self.task, str), "must be a task's name or a FILE.toml")
        masses = robots.get(self.robot).mass_sets  # an unknown robot or a bad file: InputError("robot", ...)
        if self.task:
            tasks.get(self.task)
        if self.mass_set == "paper" and "paper" not in masses:  # the default: that robot's own first set
            object.__setattr__(self, "mass_set", masses[0])

    @property
    def variant(self) -> Variant:
        """The behaviour this config selects (``Variant``)."""
        return PAPER if self.paper_compat else OURS

    @property
    def robot_key(self) -> str:
        """The robot the rollouts simulate: the authors' URDF in paper-compat, else ``robot``."""
        from skinjax.model import robot_for

        return robot_for(self.paper_compat, self.robot)

    @property
    def hold_kp_1_s(self) -> float:
        """The stop's hold gain the rollouts use, 1/s: ``servo_kp_1_s``, or where that is None the
        variant's (ours ``D.SERVO_KP_1_S``, capped at control_hz / 2 where the hold stays stable;
        paper-compat 0)."""
        if self.servo_kp_1_s is not None:
            return self.servo_kp_1_s
        return 0.0 if self.paper_compat else min(D.SERVO_KP_1_S, 0.5 * self.control_hz)

    def resolved(self) -> SimConfig:
        """This config with its defaults resolved (the hold's gain): what a run's hash holds, so
        giving a default explicitly is the same run."""
        return dataclasses.replace(self, servo_kp_1_s=self.hold_kp_1_s)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_hz

    @property
    def n_ticks(self) -> int:
        return int(math.ceil(self.max_time_s * self.control_hz))

    def without_time_limit(self) -> SimConfig:
        """This config at the default time limit: what compiled code is keyed on. The limit reaches
        ``rollout.step`` traced instead (``rollout.time_limit``), so one compiled step serves every limit."""
        return dataclasses.replace(self, max_time_s=D.MAX_TIME_S)


# ----------------------------------------------------------------------------- parameters
