"""Types of one rollout: static config, per-rollout parameters, sensors and the state of each stage.

Shapes are for one rollout; backends ``vmap`` over a leading batch axis. P is the number of pads.
"""
from __future__ import annotations

import enum

import jax

from skinjax._pytree import pytree_dataclass
from skinjax.config import OURS, PAPER, SimConfig, Variant  # noqa: F401 (re-exported; config is their home)
from skinjax.contacts import CONTACT_TYPES, ContactType  # noqa: F401 (re-exported; the registry is their home)
from skinjax.policies import PolicyParams


class Mode(enum.IntEnum):
    """What the robot is doing (docs/method.md §6)."""

    TASK = 0
    STOPPED = 1
    AVOID_AWAY = 2
    AVOID_RETURN = 3


class Reaction(enum.IntEnum):
    STOP = 0
    AVOID = 1
    DECIDE = 2  # the successor paper's stop-or-continue decision (docs/method.md §15.4)


REACTIONS = tuple(r.name.lower() for r in Reaction)
PAPER_REACTIONS = ("stop", "avoid")  # the paper's experiment (docs/method.md §9)


class SkinModel(enum.IntEnum):
    """How pad pressure is made and read (docs/method.md §4)."""

    FORCE = 0  # ours: contact force -> pressure, fixed thresholds per level
    DISTANCE = 1  # the authors' simulation: distance -> pressure, z-score detector


SKIN_MODELS = tuple(m.name.lower() for m in SkinModel)


class HumanCmd(enum.IntEnum):
    """What the physics backend does with the body part before the next tick."""

    NONE = 0
    SPAWN = 1  # place it at ``HumanState.pose``, at rest
    PARK = 2  # move it out of reach


@pytree_dataclass
class TaskParams:
    """Attributes:
    v_max_m_s: () TCP speed of the task, m/s.
    """

    v_max_m_s: jax.Array


@pytree_dataclass
class HumanParams:
    """The body part and its contact (docs/method.md §1, §3).

    Attributes:
      phase: () int task phase of the disturbance (0 +y, 1 -z, 3 -x), -1 none.
      body_part: () int index into ``defaults.BODY_PARTS`` of the robot part that is hit, -1 none.
      mass_kg: () mass of the body part, kg.
      stiffness_n_m: () tissue spring, N/m.
      pad_stiffness_n_m: () the pad's compliance in series with the tissue, N/m.
      trigger_progress: () fraction of the phase's length at which the body part appears.
      trigger_delay_s: () paper-compat instead: time after the phase began at which it appears, s.
      lifetime_s: () longest time the body part stays, s (inf: until its contact ends).
      force_limit_n: () the limit the measured peak force is judged against, N.
      contact_type: () int ``ContactType``; QUASI_STATIC fixes the body part in space.
      spawn_pad: () int pad (model index) the body part appears in front of; -1: the paper's rule.
      approach_rad: () angle between the line from that pad to the body part and the pad's motion, rad
        (0: head-on), tilted about the pad's axis towards its outward normal.
    """

    phase: jax.Array
    body_part: jax.Array
    mass_kg: jax.Array
    stiffness_n_m: jax.Array
    pad_stiffness_n_m: jax.Array
    trigger_progress: jax.Array
    trigger_delay_s: jax.Array
    lifetime_s: jax.Array
    force_limit_n: jax.Array
    contact_type: jax.Array
    spawn_pad: jax.Array
    approach_rad: jax.Array


@pytree_dataclass
class SkinParams:
    """Attributes:
    level_fractions: (3,) pad thresholds of levels 0, 1, 2 as fractions of the pressure range.
    pressure_range_n: () contact force that saturates a pad, N.
    pressure_tau_s: () pneumatic lag, s.
    noise_std: () readout noise, fraction of the range.
    seed: () uint32 seed of the readout noise.
    model: () int ``SkinModel`` (the fractions, range, lag and noise above are the FORCE model's).
    """

    level_fractions: jax.Array
    pressure_range_n: jax.Array
    pressure_tau_s: jax.Array
    noise_std: jax.Array
    seed: jax.Array
    model: jax.Array


@pytree_dataclass
class ReactionParams:
    """Attributes:
    kind: () int ``Reaction``.
    """

    kind: jax.Array


@pytree_dataclass
class RolloutParams:
    """Per-rollout parameters, grouped by stage; built by ``skinjax.params.to_params``.

    Attributes:
      policy_id: () int index into ``policies.POLICIES``.
      policy: the threshold policy's parameters (its ``estimation`` comes from the ``System``).
      task, human, skin, reaction: the other stages' parameters.
    """

    policy_id: jax.Array
    policy: PolicyParams
    task: TaskParams
    human: HumanParams
    skin: SkinParams
    reaction: ReactionParams


