"""Stage: result accumulators (docs/method.md §7), kept apart from the control path, and the
per-rollout result columns."""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import defaults as D, policies
from skinjax._pytree import pytree_dataclass
from skinjax.effective_mass import effective_mass_small_kg
from skinjax.model import series_stiffness
from skinjax.rollout.types import MetricsState, Mode, Reaction, RolloutParams, TickSensors

if TYPE_CHECKING:
    from skinjax.system import System


class Inputs(NamedTuple):
    sensors: TickSensors
    live: jax.Array  # () bool, the body part was present during this tick
    new_contact: jax.Array  # () bool
    contact_pad: jax.Array  # () int, the hit pad (0 before any contact)
    pads: policies.PolicyInputs
    policy: policies.PolicyParams
    levels_before: jax.Array  # (P,) the thresholds in force when the contact began
    force_est_before_n: jax.Array  # (P,)
    mass_est_before_kg: jax.Array  # (P,)
    hit_speed_m_s: jax.Array  # () its speed now
    mode_before: jax.Array  # () Mode during this tick
    dt_s: jax.Array
    point_vel_m_s: jax.Array  # (P, 3) contact-point velocities at the end of this tick
    point_jacp: jax.Array  # (P, 3, 6) their Jacobians
    mass_matrix: jax.Array  # (6, 6) the arm's M
    mode_after: jax.Array  # () Mode for the next tick (this tick's reaction update)
    continued: jax.Array  # () bool, a detection began and DECIDE let the task go on


def approach(point_vel_m_s, point_jacp, mass_matrix):
    """Per pad: the contact point's speed and the Khatib mass of the full arm along its velocity
    (NaN at rest), whatever the mode: the physical quantities of the closed form."""
    speed = jnp.linalg.norm(point_vel_m_s, axis=-1)
    moving = speed > 1e-6
    u = jnp.where(moving[:, None], point_vel_m_s, jnp.array([1.0, 0.0, 0.0], point_vel_m_s.dtype))
    return speed, jnp.where(moving, effective_mass_small_kg(mass_matrix, point_jacp, u), jnp.nan)


def init(n_pads: int) -> MetricsState:
    nan = jnp.asarray(jnp.nan, jnp.float32)
    z = jnp.asarray(0.0, jnp.float32)
    nan_p = jnp.full(n_pads, jnp.nan, jnp.float32)
    return MetricsState(level_at_impact=jnp.asarray(-1, jnp.int32), force_est_at_impact_n=nan,
                        mass_est_at_impact_kg=nan, speed_at_impact_m_s=nan, iso_lv_force_at_impact_n=nan,
                        iso_em_force_at_impact_n=nan, em_at_impact_kg=nan, peak_contact_force_n=z, impulse_ns=z,
                        peak_spring_force_n=z, avoid_distance_m=z, speed_before_contact_m_s=nan,
                        em_before_contact_kg=nan, last_speed_m_s=nan_p, last_em_kg=nan_p,
                        n_interruptions=jnp.asarray(0, jnp.int32), n_continued=jnp.asarray(0, jnp.int32))


def update(ms: MetricsState, inp: Inputs, params: RolloutParams, system: System) -> tuple[MetricsState, None]:
    cp, sens = inp.contact_pad, inp.sensors
    at_impact = lambda new, old: jnp.where(inp.new_contact, new, old)
    # both ISO estimates whatever the policy, so every run can be compared with the closed form
    lv = policies.link_velocity(inp.pads, inp.policy)
    em = policies.effective_mass(inp.pads, inp.policy)
    k_series = series_stiffness(params.human.stiffness_n_m, params.human.pad_stiffness_n_m)
    speed, m_u = approach(inp.point_vel_m_s, inp.point_jacp, inp.mass_matrix)
    return MetricsState(
        level_at_impact=at_impact(inp.levels_before[cp], ms.level_at_impact),
        force_est_at_impact_n=at_impact(inp.force_est_before_n[cp], ms.force_est_at_impact_n),
        mass_est_at_impact_kg=at_impact(inp.mass_est_before_kg[cp], ms.mass_est_at_impact_kg),
        # the contact point's own speed (paper-compat AVOID keeps the task's speed instead)
        speed_at_impact_m_s=at_impact(inp.hit_speed_m_s, ms.speed_at_impact_m_s),
        iso_lv_force_at_impact_n=at_impact(lv.force_n[cp], ms.iso_lv_force_at_impact_n),
        iso_em_force_at_impact_n=at_impact(em.force_n[cp], ms.iso_em_force_at_impact_n),
        em_at_impact_kg=at_impact(em.effective_mass_kg[cp], ms.em_at_impact_kg),
        peak_contact_force_n=jnp.maximum(ms.peak_contact_force_n, jnp.where(inp.live, sens.contact_force_max_n, 0.0)),
        impulse_ns=ms.impulse_ns + jnp.where(inp.live, sens.contact_impulse_ns, 0.0),
        peak_spring_force_n=jnp.maximum(ms.peak_spring_force_n,
                                        jnp.where(inp.live, k_series * sens.spring_deflection_max_m, 0.0)),
        avoid_distance_m=ms.avoid_distance_m + jnp.where(inp.mode_before == Mode.AVOID_AWAY,
                                                         inp.hit_speed_m_s * inp.dt_s, 0.0),
        # the approach: the hit pad at the end of the last tick before the contact began
        speed_before_contact_m_s=at_impact(ms.last_speed_m_s[cp], ms.speed_before_contact_m_s),
        em_before_contact_kg=at_impact(ms.last_em_kg[cp], ms.em_before_contact_kg),
        last_speed_m_s=speed.astype(jnp.float32), last_em_kg=m_u.astype(jnp.float32),
        # the successor paper's "interruptions": a re-fire while already stopped is not a new one
        n_interruptions=ms.n_interruptions + (((inp.mode_after == Mode.STOPPED) | (inp.mode_after == Mode.AVOID_AWAY))
                                              & (inp.mode_after != inp.mode_before)).astype(jnp.int32),
        n_continued=ms.n_continued + inp.continued.astype(jnp.int32),
    ), None


