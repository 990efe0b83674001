"""Stage: the reaction state machine, STOP, AVOID and DECIDE (docs/method.md §6, §15.4), and the
joint command.

STOP holds still while a pad fires and resumes the task when it stops firing. AVOID moves the
hit pad back along its impact direction while a pad fires, then returns at half that speed until
it is back at the impact configuration or the impact point (or until a timeout) and resumes the
task. A detection the body part cannot have caused has no impact direction: AVOID holds still.
DECIDE judges each detection by the force estimate of the detected pad (``decide_stop``): a stop,
held as STOP's while the pad fires, or no reaction at all (the task goes on); a detection let pass
is judged again on every tick while it lasts, and stopped once the judgement says so.

Paper-compat (docs/method.md §6.1) runs the authors' AVOID instead: from the detected pad's frame
velocity and the task's speed at the detection, through the pseudo-inverse of that pad's chain
with a 6-D target (v, 0), back at half the task's maximum speed until every joint is within
0.05 rad of its configuration at the detection.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from skinjax import defaults as D
from skinjax.rollout import rrmc
from skinjax.rollout.common import unit
from skinjax.rollout.task import MIN_COMMAND_SPEED_M_S
from skinjax.rollout.types import Mode, Reaction, ReactionParams, ReactionState

if TYPE_CHECKING:
    from skinjax.system import System


class Inputs(NamedTuple):
    q: jax.Array  # (n,) joint configuration, rad
    fire: jax.Array  # () bool
    rising: jax.Array  # () bool
    new_contact: jax.Array  # () bool
    contact_present: jax.Array  # () bool, the body part has touched (by this tick) and is still there
    hit_pos_m: jax.Array  # (3,) position of the contact pad's point
    hit_vel_m_s: jax.Array  # (3,) its velocity
    hit_normal: jax.Array  # (3,) its outward normal (the direction when it is at rest)
    det_pad: jax.Array  # () int the pad the skin reports (paper-compat AVOID), -1 if none
    det_frame_vel_m_s: jax.Array  # (3,) that pad's URDF-frame velocity (paper-compat)
    task_speed_m_s: jax.Array  # () the task's speed-profile value now (paper-compat)
    decide_stop: jax.Array = True  # () bool, DECIDE's judgement of this tick's detection (``decide_stop``)


class Chain(NamedTuple):
    """The pad chain paper-compat AVOID moves (``Variant.avoid_from_detection``, docs/method.md §6)."""

    frame_jacp: jax.Array  # (3, n) translational Jacobian of the detected pad's URDF frame
    jacr: jax.Array  # (3, n) rotational Jacobian of the body it is on
    n_joints: jax.Array  # () int joints in its chain (the others get 0)
    v_max_m_s: jax.Array  # () the task's speed


def init(q) -> ReactionState:
    z = lambda: jnp.asarray(0.0, jnp.float32)
    return ReactionState(mode=jnp.asarray(Mode.TASK, jnp.int32), u_avoid=jnp.zeros(3, jnp.float32),
                         speed_m_s=jnp.asarray(jnp.nan, jnp.float32), stop_decided=jnp.asarray(True),
                         q_impact=jnp.asarray(q, jnp.float32),
                         p_impact=jnp.zeros(3, jnp.float32), away_time_s=z(), return_time_s=z(), stop_time_s=z(),
                         pad=jnp.asarray(0, jnp.int32))


def decide_stop(force_n, speed_m_s, force_limit_n):
    """The successor paper's decision on one detected contact (docs/method.md §15.4): stop when its
    estimated force reaches the limit, when there is no estimate (a policy without one: the FACTORY
    mode; a non-finite one: fail safe), or when the hit point moves at most
    ``DECIDE_REST_SPEED_M_S`` (a contact at rest can only press on); otherwise continue."""
    return (~jnp.isfinite(force_n) | (force_n >= force_limit_n)
            | ~(speed_m_s > jnp.float32(D.DECIDE_REST_SPEED_M_S)))


def next_mode(mode, fire, kind, return_over, stop_over=True, stop_decided=True):
    """Firing starts the reaction; STOP resumes when firing ends (and ``stop_over``); AVOID turns
    back, then returns; DECIDE stops as STOP if ``stop_decided``, else does nothing."""
    react = jnp.where(kind == Reaction.STOP, Mode.STOPPED, Mode.AVOID_AWAY)
    react = jnp.where(kind == Reaction.DECIDE, jnp.where(stop_decided, Mode.STOPPED, Mode.TASK), react)
    return jnp.where(fire, react,
           jnp.where(mode == Mode.STOPPED, jnp.where(stop_over, Mode.TASK, Mode.STOPPED),
           jnp.where(mode == Mode.AVOID_AWAY, Mode.AVOID_RETURN,
           jnp.where((mode == Mode.AVOID_RETURN) & return_over, Mode.TASK, mode)))).astype(jnp.int32)


def update(rs: ReactionState, inp: Inputs, params: ReactionParams, system: System) -> tuple[ReactionState, None]:
    cfg = system.cfg
    dt = jnp.float32(cfg.dt_s)
    returned = jnp.max(jnp.abs(inp.q - rs.q_impact)) < D.RETURN_TOLERANCE_RAD
    # Back at the impact point along u. The rate limit often keeps a short AVOID_AWAY (it lasts
    # only while the skin fires) from reversing the arm: the pad is then still beyond p_impact, and
    # a return along +u would only drive it further away until the timeout (out to full reach).
    back = jnp.dot(inp.hit_pos_m - rs.p_impact, rs.u_avoid) >= 0.0
    v = system.variant
    if v.avoid_from_detection:
        back = jnp.asarray(False)  # their return ends on the joint tolerance only
    timeout = rs.return_time_s > jnp.maximum(cfg.return_timeout_s, 2.0 * rs.away_time_s + 0.5)
    # paper-compat: "the robot stopped for 1 s" after a detection (docs/method.md §6)
    stop_time = jnp.where(inp.rising, 0.0, rs.stop_time_s + dt)
    stop_over = (stop_time >= v.stop_hold_s - 0.5 * dt) if v.stop_hold_s > 0 else True
    # judged at the detection's onset, and again on every tick it lasts: a contact let pass that
    # reaches the limit or comes to rest (a clamp) is stopped then; a stop is never taken back
    stop_decided = jnp.where(inp.rising, inp.decide_stop, rs.stop_decided | (inp.fire & inp.decide_stop))
    mode = next_mode(rs.mode, inp.fire, params.kind, returned | back | timeout, stop_over, stop_decided)
    # A detection the body part cannot have caused (not touched yet, or already withdrawn: a noise
    # sample) has no impact direction: u = 0 makes AVOID hold still there, like STOP, instead of
    # replaying an earlier contact's motion from wherever the arm is now.
    stray = inp.rising & ~inp.contact_present
    u_new = jnp.where(inp.new_contact, unit(inp.hit_vel_m_s, inp.hit_normal), jnp.where(stray, 0.0, rs.u_avoid))
    speed_new = jnp.where(inp.new_contact, jnp.linalg.norm(inp.hit_vel_m_s), rs.speed_m_s)
    at_q = inp.new_contact | stray
    pad = rs.pad
    if v.avoid_from_detection:
        # the authors' airskin_cb / run: all from the touch event; a pad frame at rest (pad 0 on
        # both shoulder axes) has no direction: u = 0 holds still instead of their 0/0
        u_new = jnp.where(inp.rising, unit(inp.det_frame_vel_m_s, jnp.zeros(3, jnp.float32)), rs.u_avoid)
        speed_new = jnp.where(inp.rising, inp.task_speed_m_s, rs.speed_m_s)
        at_q = inp.rising
        pad = jnp.where(inp.rising, jnp.maximum(inp.det_pad, 0), rs.pad)
    return ReactionState(
        mode=mode,
        u_avoid=u_new,
        speed_m_s=speed_new,
        stop_decided=jnp.asarray(stop_decided),
        q_impact=jnp.where(at_q, inp.q, rs.q_impact),
        p_impact=jnp.where(at_q, inp.hit_pos_m, rs.p_impact),
        away_time_s=jnp.where(inp.rising, 0.0, rs.away_time_s + jnp.where(rs.mode == Mode.AVOID_AWAY, dt, 0.0)),
        return_time_s=jnp.where(mode == Mode.AVOID_RETURN,
                                rs.return_time_s + jnp.where(rs.mode == Mode.AVOID_RETURN, dt, 0.0), 0.0),
        stop_time_s=stop_time,
        pad=pad.astype(jnp.int32),
    ), None


def chain_twist_command(jacp, jacr, n_joints, v_lin_m_s):
    """The authors' move_velocity: q = J+ (v, 0) with J the 6 x n Jacobian of the pad's chain
    (its first n joints; the others get 0), J+ the exact least-squares inverse (KDL's
    ChainIkSolverVel_pinv, whose SVD drops only singular values below 1e-5)."""
    outside = jnp.arange(jacp.shape[-1]) >= n_joints
    jac = jnp.where(outside[None, :], 0.0, jnp.concatenate([jacp, jacr], axis=0))
    twist = jnp.concatenate([v_lin_m_s, jnp.zeros(3, v_lin_m_s.dtype)])
    gram = jac.T @ jac + jnp.diag(outside.astype(jac.dtype))
    return jnp.linalg.solve(gram, jac.T @ twist)


def command(rs: ReactionState, v_task_m_s, tcp_jac, hit_jacp, qd_prev, system: System, chain: Chain | None = None):
    """Joint-velocity command (n,) for the next tick, rate-limited from the previous one.

    ``chain``: the pad ``rs.pad``'s (``Chain``), read by paper-compat AVOID only."""
    s_avoid = jnp.maximum(jnp.nan_to_num(rs.speed_m_s), MIN_COMMAND_SPEED_M_S)
    cfg = system.cfg
    lim = system.robot.velocity_limit_rad_s  # the simulated robot's (§1, §14, §15)
    if system.variant.avoid_from_detection:
        jacp, jacr, n, v_max = chain
        away = rrmc.limit_joint_speed(chain_twist_command(jacp, jacr, n, -rs.u_avoid * jnp.nan_to_num(rs.speed_m_s)),
                                      lim)
        back = rrmc.limit_joint_speed(chain_twist_command(jacp, jacr, n, 0.5 * v_max * rs.u_avoid), lim)
    else:
        away = rrmc.rrmc_point(hit_jacp, -rs.u_avoid * s_avoid, lim)
        back = rrmc.rrmc_point(hit_jacp, 0.5 * s_avoid * rs.u_avoid, lim)
    qd = jnp.select(
        [rs.mode == Mode.TASK, rs.mode == Mode.STOPPED, rs.mode == Mode.AVOID_AWAY],
        [rrmc.rrmc_tcp(tcp_jac, v_task_m_s, lim, system.robot.tcp_orientation),
         jnp.zeros(tcp_jac.shape[-1], jnp.float32),
         away],
        back,
    )
    return rrmc.limit_joint_accel(qd, qd_prev, cfg.max_joint_accel_rad_s2, jnp.float32(cfg.dt_s))