# ----------------------------------------------------------------------------- physics -> control
@pytree_dataclass
class TickSensors:
    """Physics reduced over one tick's substeps (``backends.reduce_sensors``).

    Attributes:
      pad_force_max_n: (P,) peak normal contact force on each pad, N.
      contact_force_max_n: () peak total contact force on the body part, N.
      contact_impulse_ns: () integral of that force over the tick, N s.
      spring_deflection_max_m: () peak compression of the tissue + pad spring, m.
      contact_onset_s: () time into the tick of the first substep in contact (the tick's length if none), s.
      human_pos_m: (3,) the body part's origin (its undeformed contact sphere's centre) at the tick's end, m.
      tau_ext_nm: (n,) external joint torques of the tick's last substep (``joint_torque.external_torque_nm``),
        N m; None on a robot with a skin (sensing is static per compiled function).
    """

    pad_force_max_n: jax.Array
    contact_force_max_n: jax.Array
    contact_impulse_ns: jax.Array
    spring_deflection_max_m: jax.Array
    contact_onset_s: jax.Array
    human_pos_m: jax.Array
    tau_ext_nm: jax.Array | None = None


# ----------------------------------------------------------------------------- stage states
@pytree_dataclass
class TaskState:
    """Attributes:
    phase: () int current task phase (the number of segments = done).
    target_m: (3,) where the current phase ends, world frame, m.
    direction: (3,) unit direction of the current phase's line.
    length_m: () its length from where it began, m.
    anchor_m: () remaining distance when the task last (re)started or gained 1 cm, m.
    stall_s: () time doing the task since then, s.
    phase_time_s: () time since the current phase began (reactions included), s.
    held_s: () time held at the current waypoint (its dwell), s.
    """

    phase: jax.Array
    target_m: jax.Array
    direction: jax.Array
    length_m: jax.Array
    anchor_m: jax.Array
    stall_s: jax.Array
    phase_time_s: jax.Array
    held_s: jax.Array


@pytree_dataclass
class ContactState:
    """Attributes:
    had_contact: () bool, the body part has touched the robot.
    ended: () bool, that first contact is over.
    end_t_s: () when it ended, s (NaN before).
    first_t_s: () first substep in contact, s (NaN before).
    pad: () int pad with the largest force at first contact, -1 before.
    """

    had_contact: jax.Array
    ended: jax.Array
    end_t_s: jax.Array
    first_t_s: jax.Array
    pad: jax.Array


@pytree_dataclass
class ThresholdState:
    """The policy's latest output, held between its updates.

    Attributes:
      levels: (P,) int threshold level per pad (0 most sensitive).
      force_n: (P,) transient force estimate, N (NaN where the policy makes none).
      mass_kg: (P,) robot mass used in the estimate, kg.
    """

    levels: jax.Array
    force_n: jax.Array
    mass_kg: jax.Array


@pytree_dataclass
class ZScoreState:
    """The authors' z-score detector (skin model DISTANCE, docs/method.md §4.6); L = its lag.

    Attributes:
      window: (L, P) samples the mean is taken over (a signalling sample replaced, influence 0).
      std_window: (L, P) samples the std is taken over, one window behind.
      avg, std: (P,) their mean and (frozen while signalling) std.
      old: (P,) the value last overwritten in ``window``.
      count: () int samples processed.
      signals: (P,) bool pads over their threshold at the last sample.
      touched: () bool a touch is reported and not yet released.
      release_t_s: () when the last touch was released, s (NaN: no lockout).
      pad: () int the pad of the last reported touch, -1 before.
    """

    window: jax.Array
    std_window: jax.Array
    avg: jax.Array
    std: jax.Array
    old: jax.Array
    count: jax.Array
    signals: jax.Array
    touched: jax.Array
    release_t_s: jax.Array
    pad: jax.Array


@pytree_dataclass
class DetectionState:
    """Attributes:
    pressure: (P,) lagged pad pressure, fraction of range.
    sample: (P,) latest 30 Hz noisy readout, fraction of range.
    firing: () bool, some pad is over its threshold.
    n_detections: () int rising edges of ``firing``.
    detected: () bool, at least one detection.
    first_t_s: () time of the first detection, s (NaN before).
    zscore: the DISTANCE model's detector (runs in every rollout; read only with that model).
    """

    pressure: jax.Array
    sample: jax.Array
    firing: jax.Array
    n_detections: jax.Array
    detected: jax.Array
    first_t_s: jax.Array
    zscore: ZScoreState
    torque: object = None


