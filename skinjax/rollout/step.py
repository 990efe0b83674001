"""One control tick of one rollout: the stages composed (docs/method.md §2-§7).

``init`` builds the ``State``; ``step`` consumes what physics produced during one tick
(``Kinematics`` at the tick's end plus ``TickSensors`` reduced over its substeps) and returns the
next state, which carries the joint-velocity command and the body part's command for the next
tick. Pure and jit-able; backends ``vmap`` it over rollouts. A done rollout is frozen; a tick
with non-finite physics flags the rollout and freezes it too.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import policies
from skinjax.kinematics import Kinematics
from skinjax.rollout import contact, detection, human, metrics, reaction, servo, task, thresholds
from skinjax.rollout.common import crossed
from skinjax.rollout.types import HumanCmd, Mode, Reaction, RolloutParams, SimConfig, State, TickSensors

if TYPE_CHECKING:
    from skinjax.system import System


def init(kin: Kinematics, system: System) -> State:
    """The state at the task's start: the System's task, pads and sensing."""
    f = lambda v=0.0: jnp.asarray(v, jnp.float32)
    no = jnp.asarray(False)
    n_pads = system.n_pads
    n = jnp.shape(kin.q)[-1]
    det = detection.SENSINGS[system.sensing].init(n_pads, n)
    return State(
        tick=jnp.asarray(0, jnp.int32), t_s=f(), done=no, timed_out=no, nonfinite=no, total_time_s=f(jnp.nan),
        qd_cmd=jnp.zeros(n, jnp.float32), servo=servo.init(kin.q), task=task.init(kin.tcp_pos, system),
        contact=contact.init(), thresholds=thresholds.init(n_pads), detection=det, reaction=reaction.init(kin.q),
        human=human.init(), metrics=metrics.init(n_pads),
    )


def time_limit(cfg: SimConfig) -> tuple[np.int32, np.float32]:
    """The time limit as ``step`` takes it: (ticks, seconds), the seconds rounded once from float64."""
    return np.int32(cfg.n_ticks), np.float32(cfg.n_ticks * cfg.dt_s)


def step(s: State, kin: Kinematics, sens: TickSensors, p: RolloutParams, system: System, limit=None) -> State:
    """Advance one control tick of ``system``. ``limit``: the time limit, ``time_limit(system.cfg)`` if None;
    the backends pass it traced, so a new limit does not compile the step again."""
    cfg, meta = system.cfg, system.meta
    n_ticks, limit_s = time_limit(cfg) if limit is None else limit
    kin = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), kin)
    t = (s.tick + 1).astype(jnp.float32) * jnp.float32(cfg.dt_s)  # from the tick count: no float32 drift
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves((kin, sens))]))

    live = s.human.spawned & ~s.human.removed
    con, cev = contact.update(s.contact, contact.Inputs(sensors=sens, live=live, t_prev_s=s.t_s, t_s=t), None, system)
    pads = policies.make_inputs(kin, meta, system.estimation)
    due = crossed(s.t_s, t, cfg.policy_hz) | (s.tick == 0)
    thr, est = thresholds.update(s.thresholds, thresholds.Inputs(pads=pads, due=due), p, system)
    # the System's sensing (the pads, or no skin: the external joint torques, §15.3), static per robot
    det, dev = detection.SENSINGS[system.sensing].detect(
        s.detection, detection.Tick(kin=kin, sensors=sens, levels=thr.levels, tick=s.tick, t_prev_s=s.t_s, t_s=t),
        p.skin, system)

    pad_vel = jnp.einsum("pij,j->pi", kin.pad_jacp, kin.qd)  # contact points (also in paper-compat mode)
    cp = jnp.maximum(con.pad, 0)
    dp = jnp.maximum(dev.pad, 0)
    limit = jnp.broadcast_to(p.policy.force_limit_n, est.force_n.shape)[dp]
    # a detection without a pad (the iiwa's link 1) has no estimate: DECIDE stops (a skin's detection
    # always names a pad; no detection, no decision)
    force_dp = jnp.where(dev.pad >= 0, est.force_n[dp], jnp.nan)
    stop = reaction.decide_stop(force_dp, est.speed_m_s[dp], limit)  # DECIDE (§15.4)
    remaining = task.remaining_m(kin.tcp_pos, s.task)
    phase_v_max = task.segment_speed_m_s(s.task.phase, p.task.v_max_m_s, system.task_arrays)
    rea, _ = reaction.update(s.reaction, reaction.Inputs(
        q=kin.q, fire=dev.fire, rising=dev.rising, new_contact=cev.new, contact_present=con.had_contact & live,
        hit_pos_m=kin.pad_pos[cp], hit_vel_m_s=pad_vel[cp], hit_normal=kin.pad_normal[cp], det_pad=dev.pad,
        det_frame_vel_m_s=kin.pad_frame_jacp[dp] @ kin.qd,
        task_speed_m_s=task.phase_speed_m_s(remaining, phase_v_max), decide_stop=stop), p.reaction, system)
    tsk, tev = task.update(s.task, task.Inputs(tcp_pos_m=kin.tcp_pos, mode=rea.mode), p.task, system)
    hum, _ = human.update(s.human, human.Inputs(
        t_s=t, kin=kin, pad_vel_m_s=pad_vel, phase=tsk.phase, progress=tev.progress, direction=tev.direction,
        mode=rea.mode, task_done=tev.done, contact_ended=con.ended, contact_end_t_s=con.end_t_s,
        phase_time_s=tev.phase_time_s), p.human, system)

    # a stalled task ends the rollout as a time-out would (time = the limit), not creeping to it
    timed_out = ((s.tick + 1 >= n_ticks) | tev.stalled) & ~tev.done
    done = tev.done | timed_out
    chain_len = jnp.asarray(meta.pad_chain_len)[rea.pad]
    chain = reaction.Chain(frame_jacp=kin.pad_frame_jacp[rea.pad], jacr=kin.body_jacr[chain_len - 1],
                           n_joints=jnp.minimum(chain_len, meta.n_joints), v_max_m_s=phase_v_max)
    qd_ff = reaction.command(rea, tev.v_task_m_s, kin.tcp_jac, kin.pad_jacp[cp], s.servo.qd_ff, system, chain)
    qd_ff = jnp.where(done, 0.0, qd_ff)
    robot = system.robot
    srv, qd_cmd = servo.update(s.servo, kin.q, qd_ff, rea.mode == Mode.STOPPED, cfg.hold_kp_1_s,
                               servo.max_error_rad(robot.servo_kv, robot.effort_limit_nm, cfg.hold_kp_1_s), cfg.dt_s)
    qd_cmd = jnp.where(done, 0.0, qd_cmd)

    met, _ = metrics.update(s.metrics, metrics.Inputs(
        sensors=sens, live=live, new_contact=cev.new, contact_pad=cp, pads=pads,
        policy=thresholds.policy_for(p, system), levels_before=s.thresholds.levels,
        force_est_before_n=s.thresholds.force_n, mass_est_before_kg=s.thresholds.mass_kg,
        hit_speed_m_s=jnp.linalg.norm(pad_vel[cp]), mode_before=s.reaction.mode, dt_s=jnp.float32(cfg.dt_s),
        point_vel_m_s=pad_vel, point_jacp=kin.pad_jacp, mass_matrix=kin.mass_matrix, mode_after=rea.mode,
        continued=dev.rising & (p.reaction.kind == Reaction.DECIDE) & ~stop), p, system)

    end_t = jnp.where(timed_out, jnp.asarray(limit_s, jnp.float32), t)  # a time-out counts the full limit
    new = State(tick=s.tick + 1, t_s=t, done=done, timed_out=timed_out, nonfinite=s.nonfinite,
                total_time_s=jnp.where(done, end_t, s.total_time_s), qd_cmd=qd_cmd, servo=srv, task=tsk, contact=con,
                thresholds=thr, detection=det, reaction=rea, human=hum, metrics=met)
    keep = ~s.done & finite
    merged = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), new, s)
    bad = ~s.done & ~finite
    return dataclasses.replace(
        merged, nonfinite=s.nonfinite | bad, done=merged.done | bad,
        qd_cmd=jnp.where(keep, merged.qd_cmd, 0.0),
        human=dataclasses.replace(merged.human, cmd=jnp.where(keep, merged.human.cmd, HumanCmd.NONE).astype(jnp.int32)),
    )


TRACE_FIELDS = ("t_s", "levels", "firing", "mode", "tcp_pos", "phase", "pressure")


def trace_row(s: State, kin: Kinematics) -> dict:
    """What a trace records after each tick (numpy or JAX arrays; batched or not)."""
    return {"t_s": s.t_s, "levels": s.thresholds.levels, "firing": s.detection.firing, "mode": s.reaction.mode,
            "tcp_pos": kin.tcp_pos, "phase": s.task.phase, "pressure": s.detection.sample}
