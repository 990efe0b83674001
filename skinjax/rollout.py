"""One rollout as a pure state machine over 100 Hz control ticks, shared by both physics backends.

``init`` builds the ``CtrlState`` pytree; ``update`` consumes what physics produced during one
tick (``Kinematics`` at the tick's end plus ``TickSensors`` reduced over its substeps) and returns
the next state, which carries the joint-velocity command and the human body part's command for
the next tick. Both are pure and jit-able; backends ``vmap`` them over rollouts.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import controller, policies, skin
from skinjax._pytree import pytree_dataclass
from skinjax.kinematics import Kinematics
from skinjax.model import ModelMeta, series_stiffness

TASK, STOPPED, AVOID_AWAY, AVOID_RETURN = 0, 1, 2, 3
REACTIONS = ("stop", "avoid")
HUMAN_NONE, HUMAN_SPAWN, HUMAN_PARK = 0, 1, 2
SPAWN_GAP_M = 0.002
RETURN_TOLERANCE_RAD = 0.05


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings (changing one recompiles the MJX path)."""

    control_hz: float = 100.0
    substeps: int = 20  # physics steps of 0.5 ms per control tick
    max_time_s: float = 20.0
    policy_hz: float = 25.0
    skin_hz: float = skin.SKIN_RATE_HZ
    paper_compat: bool = False
    mass_set: str = "paper"
    release_delay_s: float = 0.05  # the body part withdraws this long after its first contact ends
    contact_threshold_n: float = 1.0
    return_timeout_s: float = 2.0
    max_joint_accel_rad_s2: float = 10.0  # command rate limit, as a UR velocity interface applies

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_hz

    @property
    def n_ticks(self) -> int:
        return int(math.ceil(self.max_time_s * self.control_hz))


@pytree_dataclass
class RolloutParams:
    """Per-rollout parameters; every field is an array with a leading batch axis when batched."""

    policy: jax.Array  # int, index into policies.POLICIES
    reaction: jax.Array  # int, index into REACTIONS
    phase: jax.Array  # int task phase of the disturbance (0 +y, 1 -z, 3 -x), -1 none
    body_part: jax.Array  # int index into BODY_PARTS, -1 none
    v_max_m_s: jax.Array
    human_mass_kg: jax.Array
    stiffness_n_m: jax.Array
    pad_stiffness_n_m: jax.Array
    force_limit_n: jax.Array  # the policies' F_lim
    region_force_limit_n: jax.Array  # the limit the measured peak is judged against
    level_fractions: jax.Array  # (3,)
    body_part_levels: jax.Array  # (3,) int
    pressure_range_n: jax.Array
    pressure_tau_s: jax.Array
    noise_std: jax.Array
    trigger_progress: jax.Array  # fraction of the phase's length at which the body part appears
    obstacle_lifetime_s: jax.Array
    seed: jax.Array  # uint32


@pytree_dataclass
class TickSensors:
    """Physics reduced over one tick's substeps."""

    pad_force_max_n: jax.Array  # (P,) peak normal contact force on each pad
    contact_force_max_n: jax.Array  # () peak total contact force on the body part
    contact_impulse_ns: jax.Array  # () integral of that force over the tick
    spring_deflection_max_m: jax.Array  # () peak compression of the tissue + pad spring
    contact_onset_s: jax.Array  # () time into the tick of the first substep in contact (dt if none)


@pytree_dataclass
class CtrlState:
    t_s: jax.Array
    tick: jax.Array
    phase: jax.Array
    mode: jax.Array
    done: jax.Array
    timed_out: jax.Array
    nonfinite: jax.Array
    total_time_s: jax.Array
    seg_start: jax.Array  # (3,) TCP where the current phase began
    seg_target: jax.Array  # (3,) where it ends
    levels: jax.Array  # (P,)
    est_force_n: jax.Array  # (P,)
    est_mass_kg: jax.Array  # (P,)
    pressure: jax.Array  # (P,)
    sample: jax.Array  # (P,)
    firing: jax.Array
    n_detections: jax.Array
    spawned: jax.Array
    removed: jax.Array
    spawn_t_s: jax.Array
    target_pad: jax.Array
    had_contact: jax.Array
    contact_ended: jax.Array
    contact_end_t_s: jax.Array
    first_contact_t_s: jax.Array
    contact_pad: jax.Array
    detected: jax.Array
    first_detection_t_s: jax.Array
    level_at_impact: jax.Array
    force_est_at_impact_n: jax.Array
    mass_est_at_impact_kg: jax.Array
    speed_at_impact_m_s: jax.Array
    iso_lv_force_at_impact_n: jax.Array
    iso_em_force_at_impact_n: jax.Array
    em_at_impact_kg: jax.Array
    peak_force_n: jax.Array
    impulse_ns: jax.Array
    peak_spring_force_n: jax.Array
    u_avoid: jax.Array  # (3,)
    q_impact: jax.Array  # (6,)
    avoid_distance_m: jax.Array
    away_time_s: jax.Array
    return_time_s: jax.Array
    qd_cmd: jax.Array  # (6,) for the next tick
    human_cmd: jax.Array  # HUMAN_* for the next tick
    human_pose: jax.Array  # (7,) free-joint qpos for a spawn