@pytree_dataclass
class ReactionState:
    """Attributes:
    mode: () int ``Mode``.
    u_avoid: (3,) unit direction of the hit pad's motion at impact (paper-compat: of the detected
      pad's frame at the detection).
    speed_m_s: () the hit pad's speed at impact, m/s (NaN before; paper-compat: the task's speed
      at the detection).
    stop_decided: () bool, DECIDE: the latest detection was judged a stop (docs/method.md §15.4).
    q_impact: (6,) joint configuration at impact (or at a detection without contact), rad.
    p_impact: (3,) the contact pad's point at impact (or at a detection without contact), m.
    away_time_s: () time spent moving away in the current AVOID, s.
    return_time_s: () time spent returning in the current AVOID, s.
    stop_time_s: () time since the latest detection began, s (paper-compat STOP holds ``PAPER_STOP_HOLD_S``).
    pad: () int the pad whose chain the paper-compat AVOID moves (the detected one).
    """

    mode: jax.Array
    u_avoid: jax.Array
    speed_m_s: jax.Array
    stop_decided: jax.Array
    q_impact: jax.Array
    p_impact: jax.Array
    away_time_s: jax.Array
    return_time_s: jax.Array
    stop_time_s: jax.Array
    pad: jax.Array


@pytree_dataclass
class ServoState:
    """The joint servo's outer loop (``rollout.servo``). Attributes:
    q_ref: (n,) the joints' reference, the integral of the feed-forward command, rad.
    qd_ff: (n,) the rate-limited feed-forward command of the last tick, rad/s.
    """

    q_ref: jax.Array
    qd_ff: jax.Array


@pytree_dataclass
class HumanState:
    """Attributes:
    spawned: () bool, the body part has appeared.
    removed: () bool, it has withdrawn.
    spawn_t_s: () when it appeared, s (NaN before).
    target_pad: () int pad it appeared in front of, -1 before.
    cmd: () int ``HumanCmd`` for the backend before the next tick.
    pose: (7,) free-joint qpos (position m, quaternion) for a spawn.
    """

    spawned: jax.Array
    removed: jax.Array
    spawn_t_s: jax.Array
    target_pad: jax.Array
    cmd: jax.Array
    pose: jax.Array


@pytree_dataclass
class MetricsState:
    """Accumulators read by ``metrics`` only; the control path never reads them.

    Attributes:
      level_at_impact: () int level of the contact pad at first contact, -1 before.
      force_est_at_impact_n, mass_est_at_impact_kg: () the policy's estimate for that pad, N, kg.
      speed_at_impact_m_s: () that pad's speed, m/s.
      iso_lv_force_at_impact_n, iso_em_force_at_impact_n: () ISO estimates with half the moving
        mass and with the Khatib mass, whatever the policy, N.
      em_at_impact_kg: () the Khatib mass, kg.
      peak_contact_force_n: () peak contact-sensor force on the body part, N.
      impulse_ns: () contact impulse, N s.
      peak_spring_force_n: () peak force in the tissue + pad spring, N.
      avoid_distance_m: () distance the hit pad travelled away in AVOID, m.
      speed_before_contact_m_s, em_before_contact_kg: () the hit pad's speed and the Khatib mass
        along its velocity at the end of the last tick before the first contact, m/s, kg.
      last_speed_m_s, last_em_kg: (P,) the same per pad at the end of the previous tick.
      n_interruptions: () int reactions that took effect: the mode entered STOPPED or AVOID_AWAY.
      n_continued: () int detections DECIDE judged "continue" at their onset (docs/method.md §15.4); 0
        otherwise. One stopped later while it lasts counts in ``n_interruptions`` too.
    """

    level_at_impact: jax.Array
    force_est_at_impact_n: jax.Array
    mass_est_at_impact_kg: jax.Array
    speed_at_impact_m_s: jax.Array
    iso_lv_force_at_impact_n: jax.Array
    iso_em_force_at_impact_n: jax.Array
    em_at_impact_kg: jax.Array
    peak_contact_force_n: jax.Array
    impulse_ns: jax.Array
    peak_spring_force_n: jax.Array
    avoid_distance_m: jax.Array
    speed_before_contact_m_s: jax.Array
    em_before_contact_kg: jax.Array
    last_speed_m_s: jax.Array
    last_em_kg: jax.Array
    n_interruptions: jax.Array
    n_continued: jax.Array


@pytree_dataclass
class State:
    """One rollout between control ticks (split as Brax splits physics, metrics and info).

    Attributes:
      tick: () int control ticks done; t_s: () = tick / control rate, s.
      done, timed_out, nonfinite: () bool; a done rollout is frozen. timed_out: the task was not
        done at the time limit, or it stalled (``task.STALL_TIME_S``) and the rollout was ended.
      total_time_s: () task time when done (the time limit if timed out), s (NaN before).
      qd_cmd: (6,) the velocity servos' command for the next tick (``rollout.servo``), rad/s.
      servo: the servo's outer loop (reference and feed-forward).
      task, contact, thresholds, detection, reaction, human: the control stages.
      metrics: accumulators for the results.
    """

    tick: jax.Array
    t_s: jax.Array
    done: jax.Array
    timed_out: jax.Array
    nonfinite: jax.Array
    total_time_s: jax.Array
    qd_cmd: jax.Array
    servo: ServoState
    task: TaskState
    contact: ContactState
    thresholds: ThresholdState
    detection: DetectionState
    reaction: ReactionState
    human: HumanState
    metrics: MetricsState