METRIC_COLUMNS = (
    "total_time_s", "task_time_s", "n_detections", "n_interruptions", "n_continued", "reacted", "reaction_time_s",
    "contact", "contact_pad",
    "target_pad", "level_at_impact", "force_est_at_impact_n", "mass_est_at_impact_kg", "speed_at_impact_m_s",
    "iso_lv_force_at_impact_n", "iso_em_force_at_impact_n", "effective_mass_at_impact_kg",
    "speed_before_contact_m_s", "effective_mass_before_contact_kg", "peak_force_n", "peak_contact_force_n",
    "peak_spring_force_n", "impulse_ns", "energy_j", "avoid_distance_m", "exceeded_limit", "timed_out", "nonfinite",
)


@pytree_dataclass
class Record:
    """What ``results`` reads from a finished rollout: the sweep engine keeps only this per row.

    Attributes:
      ticks: () int control ticks simulated; total_time_s: () s (NaN if not done).
      timed_out, nonfinite: () bool.
      n_detections: () int; detected: () bool; detection_t_s: () first detection, s.
      had_contact: () bool; contact_t_s: () first contact, s; contact_pad, target_pad: () int.
      metrics: the ``MetricsState`` accumulators.
    """

    ticks: jax.Array
    total_time_s: jax.Array
    timed_out: jax.Array
    nonfinite: jax.Array
    n_detections: jax.Array
    detected: jax.Array
    detection_t_s: jax.Array
    had_contact: jax.Array
    contact_t_s: jax.Array
    contact_pad: jax.Array
    target_pad: jax.Array
    metrics: MetricsState


def record(state) -> Record:
    """The ``Record`` of a (batched) ``State``."""
    det, con = state.detection, state.contact
    return Record(ticks=state.tick, total_time_s=state.total_time_s, timed_out=state.timed_out,
                  nonfinite=state.nonfinite, n_detections=det.n_detections, detected=det.detected,
                  detection_t_s=det.first_t_s, had_contact=con.had_contact, contact_t_s=con.first_t_s,
                  contact_pad=con.pad, target_pad=state.human.target_pad, metrics=state.metrics)


def results(state, params: RolloutParams) -> dict[str, np.ndarray]:
    """Per-rollout results (docs/method.md §7) as numpy columns from batched states or records."""
    g = np.asarray
    rec = state if isinstance(state, Record) else record(state)
    ms = rec.metrics
    task_time = g(rec.total_time_s).astype(np.float64)
    n_det = g(rec.n_detections)
    contact = g(rec.had_contact)
    reacted = contact & g(rec.detected) & (g(rec.detection_t_s) >= g(rec.contact_t_s) - 1e-6)
    out = {
        # the paper adds the penalty once "to each run when the robot detects a collision" (§7)
        "total_time_s": task_time + D.DETECTION_PENALTY_S * (n_det > 0),
        "task_time_s": task_time,
        "n_detections": n_det,
        "n_interruptions": g(ms.n_interruptions),
        "n_continued": g(ms.n_continued),
        "reacted": reacted,
        "reaction_time_s": np.where(reacted, g(rec.detection_t_s) - g(rec.contact_t_s), np.nan),
        "contact": contact,
        "contact_pad": g(rec.contact_pad),
        "target_pad": g(rec.target_pad),
        "level_at_impact": g(ms.level_at_impact),
        "force_est_at_impact_n": g(ms.force_est_at_impact_n),
        "mass_est_at_impact_kg": g(ms.mass_est_at_impact_kg),
        "speed_at_impact_m_s": g(ms.speed_at_impact_m_s),
        "iso_lv_force_at_impact_n": g(ms.iso_lv_force_at_impact_n),
        "iso_em_force_at_impact_n": g(ms.iso_em_force_at_impact_n),
        "effective_mass_at_impact_kg": g(ms.em_at_impact_kg),
        "speed_before_contact_m_s": g(ms.speed_before_contact_m_s),
        "effective_mass_before_contact_kg": g(ms.em_before_contact_kg),
        # the force a measuring device would read (ISO/TS 15066): the one through the tissue spring
        "peak_force_n": g(ms.peak_spring_force_n),
        "peak_contact_force_n": g(ms.peak_contact_force_n),  # the contact sensor, plate impact included
        "peak_spring_force_n": g(ms.peak_spring_force_n),
        "impulse_ns": g(ms.impulse_ns),
        "energy_j": g(ms.peak_spring_force_n).astype(np.float64) ** 2 / (2.0 * g(params.human.stiffness_n_m)),
        "avoid_distance_m": np.where(g(params.reaction.kind) == Reaction.AVOID, g(ms.avoid_distance_m), np.nan),
        "exceeded_limit": g(ms.peak_spring_force_n) > g(params.human.force_limit_n),
        "timed_out": g(rec.timed_out),
        "nonfinite": g(rec.nonfinite),
    }
    bad = out["nonfinite"]
    for k in ("total_time_s", "task_time_s", "peak_force_n", "peak_contact_force_n", "peak_spring_force_n",
              "impulse_ns", "energy_j"):
        out[k] = np.where(bad, np.nan, out[k])
    return out