def init(kin: Kinematics, n_pads: int) -> CtrlState:
    f = lambda v=0.0: jnp.asarray(v, jnp.float32)
    i = lambda v=0: jnp.asarray(v, jnp.int32)
    b = lambda: jnp.asarray(False)
    nanv = f(jnp.nan)
    return CtrlState(
        t_s=f(), tick=i(), phase=i(), mode=i(TASK), done=b(), timed_out=b(), nonfinite=b(), total_time_s=nanv,
        seg_start=jnp.asarray(kin.tcp_pos, jnp.float32),
        seg_target=controller.segment_target(jnp.asarray(kin.tcp_pos, jnp.float32), 0),
        levels=jnp.zeros(n_pads, jnp.int32), est_force_n=jnp.full(n_pads, jnp.nan, jnp.float32),
        est_mass_kg=jnp.full(n_pads, jnp.nan, jnp.float32), pressure=jnp.zeros(n_pads, jnp.float32),
        sample=jnp.zeros(n_pads, jnp.float32), firing=b(), n_detections=i(), spawned=b(), removed=b(),
        spawn_t_s=nanv, target_pad=i(-1), had_contact=b(), contact_ended=b(), contact_end_t_s=nanv,
        first_contact_t_s=nanv, contact_pad=i(-1), detected=b(), first_detection_t_s=nanv, level_at_impact=i(-1),
        force_est_at_impact_n=nanv, mass_est_at_impact_kg=nanv, speed_at_impact_m_s=nanv,
        iso_lv_force_at_impact_n=nanv, iso_em_force_at_impact_n=nanv, em_at_impact_kg=nanv, peak_force_n=f(),
        impulse_ns=f(), peak_spring_force_n=f(), u_avoid=jnp.zeros(3, jnp.float32),
        q_impact=jnp.asarray(kin.q, jnp.float32), avoid_distance_m=f(), away_time_s=f(), return_time_s=f(),
        qd_cmd=jnp.zeros(6, jnp.float32), human_cmd=i(HUMAN_NONE), human_pose=jnp.zeros(7, jnp.float32),
    )


def _unit(v, fallback):
    n = jnp.linalg.norm(v)
    return jnp.where(n > 1e-9, v / jnp.where(n > 1e-9, n, 1.0), fallback)


def quat_x_to(n):
    """Unit quaternion (w, x, y, z) rotating the x axis onto the unit vector n."""
    q = jnp.stack([1.0 + n[0], jnp.zeros_like(n[0]), -n[2], n[1]])
    nq = jnp.linalg.norm(q)
    return jnp.where(nq > 1e-6, q / jnp.where(nq > 1e-6, nq, 1.0), jnp.array([0.0, 0.0, 0.0, 1.0], n.dtype))


def ahead_distance_m(u, axis, half_length_m, clearance_m):
    """Distance s along unit u from a capsule's centre to where a sphere just clears it.

    The capsule's segment has unit ``axis`` and ``half_length_m``; ``clearance_m`` is the sum of
    radii plus a gap. The side of the capsule is met if |u.a| s <= h, else its end cap.
    """
    ua = jnp.abs(jnp.dot(u, axis))
    perp = jnp.sqrt(jnp.maximum(1.0 - ua**2, 0.0))
    s_side = clearance_m / jnp.maximum(perp, 1e-9)
    h = half_length_m
    s_cap = h * ua + jnp.sqrt(jnp.maximum((h * ua) ** 2 - h**2 + clearance_m**2, 0.0))
    return jnp.where(ua * s_side <= h, s_side, s_cap)


def _crossed(t_old, t_new, rate_hz):
    return jnp.floor(t_new * rate_hz + 1e-4) != jnp.floor(t_old * rate_hz + 1e-4)


def update(cs: CtrlState, kin: Kinematics, sens: TickSensors, p: RolloutParams, cfg: SimConfig,
           meta: ModelMeta) -> CtrlState:
    """Advance one control tick. Pure; frozen once ``done``; flags and freezes on non-finite physics."""
    f32 = jnp.float32
    kin = jax.tree_util.tree_map(lambda x: jnp.asarray(x, f32), kin)
    dt = f32(cfg.dt_s)
    t = (cs.tick + 1).astype(f32) * dt  # from the tick count: no float32 drift over long runs
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves((kin, sens))]))

    # --- contact bookkeeping (the body part is live between spawn and removal)
    live = cs.spawned & ~cs.removed
    in_contact = live & (sens.contact_force_max_n > cfg.contact_threshold_n)
    new_contact = in_contact & ~cs.had_contact
    contact_pad = jnp.where(new_contact, jnp.argmax(sens.pad_force_max_n).astype(jnp.int32), cs.contact_pad)
    had_contact = cs.had_contact | new_contact
    ends_now = had_contact & ~in_contact & ~cs.contact_ended
    contact_ended = cs.contact_ended | ends_now
    k_series = series_stiffness(p.stiffness_n_m, p.pad_stiffness_n_m)
    spring_force = k_series * sens.spring_deflection_max_m

    # --- threshold policy at policy_hz
    pparams = policies.PolicyParams(p.human_mass_kg, p.stiffness_n_m, p.force_limit_n, p.body_part_levels,
                                    cfg.paper_compat)
    pin = policies.make_inputs(kin, meta, cfg.paper_compat)
    out = policies.evaluate(p.policy, pin, pparams)
    policy_tick = _crossed(cs.t_s, t, cfg.policy_hz) | (cs.tick == 0)
    levels = jnp.where(policy_tick, out.levels, cs.levels)
    est_force = jnp.where(policy_tick, out.force_n, cs.est_force_n)
    est_mass = jnp.where(policy_tick, out.effective_mass_kg, cs.est_mass_kg)
    lv = policies.link_velocity(pin, pparams)
    em = policies.effective_mass(pin, pparams)

    pad_vel = jnp.einsum("pij,j->pi", kin.pad_jacp, kin.qd)  # contact points (also in paper mode)
    cp = jnp.maximum(contact_pad, 0)
    u_imp = _unit(pad_vel[cp], kin.pad_normal[cp])
    at_impact = lambda new, old: jnp.where(new_contact, new, old)

    # --- skin: compression -> lagged pressure -> 30 Hz noisy readout -> firing
    comp = skin.compression_fraction(sens.pad_force_max_n, p.pressure_range_n)
    pressure = skin.pneumatic_lag(cs.pressure, comp, dt, p.pressure_tau_s)
    key = jax.random.fold_in(jax.random.PRNGKey(p.seed), cs.tick)
    sample = jnp.where(_crossed(cs.t_s, t, cfg.skin_hz), skin.readout(pressure, key, p.noise_std), cs.sample)
    fire = jnp.any(skin.firing(sample, levels, p.level_fractions))
    rising = fire & ~cs.firing
    first_det = rising & ~cs.detected

    # --- reaction state machine
    returned = jnp.max(jnp.abs(kin.q - cs.q_impact)) < RETURN_TOLERANCE_RAD
    return_over = returned | (cs.return_time_s > jnp.maximum(cfg.return_timeout_s, 2.0 * cs.away_time_s + 0.5))
    react = jnp.where(p.reaction == 0, STOPPED, AVOID_AWAY)
    mode = jnp.where(fire, react,
           jnp.where(cs.mode == STOPPED, TASK,
           jnp.where(cs.mode == AVOID_AWAY, AVOID_RETURN,
           jnp.where((cs.mode == AVOID_RETURN) & return_over, TASK, cs.mode)))).astype(jnp.int32)
    q_impact = jnp.where(new_contact | (rising & ~had_contact), kin.q, cs.q_impact)
    u_avoid = jnp.where(new_contact, u_imp, cs.u_avoid)
    speed_imp = at_impact(jnp.linalg.norm(pad_vel[cp]), cs.speed_at_impact_m_s)
    away_time = jnp.where(rising, 0.0, cs.away_time_s + jnp.where(cs.mode == AVOID_AWAY, dt, 0.0))
    return_time = jnp.where(mode == AVOID_RETURN, cs.return_time_s + jnp.where(cs.mode == AVOID_RETURN, dt, 0.0), 0.0)
    avoid_dist = cs.avoid_distance_m + jnp.where(cs.mode == AVOID_AWAY, jnp.linalg.norm(pad_vel[cp]) * dt, 0.0)

    # --- task progress
    _, remaining, _ = controller.task_velocity(kin.tcp_pos, cs.phase, cs.seg_target, p.v_max_m_s)
    advance = (mode == TASK) & (remaining < controller.PHASE_END_M)
    phase = cs.phase + advance.astype(jnp.int32)
    seg_start = jnp.where(advance, kin.tcp_pos, cs.seg_start)
    seg_target = jnp.where(advance, controller.segment_target(kin.tcp_pos, phase), cs.seg_target)
    task_done = phase >= len(controller.TASK_SEGMENTS)
    v_task, remaining, direction = controller.task_velocity(kin.tcp_pos, phase, seg_target, p.v_max_m_s)
    seg_len = jnp.abs(jnp.asarray([s[1] for s in controller.TASK_SEGMENTS], f32))[jnp.clip(phase, 0, 3)]
    progress = 1.0 - remaining / seg_len

    # --- the body part appears ahead of the best-aligned pad of the chosen body part
    want_spawn = ((p.phase >= 0) & (phase == p.phase) & (progress >= p.trigger_progress) & ~cs.spawned
                  & (mode == TASK) & ~task_done)
    in_part = jnp.asarray(meta.pad_body_part) == p.body_part
    target = jnp.argmax(jnp.where(in_part, kin.pad_normal @ direction, -jnp.inf)).astype(jnp.int32)
    u_t = _unit(pad_vel[target], kin.pad_normal[target])
    s_ahead = ahead_distance_m(u_t, kin.pad_axis[target], jnp.asarray(meta.pad_half_length_m, f32)[target],
                               meta.pad_radius_m + meta.human_radius_m + SPAWN_GAP_M)
    spawn_pose = jnp.concatenate([kin.pad_pos[target] + u_t * s_ahead, quat_x_to(u_t)])
    spawned = cs.spawned | want_spawn
    spawn_t = jnp.where(want_spawn, t, cs.spawn_t_s)
    contact_end_t = jnp.where(ends_now, t, cs.contact_end_t_s)
    withdraw = (spawned & ~cs.removed & ~want_spawn
                & (((t - spawn_t) > p.obstacle_lifetime_s)
                   | (contact_ended & ((t - contact_end_t) >= cfg.release_delay_s - 1e-6))))
    human_cmd = jnp.where(want_spawn, HUMAN_SPAWN, jnp.where(withdraw, HUMAN_PARK, HUMAN_NONE)).astype(jnp.int32)

    # --- joint-velocity command for the next tick
    jac_hit = kin.pad_jacp[cp]
    s_avoid = jnp.maximum(jnp.nan_to_num(speed_imp), controller.MIN_SPEED_M_S)
    qd_cmd = jnp.select(
        [mode == TASK, mode == STOPPED, mode == AVOID_AWAY],
        [controller.rrmc_tcp(kin.tcp_jac, v_task), jnp.zeros(6, f32), controller.rrmc_point(jac_hit, -u_avoid * s_avoid)],
        controller.rrmc_point(jac_hit, 0.5 * s_avoid * u_avoid),
    )
    qd_cmd = controller.limit_joint_accel(qd_cmd, cs.qd_cmd, cfg.max_joint_accel_rad_s2, dt)
    timed_out = (cs.tick + 1 >= cfg.n_ticks) & ~task_done
    done = task_done | timed_out
    qd_cmd = jnp.where(done, 0.0, qd_cmd)

    new = CtrlState(
        t_s=t, tick=cs.tick + 1, phase=phase, mode=mode, done=done, timed_out=timed_out, nonfinite=cs.nonfinite,
        total_time_s=jnp.where(done, t, cs.total_time_s), seg_start=seg_start, seg_target=seg_target, levels=levels, est_force_n=est_force,
        est_mass_kg=est_mass, pressure=pressure, sample=sample, firing=fire,
        n_detections=cs.n_detections + rising.astype(jnp.int32), spawned=spawned, removed=cs.removed | withdraw,
        spawn_t_s=spawn_t, target_pad=jnp.where(want_spawn, target, cs.target_pad), had_contact=had_contact,
        contact_ended=contact_ended, contact_end_t_s=contact_end_t,
        first_contact_t_s=at_impact(cs.t_s + sens.contact_onset_s, cs.first_contact_t_s), contact_pad=contact_pad,
        detected=cs.detected | rising, first_detection_t_s=jnp.where(first_det, t, cs.first_detection_t_s),
        level_at_impact=at_impact(cs.levels[cp], cs.level_at_impact),
        force_est_at_impact_n=at_impact(cs.est_force_n[cp], cs.force_est_at_impact_n),
        mass_est_at_impact_kg=at_impact(cs.est_mass_kg[cp], cs.mass_est_at_impact_kg),
        speed_at_impact_m_s=speed_imp,
        iso_lv_force_at_impact_n=at_impact(lv.force_n[cp], cs.iso_lv_force_at_impact_n),
        iso_em_force_at_impact_n=at_impact(em.force_n[cp], cs.iso_em_force_at_impact_n),
        em_at_impact_kg=at_impact(em.effective_mass_kg[cp], cs.em_at_impact_kg),
        peak_force_n=jnp.maximum(cs.peak_force_n, jnp.where(live, sens.contact_force_max_n, 0.0)),
        impulse_ns=cs.impulse_ns + jnp.where(live, sens.contact_impulse_ns, 0.0),
        peak_spring_force_n=jnp.maximum(cs.peak_spring_force_n, jnp.where(live, spring_force, 0.0)),
        u_avoid=u_avoid, q_impact=q_impact, avoid_distance_m=avoid_dist, away_time_s=away_time,
        return_time_s=return_time, qd_cmd=qd_cmd, human_cmd=human_cmd, human_pose=spawn_pose,
    )
    keep = ~cs.done & finite
    merged = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), new, cs)
    bad = ~cs.done & ~finite
    return dataclasses.replace(
        merged, nonfinite=cs.nonfinite | bad, done=merged.done | bad,
        human_cmd=jnp.where(keep, merged.human_cmd, HUMAN_NONE).astype(jnp.int32),
        qd_cmd=jnp.where(keep, merged.qd_cmd, 0.0),
    )


METRIC_COLUMNS = (
    "total_time_s", "task_time_s", "n_detections", "reacted", "reaction_time_s", "contact", "contact_pad",
    "target_pad", "level_at_impact", "force_est_at_impact_n", "mass_est_at_impact_kg", "speed_at_impact_m_s",
    "iso_lv_force_at_impact_n", "iso_em_force_at_impact_n", "effective_mass_at_impact_kg", "peak_force_n",
    "peak_spring_force_n", "impulse_ns", "energy_j", "avoid_distance_m", "exceeded_limit", "timed_out", "nonfinite",
)
DETECTION_PENALTY_S = 5.0


def metrics(cs, p) -> dict[str, np.ndarray]:
    """Per-rollout results (SPEC section 6) as numpy columns; works on batched states."""
    g = lambda x: np.asarray(x)
    task_time = g(cs.total_time_s).astype(np.float64)
    n_det = g(cs.n_detections)
    contact = g(cs.had_contact)
    detected = g(cs.detected)
    reacted = contact & detected & (g(cs.first_detection_t_s) >= g(cs.first_contact_t_s) - 1e-6)
    rt = np.where(reacted, g(cs.first_detection_t_s) - g(cs.first_contact_t_s), np.nan)
    stiff = g(p.stiffness_n_m)
    out = {
        "total_time_s": task_time + DETECTION_PENALTY_S * n_det,
        "task_time_s": task_time,
        "n_detections": n_det,
        "reacted": reacted,
        "reaction_time_s": rt,
        "contact": contact,
        "contact_pad": g(cs.contact_pad),
        "target_pad": g(cs.target_pad),
        "level_at_impact": g(cs.level_at_impact),
        "force_est_at_impact_n": g(cs.force_est_at_impact_n),
        "mass_est_at_impact_kg": g(cs.mass_est_at_impact_kg),
        "speed_at_impact_m_s": g(cs.speed_at_impact_m_s),
        "iso_lv_force_at_impact_n": g(cs.iso_lv_force_at_impact_n),
        "iso_em_force_at_impact_n": g(cs.iso_em_force_at_impact_n),
        "effective_mass_at_impact_kg": g(cs.em_at_impact_kg),
        "peak_force_n": g(cs.peak_force_n),
        "peak_spring_force_n": g(cs.peak_spring_force_n),
        "impulse_ns": g(cs.impulse_ns),
        "energy_j": g(cs.peak_spring_force_n).astype(np.float64) ** 2 / (2.0 * stiff),
        "avoid_distance_m": np.where(g(p.reaction) == 1, g(cs.avoid_distance_m), np.nan),
        "exceeded_limit": g(cs.peak_force_n) > g(p.region_force_limit_n),
        "timed_out": g(cs.timed_out),
        "nonfinite": g(cs.nonfinite),
    }
    bad = out["nonfinite"]
    for k in ("total_time_s", "task_time_s", "peak_force_n", "impulse_ns", "energy_j"):
        out[k] = np.where(bad, np.nan, out[k])
    return out
