"""Each rollout stage on its own, with no physics: inputs are made by hand."""
import dataclasses
import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skinjax import defaults as D, system
from skinjax.backends import common
from skinjax.errors import InputError
from skinjax.rollout import contact, detection, human, metrics, reaction, task
from skinjax.rollout.common import crossed
from skinjax.rollout.types import (
    OURS,
    HumanCmd,
    HumanParams,
    Mode,
    Reaction,
    ReactionParams,
    SimConfig,
    SkinParams,
    TaskParams,
    TickSensors,
)

CFG = SimConfig()
SYS = system.build(CFG)
f32 = lambda v: jnp.asarray(v, jnp.float32)


@functools.cache
def _jit(update, cfg=CFG):
    """One compiled stage update per (stage, config) for the file: a jit made per call compiles again."""
    return jax.jit(functools.partial(update, system=system.build(cfg)))


# ----------------------------------------------------------------------------- reaction
HIT_VEL = np.array([0.3, 0.0, 0.4])  # u = (0.6, 0, 0.8)


def _reaction_run(kind, fire_seq, q_seq, cfg=CFG, pos_seq=None, present_seq=None, frame_vel=(0.0, 0.3, 0.4)):
    """Contact on tick 0 at the origin; by default the pad is then 5 cm behind it (along -u) and the
    body part stays present."""
    upd = _jit(reaction.update, cfg)
    rs = reaction.init(np.zeros(6))
    modes = []
    for k, (fire, q) in enumerate(zip(fire_seq, q_seq)):
        prev_fire = fire_seq[k - 1] if k else False
        pos = pos_seq[k] if pos_seq is not None else (0.0 if k == 0 else -0.05) * HIT_VEL / 0.5
        present = present_seq[k] if present_seq is not None else True
        inp = reaction.Inputs(q=f32(q), fire=jnp.asarray(fire), rising=jnp.asarray(fire and not prev_fire),
                              new_contact=jnp.asarray(k == 0), contact_present=jnp.asarray(present),
                              hit_pos_m=f32(pos), hit_vel_m_s=f32(HIT_VEL), hit_normal=f32([0, 0, 1]),
                              det_pad=jnp.asarray(3 if fire else -1), det_frame_vel_m_s=f32(frame_vel),
                              task_speed_m_s=f32(0.35))
        rs, _ = upd(rs, inp, ReactionParams(kind=jnp.asarray(kind)))
        modes.append(int(rs.mode))
    return rs, modes


def test_stop_holds_while_firing_and_resumes():
    fire = [True] * 5 + [False] * 3
    rs, modes = _reaction_run(Reaction.STOP, fire, [np.zeros(6)] * len(fire))
    assert modes == [Mode.STOPPED] * 5 + [Mode.TASK] * 3
    np.testing.assert_allclose(rs.u_avoid, [0.6, 0.0, 0.8], atol=1e-6)  # the pad's direction at impact
    assert float(rs.speed_m_s) == pytest.approx(0.5)


def test_paper_compat_stop_holds_one_second_after_the_detection():
    pc = SimConfig(paper_compat=True)
    n_hold = round(D.PAPER_STOP_HOLD_S / CFG.dt_s)  # 100 ticks
    fire = [True] * 5 + [False] * n_hold
    _, modes = _reaction_run(Reaction.STOP, fire, [np.zeros(6)] * len(fire), pc)
    assert modes[:n_hold] == [Mode.STOPPED] * n_hold and modes[n_hold:] == [Mode.TASK] * 5
    # firing longer than the hold: it resumes when the firing ends, as in the default mode
    fire = [True] * (n_hold + 20) + [False] * 3
    _, modes = _reaction_run(Reaction.STOP, fire, [np.zeros(6)] * len(fire), pc)
    assert modes[-4:] == [Mode.STOPPED] + [Mode.TASK] * 3


def test_paper_compat_avoid_takes_the_detected_pads_frame_and_the_task_speed():
    pc = SimConfig(paper_compat=True)
    fire = [False, True, True] + [False] * 4
    q = [np.zeros(6), np.full(6, 0.1)] + [np.full(6, 0.3)] * 4 + [np.full(6, 0.14)]
    rs, modes = _reaction_run(Reaction.AVOID, fire, q, pc)
    np.testing.assert_allclose(rs.u_avoid, [0.0, 0.6, 0.8], atol=1e-6)  # the frame's, not the contact point's
    assert float(rs.speed_m_s) == pytest.approx(0.35) and int(rs.pad) == 3
    np.testing.assert_allclose(rs.q_impact, 0.1)  # at the detection, not at the contact
    # the return ends on the joint tolerance alone (the pad is behind p_impact along u all along)
    assert modes == [Mode.TASK] + [Mode.AVOID_AWAY] * 2 + [Mode.AVOID_RETURN] * 3 + [Mode.TASK]
    # a pad frame at rest gives no direction: it holds still instead of dividing by zero
    rs, _ = _reaction_run(Reaction.AVOID, fire, q, pc, frame_vel=(0.0, 0.0, 0.0))
    assert np.all(np.isfinite(rs.u_avoid)) and float(jnp.linalg.norm(rs.u_avoid)) == 0.0


@pytest.mark.parametrize("n_joints", [2, 3, 6])
def test_paper_compat_avoid_command_is_the_chains_pseudo_inverse(n_joints, rng):
    """AWAY: q = pinv(J_chain) (-u s, 0); RETURN: pinv(J_chain) (+u v_max / 2, 0); the joints
    beyond the chain at 0 (the authors' move_velocity)."""
    jacp, jacr = rng.normal(size=(3, 6)), rng.normal(size=(3, 6))
    jacp[:, n_joints:] = jacr[:, n_joints:] = 0.0  # a pad does not move with the joints after it
    u = np.array([0.0, 0.6, 0.8])
    fast = SimConfig(paper_compat=True, max_joint_accel_rad_s2=1e9)

    def expected(v):
        j = np.vstack([jacp, jacr])[:, :n_joints]
        qd = np.zeros(6)
        qd[:n_joints] = np.linalg.pinv(j) @ np.concatenate([v, np.zeros(3)])
        return qd

    for mode, v in ((Mode.AVOID_AWAY, -u * 0.02), (Mode.AVOID_RETURN, u * 0.5 * 0.04)):
        rs = dataclasses.replace(reaction.init(np.zeros(6)), mode=jnp.asarray(mode, jnp.int32), u_avoid=f32(u),
                                 speed_m_s=f32(0.02))
        with jax.enable_x64(True):
            f64 = lambda x: jnp.asarray(x, jnp.float64)
            rs64 = dataclasses.replace(rs, u_avoid=f64(u), speed_m_s=f64(0.02))
            qd = reaction.command(rs64, f64(np.zeros(3)), f64(np.eye(6)), f64(jacp), f64(np.zeros(6)),
                                  system.build(fast),
                                  (f64(jacp), f64(jacr), jnp.asarray(n_joints), f64(0.04)))
            np.testing.assert_allclose(qd, expected(v), rtol=1e-9, atol=1e-12)
        qd32 = reaction.command(rs, f32(np.zeros(3)), f32(np.eye(6)), f32(jacp), f32(np.zeros(6)), system.build(fast),
                                (f32(jacp), f32(jacr), jnp.asarray(n_joints), f32(0.04)))
        np.testing.assert_allclose(qd32, expected(v), rtol=1e-3, atol=1e-5)  # float32, the rollout path


def test_avoid_moves_away_returns_then_resumes():
    away = np.full(6, 0.2)
    fire = [True] * 4 + [False] * 6
    q = [np.zeros(6)] + [away] * 6 + [np.full(6, 0.01)] * 3  # back within 0.05 rad at tick 7
    rs, modes = _reaction_run(Reaction.AVOID, fire, q)
    assert modes[:4] == [Mode.AVOID_AWAY] * 4
    assert modes[4:7] == [Mode.AVOID_RETURN] * 3
    assert modes[7:] == [Mode.TASK] * 3


def test_avoid_return_ends_on_its_timeout():
    cfg = SimConfig(return_timeout_s=0.1)
    fire = [True] * 2 + [False] * 30
    far = [np.zeros(6)] + [np.full(6, 0.5)] * 61  # never back within the tolerance
    rs, modes = _reaction_run(Reaction.AVOID, fire, far, cfg)
    # away for 2 ticks (0.02 s): the timeout is max(0.1, 2 * 0.02 + 0.5) = 0.54 s, longer than 30 ticks
    assert modes[-1] == Mode.AVOID_RETURN
    fire = [True] * 2 + [False] * 60
    rs, modes = _reaction_run(Reaction.AVOID, fire, far, cfg)
    first_task = modes.index(Mode.TASK)
    # return_time counts from the first return tick; the switch comes when it exceeds 0.54 s
    assert first_task == 2 + 56, modes


def test_avoid_return_ends_back_at_the_impact_point():
    u = HIT_VEL / 0.5
    fire = [True] * 3 + [False] * 5
    far = [np.zeros(6)] + [np.full(6, 0.3)] * 7  # joints never within the 0.05 rad tolerance
    # the rate limit kept the arm from reversing: the pad is 2 cm beyond its impact point, and a
    # return along +u would only drive it further out; the return ends on its first tick
    pos = [np.zeros(3)] + [0.02 * u] * 7
    _, modes = _reaction_run(Reaction.AVOID, fire, far, pos_seq=pos)
    assert modes == [Mode.AVOID_AWAY] * 3 + [Mode.AVOID_RETURN] + [Mode.TASK] * 4
    # behind the impact point it returns until it is back there
    pos = [np.zeros(3)] + [-0.02 * u] * 5 + [-0.001 * u, 0.0005 * u]
    _, modes = _reaction_run(Reaction.AVOID, fire, far, pos_seq=pos)
    assert modes == [Mode.AVOID_AWAY] * 3 + [Mode.AVOID_RETURN] * 4 + [Mode.TASK]
    # sideways of the impact point (u . offset = 0) counts as back too
    pos = [np.zeros(3)] + [-0.02 * u] * 4 + [np.array([0.0, 0.03, 0.0])] * 3
    _, modes = _reaction_run(Reaction.AVOID, fire, far, pos_seq=pos)
    assert modes == [Mode.AVOID_AWAY] * 3 + [Mode.AVOID_RETURN] * 2 + [Mode.TASK] * 3


def test_avoid_detection_without_the_body_part_holds_still():
    # contact and its detection on ticks 0-2; the body part is gone (withdrawn) when a noise sample
    # fires again on tick 10, the arm far from the first impact configuration and point
    fire = [True] * 3 + [False] * 7 + [True] * 3 + [False] * 3
    q = [np.zeros(6)] * 10 + [np.full(6, 0.5)] * 6
    pos = [np.zeros(3)] + [-0.05 * HIT_VEL / 0.5] * 9 + [np.array([0.0, 0.7, 0.0])] * 6
    present = [True] * 5 + [False] * 11
    rs, modes = _reaction_run(Reaction.AVOID, fire, q, pos_seq=pos, present_seq=present)
    assert modes[10:13] == [Mode.AVOID_AWAY] * 3
    np.testing.assert_allclose(rs.u_avoid, 0.0)  # no direction: not the old contact's
    np.testing.assert_allclose(rs.q_impact, 0.5)  # nothing to return to but where it was
    np.testing.assert_allclose(rs.p_impact, [0.0, 0.7, 0.0])
    assert modes[13:] == [Mode.AVOID_RETURN] + [Mode.TASK] * 2
    assert float(rs.speed_m_s) == pytest.approx(0.5)  # the impact speed is kept for the metrics
    away = dataclasses.replace(rs, mode=jnp.asarray(Mode.AVOID_AWAY, jnp.int32))
    qd = reaction.command(away, f32([0.5, 0, 0]), f32(np.eye(6)), f32(np.eye(3, 6)), f32(np.zeros(6)),
                          system.build(SimConfig(max_joint_accel_rad_s2=1e6)))
    np.testing.assert_allclose(qd, 0.0)  # holds still, like STOP
    # the same detection while the body part is there (a second edge of the same contact) keeps
    # the contact's direction and impact configuration
    rs, _ = _reaction_run(Reaction.AVOID, fire, q, pos_seq=pos)
    np.testing.assert_allclose(rs.u_avoid, [0.6, 0.0, 0.8], atol=1e-6)
    np.testing.assert_allclose(rs.q_impact, 0.0)


def test_avoid_command_moves_the_pad_back_along_its_impact_direction():
    rs = dataclasses.replace(reaction.init(np.zeros(6)), mode=jnp.asarray(Mode.AVOID_AWAY, jnp.int32),
                             u_avoid=f32([0, 0, 1]), speed_m_s=f32(0.3))
    jac = f32(np.eye(3, 6))  # the pad moves with joints 0-2 along x, y, z
    fast = SimConfig(max_joint_accel_rad_s2=1e6)
    cmd = lambda rs, cfg: reaction.command(rs, f32([0.5, 0, 0]), f32(np.eye(6)), jac, f32(np.zeros(6)),
                                           system.build(cfg))
    qd = cmd(rs, fast)
    np.testing.assert_allclose(qd, [0, 0, -0.3, 0, 0, 0], atol=1e-4)
    rs = dataclasses.replace(rs, mode=jnp.asarray(Mode.AVOID_RETURN, jnp.int32))
    qd = cmd(rs, fast)
    np.testing.assert_allclose(qd, [0, 0, 0.15, 0, 0, 0], atol=1e-4)  # back at half the speed
    # the acceleration limit: 10 rad/s^2 x 10 ms = 0.1 rad/s per tick at most
    qd = cmd(rs, CFG)
    assert float(jnp.max(jnp.abs(qd))) == pytest.approx(0.1, rel=1e-5)


# ----------------------------------------------------------------------------- detection
SKIN = SkinParams(level_fractions=f32(D.LEVEL_FRACTIONS), pressure_range_n=f32(80.0), pressure_tau_s=f32(0.01),
                  noise_std=f32(0.0), seed=jnp.asarray(7, jnp.uint32), model=jnp.asarray(0))


def _detect(forces_n, levels, skin=SKIN, n_pads=2, first_sample=True):
    upd = _jit(detection.update)
    ds = detection.init(n_pads)
    out = []
    for k, f in enumerate(forces_n):
        t_old, t = k * CFG.dt_s, (k + 1) * CFG.dt_s
        inp = detection.Inputs(f32(f), jnp.asarray(levels, jnp.int32), jnp.asarray(k), f32(t),
                               crossed(f32(t_old), f32(t), CFG.skin_hz) | (first_sample & (k == 0)),
                               jnp.full(n_pads, 1.0, jnp.float32))
        ds, ev = upd(ds, inp, skin)
        out.append((ds, ev))
    return out


def test_pneumatic_lag_is_first_order():
    out = _detect([[40.0, 0.0]] * 5, [2, 2])
    # a 0.5 compression step through a 10 ms lag sampled every 10 ms: 0.5 (1 - e^-k)
    p = np.array([float(ds.pressure[0]) for ds, _ in out])
    np.testing.assert_allclose(p, 0.5 * (1 - np.exp(-np.arange(1, 6))), rtol=1e-5)
    assert float(out[0][0].pressure[1]) == 0.0


def test_pressure_saturates_at_the_range():
    out = _detect([[800.0, 0.0]] * 20, [2, 2])
    assert float(out[-1][0].pressure[0]) == pytest.approx(1.0, abs=1e-6)


def test_readout_is_sampled_at_30_hz():
    skin = SkinParams(**{**SKIN.__dict__, "noise_std": f32(0.01)})
    out = _detect([[40.0, 40.0]] * 100, [2, 2], skin, first_sample=False)  # one second at 100 Hz
    samples = np.array([np.zeros(2)] + [np.asarray(ds.sample) for ds, _ in out])
    new_sample = np.any(samples[1:] != samples[:-1], axis=1)
    assert int(new_sample.sum()) == 30
    assert np.nonzero(new_sample)[0][0] == 3  # the first period ends at 33 ms, inside tick 4
    assert np.all(samples >= 0) and np.all(samples <= 1)


@pytest.mark.parametrize("level, fires_at_n", [(0, 4.1), (1, 60.1), (2, 76.1)])
def test_each_level_fires_above_its_fraction(level, fires_at_n):
    below = _detect([[fires_at_n - 0.3, 0.0]] * 30, [level, 0])
    above = _detect([[fires_at_n, 0.0]] * 30, [level, 0])
    assert not any(bool(ev.fire) for _, ev in below)
    ev = [bool(ev.fire) for _, ev in above]
    assert ev[-1] and sum(bool(e.rising) for _, e in above) == 1
    assert int(above[-1][0].n_detections) == 1 and bool(above[-1][0].detected)


def test_first_detection_time_is_the_first_rising_edge():
    # fires, falls silent, fires again: two detections, and the time kept is the first one's
    forces = [[10.0, 0.0]] * 6 + [[0.0, 0.0]] * 20 + [[10.0, 0.0]] * 10
    out = _detect(forces, [0, 0])
    rising = [k for k, (_, ev) in enumerate(out) if bool(ev.rising)]
    assert len(rising) == 2 and int(out[-1][0].n_detections) == 2
    first = (rising[0] + 1) * CFG.dt_s  # the end of the tick it began in
    assert float(out[-1][0].first_t_s) == pytest.approx(first, abs=1e-6)
    assert float(out[rising[1]][0].first_t_s) == pytest.approx(first, abs=1e-6)


# ----------------------------------------------------------------------------- contact
def _sens(pads, force, defl=0.0, onset=0.01):
    return TickSensors(f32(pads), f32(force), f32(force * 0.01), f32(defl), f32(onset), f32([0, 0, -5]))


def test_contact_bookkeeping():
    upd = _jit(contact.update)
    cs = contact.init()
    seq = [(0.0, [0, 0, 0]), (50.0, [1, 9, 3]), (20.0, [0, 20, 0]), (0.0, [0, 0, 0]), (30.0, [30, 0, 0])]
    news = []
    for k, (f, pads) in enumerate(seq):
        cs, ev = upd(cs, contact.Inputs(_sens(pads, f, onset=0.004), jnp.asarray(True), f32(k * 0.01),
                                        f32((k + 1) * 0.01)), None)
        news.append(bool(ev.new))
    assert news == [False, True, False, False, False]  # one first contact, never a second
    assert int(cs.pad) == 1  # the pad with the largest force at first contact
    assert float(cs.first_t_s) == pytest.approx(0.014)
    assert bool(cs.ended) and float(cs.end_t_s) == pytest.approx(0.04)
    # a body part that is not present makes no contact
    cs2, ev = upd(contact.init(), contact.Inputs(_sens([0, 9, 0], 50.0), jnp.asarray(False), f32(0), f32(0.01)), None)
    assert not bool(ev.new) and int(cs2.pad) == -1


# ----------------------------------------------------------------------------- human
def test_ahead_distance_clears_the_capsule(rng):
    for _ in range(200):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        h, c = rng.uniform(0.01, 0.1), rng.uniform(0.03, 0.1)
        s = float(human.ahead_distance_m(f32(u), f32(a), f32(h), f32(c)))
        p = s * u  # sphere centre; distance to the capsule's segment must be the clearance
        t = np.clip(p @ a, -h, h)
        assert np.linalg.norm(p - t * a) == pytest.approx(c, rel=1e-4)


def test_quat_x_to_rotates_x_onto_n(rng):
    import mujoco

    for n in [rng.normal(size=3) for _ in range(20)] + [np.array([-1.0, 0, 0])]:
        n = n / np.linalg.norm(n)
        q = np.asarray(human.quat_x_to(f32(n)), np.float64)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
        np.testing.assert_allclose(mat.reshape(3, 3)[:, 0], n, atol=1e-5)


class _Meta:
    pad_body_part = np.array([0, 1, 1, 2])
    pad_half_length_m = np.array([0.05, 0.05, 0.05, 0.05])
    pad_radius_m = 0.03
    human_radius_m = 0.04


def _kin4():
    from skinjax.kinematics import Kinematics

    P = 4
    normals = f32([[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 1, 0]])
    z = lambda *s: jnp.zeros(s, jnp.float32)
    return Kinematics(q=z(6), qd=z(6), tcp_pos=z(3), tcp_jac=z(6, 6), pad_pos=f32(np.arange(P * 3).reshape(P, 3)),
                      pad_jacp=z(P, 3, 6), pad_normal=normals, pad_axis=f32([[0, 0, 1]] * P),
                      pad_frame_pos=z(P, 3), pad_frame_jacp=z(P, 3, 6), mass_matrix=z(6, 6),
                      body_jacp=z(7, 3, 6), body_jacr=z(7, 3, 6), body_inertia=z(7, 3, 3))


HP = HumanParams(phase=jnp.asarray(0), body_part=jnp.asarray(1), mass_kg=f32(5.6), stiffness_n_m=f32(75e3),
                 pad_stiffness_n_m=f32(25e3), trigger_progress=f32(0.5), trigger_delay_s=f32(0.3),
                 lifetime_s=f32(np.inf), force_limit_n=f32(280.0), contact_type=jnp.asarray(0),
                 spawn_pad=jnp.asarray(-1), approach_rad=f32(0.0))


def _human_tick(hs, t, progress, hp=HP, mode=Mode.TASK, ended=False, end_t=np.nan, phase=0, phase_t=0.0, cfg=CFG):
    kin = _kin4()
    vel = f32([[0, 0, 0], [0, 0.5, 0], [0.5, 0, 0], [0, 0, 0]])
    inp = human.Inputs(f32(t), kin, vel, jnp.asarray(phase), f32(progress), f32([0, 1, 0]),
                       jnp.asarray(mode, jnp.int32), jnp.asarray(False), jnp.asarray(ended), f32(end_t), f32(phase_t))
    stub = types.SimpleNamespace(cfg=cfg, meta=_Meta, variant=cfg.variant)  # the System fields it reads
    return human.update(hs, inp, hp, stub)[0]


def test_paper_compat_spawns_a_fixed_time_after_the_phase_began():
    pc = SimConfig(paper_compat=True)
    # progress is ignored; the phase's clock decides (trigger_delay_s = 0.3 s)
    assert not bool(_human_tick(human.init(), 1.0, 0.9, phase_t=0.29, cfg=pc).spawned)
    assert bool(_human_tick(human.init(), 1.0, 0.1, phase_t=0.30, cfg=pc).spawned)
    assert not bool(_human_tick(human.init(), 1.0, 0.9, phase_t=0.31, phase=1, cfg=pc).spawned)  # other phase
    # and the default mode ignores the clock
    assert not bool(_human_tick(human.init(), 1.0, 0.1, phase_t=5.0).spawned)


def test_spawn_ahead_of_the_chosen_pad_and_withdraw_after_release():
    hs = human.init()
    hs = _human_tick(hs, 0.10, 0.49)
    assert int(hs.cmd) == HumanCmd.NONE and not bool(hs.spawned)
    hs = _human_tick(hs, 0.11, 0.50, mode=Mode.STOPPED)
    assert not bool(hs.spawned)  # never during a reaction
    hs = _human_tick(hs, 0.12, 0.51)
    # the lower-arm pad moving like the TCP (+y; the TCP at rest here: the task's direction), not
    # pad 2 whose normal faces +y but which moves along +x
    assert int(hs.cmd) == HumanCmd.SPAWN and int(hs.target_pad) == 1
    # ahead of pad 1 along its velocity (+y): clearance 0.072 m from its side
    np.testing.assert_allclose(hs.pose[:3], np.array([3, 4, 5]) + [0, 0.072, 0], atol=1e-6)
    hs = _human_tick(hs, 0.13, 0.6)
    assert int(hs.cmd) == HumanCmd.NONE
    hs = _human_tick(hs, 0.20, 0.7, ended=True, end_t=0.16)
    assert int(hs.cmd) == HumanCmd.NONE  # 40 ms after the contact ended
    hs = _human_tick(hs, 0.21, 0.7, ended=True, end_t=0.16)
    assert int(hs.cmd) == HumanCmd.PARK and bool(hs.removed)
    hs = _human_tick(hs, 0.22, 0.7, ended=True, end_t=0.16)
    assert int(hs.cmd) == HumanCmd.NONE  # parked once


def test_target_pad_is_the_paper_rule_velocity_cosine_with_the_tcp_faster_on_a_tie():
    kin = _kin4()
    kin = dataclasses.replace(kin, qd=f32([1, 0, 0, 0, 0, 0]), tcp_jac=jnp.zeros((6, 6)).at[0, 0].set(1.0))  # TCP +x
    part = jnp.asarray(1)
    vel = f32([[0, 0, 0], [0.3, 0.3, 0], [0.2, 0, 0], [0, 0, 0]])
    assert int(human.target_pad(kin, _Meta, part, vel, f32([0, 1, 0]))) == 2  # cosine 1 beats 0.71
    vel = f32([[0, 0, 0], [0.5, 1e-4, 0], [0.2, 0, 0], [0, 0, 0]])
    assert int(human.target_pad(kin, _Meta, part, vel, f32([0, 1, 0]))) == 1  # a near-tie: the faster pad
    rest = f32(np.zeros((4, 3)))
    assert int(human.target_pad(kin, _Meta, part, rest, f32([0, 1, 0]))) == 2  # part at rest: normal facing +y
    assert int(human.target_pad(kin, _Meta, jnp.asarray(2), vel, f32([0, 1, 0]))) == 3  # only the part's pads


def test_a_forced_spawn_pad_overrides_the_rule_and_the_approach_tilts_the_spawn():
    # pad 2 instead of the rule's pad 1 (the same part), ahead of it along its motion (+x)
    hp = HumanParams(**{**HP.__dict__, "spawn_pad": jnp.asarray(2)})
    hs = _human_tick(human.init(), 0.12, 0.51, hp)
    assert int(hs.cmd) == HumanCmd.SPAWN and int(hs.target_pad) == 2
    head_on = np.asarray(hs.pose[:3]) - np.asarray(_kin4().pad_pos[2])
    assert abs(np.arccos(head_on[0] / np.linalg.norm(head_on))) < 1e-6
    # 40 deg: the line to the body part leaves the motion by 40 deg, across the pad's axis
    for deg in (20.0, 40.0, 60.0):
        hp_a = HumanParams(**{**hp.__dict__, "approach_rad": f32(np.deg2rad(deg))})
        d = np.asarray(_human_tick(human.init(), 0.12, 0.51, hp_a).pose[:3]) - np.asarray(_kin4().pad_pos[2])
        u = d / np.linalg.norm(d)
        assert np.degrees(np.arccos(u[0])) == pytest.approx(deg, abs=1e-3)
        assert abs(u @ np.asarray(_kin4().pad_axis[2])) < 1e-6  # in the plane across the capsule
        assert u @ np.asarray(_kin4().pad_normal[2]) >= -1e-6  # towards the pad's outward side


def test_stop_lifetime_withdraws_the_body_part():
    hp = HumanParams(**{**HP.__dict__, "lifetime_s": f32(1.0)})
    hs = _human_tick(human.init(), 0.5, 0.6, hp)
    assert bool(hs.spawned)
    assert int(_human_tick(hs, 1.5, 0.6, hp).cmd) == HumanCmd.NONE
    assert int(_human_tick(hs, 1.51, 0.6, hp).cmd) == HumanCmd.PARK


def test_no_disturbance_never_spawns():
    hp = HumanParams(**{**HP.__dict__, "phase": jnp.asarray(-1)})
    assert not bool(_human_tick(human.init(), 0.5, 0.9, hp, phase=-1).spawned)


# ----------------------------------------------------------------------------- task
def test_task_advances_only_at_the_end_of_a_phase_and_only_in_task_mode():
    ts = task.init(np.zeros(3), SYS)
    np.testing.assert_allclose(ts.target_m, [0, 0.6, 0])
    tp = TaskParams(v_max_m_s=f32(0.5))
    ts1, ev = task.update(ts, task.Inputs(f32([0, 0.59, 0]), jnp.asarray(Mode.TASK)), tp, SYS)
    assert int(ts1.phase) == 0 and float(ev.progress) == pytest.approx(0.59 / 0.6, rel=1e-5)
    np.testing.assert_allclose(ev.v_task_m_s, [0, 0.0625, 0], atol=1e-6)  # 0.5 m/s x 12.5 x 0.01 m
    ts2, _ = task.update(ts, task.Inputs(f32([0, 0.595, 0]), jnp.asarray(Mode.STOPPED)), tp, SYS)
    assert int(ts2.phase) == 0
    ts3, ev = task.update(ts, task.Inputs(f32([0.01, 0.595, 0]), jnp.asarray(Mode.TASK)), tp, SYS)
    assert int(ts3.phase) == 1
    np.testing.assert_allclose(ts3.target_m, [0.01, 0.595, -0.35], atol=1e-6)  # from where phase 0 ended
    assert not bool(ev.done)


def test_paper_compat_targets_are_absolute_and_have_no_cross_track_term():
    pc = SimConfig(paper_compat=True)
    tp = TaskParams(v_max_m_s=f32(0.5))
    ts = task.init(np.zeros(3), SYS)
    ts1, ev = task.update(ts, task.Inputs(f32([0.01, 0.595, 0]), jnp.asarray(Mode.TASK)), tp, system.build(pc))
    assert int(ts1.phase) == 1 and float(ev.phase_time_s) == 0.0
    np.testing.assert_allclose(ts1.target_m, [0, 0.6, -0.35], atol=1e-6)  # the start pose's end point + offset
    # 1 cm off the line: the command stays along -z only (the default mode would pull it back)
    ts2, ev = task.update(ts1, task.Inputs(f32([0.01, 0.6, -0.1]), jnp.asarray(Mode.STOPPED)), tp, system.build(pc))
    np.testing.assert_allclose(ev.v_task_m_s, [0, 0, -0.5], atol=1e-6)
    assert float(ev.phase_time_s) == pytest.approx(CFG.dt_s)  # the phase's clock runs during reactions too
    _, ev = task.update(ts1, task.Inputs(f32([0.01, 0.6, -0.1]), jnp.asarray(Mode.TASK)), tp, SYS)
    np.testing.assert_allclose(ev.v_task_m_s, [-0.05, 0, -0.5], atol=1e-6)


def test_task_stall_guard():
    tp = TaskParams(v_max_m_s=f32(0.5))
    upd = _jit(task.update)

    def run(tcp_y, modes):
        ts, stalled = task.init(np.zeros(3), SYS), []
        for y, mode in zip(tcp_y, modes):
            ts, ev = upd(ts, task.Inputs(f32([0.0, y, 0.0]), jnp.asarray(mode)), tp)
            stalled.append(bool(ev.stalled))
        return stalled

    n = round(task.STALL_TIME_S / CFG.dt_s)  # 200 ticks
    # stuck 10 cm short of the target: stalled after 2 s doing the task
    stalled = run([0.5] * (n + 5), [Mode.TASK] * (n + 5))
    assert stalled.index(True) == n and all(stalled[n:])
    # creeping at 4 mm/s (1 cm in 2.5 s) is a stall too
    stalled = run(list(0.3 + 0.00004 * np.arange(n + 60)), [Mode.TASK] * (n + 60))
    assert any(stalled)
    # moving at 1 cm per second is progress
    assert not any(run(list(0.01 + 0.0001 * np.arange(3 * n)), [Mode.TASK] * (3 * n)))
    # time spent reacting (held by STOP) does not count, and the clock restarts when the task resumes
    modes = [Mode.TASK] * (n // 2) + [Mode.STOPPED] * (2 * n) + [Mode.TASK] * (n - 1)
    assert not any(run([0.5] * len(modes), modes))
    assert run([0.5] * (len(modes) + 1), modes + [Mode.TASK])[-1]


def test_cross_track_term_brings_the_tcp_back_to_the_line():
    v, remaining = task.task_velocity(f32([0.02, 0.3, 0.0]), f32([0, 0.6, 0]), f32([0, 1, 0]), f32(0.5),
                                      OURS.cross_track_gain_1_s)
    np.testing.assert_allclose(v, [-0.1, 0.5, 0], atol=1e-6)
    assert float(remaining) == pytest.approx(0.3)


# ----------------------------------------------------------------------------- metrics
def _results(**over):
    """``metrics.results`` on a hand-made batched state of 1 rollout."""
    import types

    base = dict(total_time_s=5.0, timed_out=False, nonfinite=False, n_det=1, detected=True, det_t=1.02,
                had_contact=True, contact_t=1.0, peak=300.0, spring=150.0, avoid=0.02, kind=Reaction.AVOID)
    base.update(over)
    a = lambda v: np.asarray([v])
    ms = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], metrics.init(SYS.n_pads))
    ms = ms.__class__(**{**ms.__dict__, "peak_contact_force_n": a(base["peak"]),
                         "peak_spring_force_n": a(base["spring"]),
                         "avoid_distance_m": a(base["avoid"])})
    st = types.SimpleNamespace(
        tick=a(500), total_time_s=a(base["total_time_s"]), timed_out=a(base["timed_out"]),
        nonfinite=a(base["nonfinite"]),
        metrics=ms, detection=types.SimpleNamespace(n_detections=a(base["n_det"]), detected=a(base["detected"]),
                                                    first_t_s=a(base["det_t"])),
        contact=types.SimpleNamespace(had_contact=a(base["had_contact"]), first_t_s=a(base["contact_t"]), pad=a(3)),
        human=types.SimpleNamespace(target_pad=a(3)))
    prm = types.SimpleNamespace(human=types.SimpleNamespace(stiffness_n_m=a(75e3), force_limit_n=a(280.0)),
                                reaction=types.SimpleNamespace(kind=a(base["kind"])))
    return {k: v[0] for k, v in metrics.results(st, prm).items()}


def test_metrics_definitions():
    r = _results()
    assert tuple(r) == metrics.METRIC_COLUMNS
    assert r["reacted"] and r["reaction_time_s"] == pytest.approx(0.02)
    assert r["total_time_s"] == pytest.approx(5.0 + D.DETECTION_PENALTY_S)
    # the limit is judged on the tissue-spring force (what a measuring device reads), not the contact sensor
    assert r["peak_force_n"] == r["peak_spring_force_n"] == pytest.approx(150.0)
    assert r["peak_contact_force_n"] == pytest.approx(300.0)
    assert not r["exceeded_limit"]  # spring 150 N < 280 N although the sensor read 300 N
    assert _results(spring=300.0, peak=100.0)["exceeded_limit"]
    assert r["energy_j"] == pytest.approx(150.0**2 / (2 * 75e3))
    assert r["avoid_distance_m"] == pytest.approx(0.02)
    assert np.isnan(_results(kind=Reaction.STOP)["avoid_distance_m"])


def _metrics_inputs(mode_before, speed_m_s, n_pads=3, **over):
    """``metrics.Inputs`` for one tick of a hand-made rollout: pad 1 hit, no body part present."""
    z = f32(0.0)
    pads = jnp.zeros((n_pads, 3, 6), jnp.float32)
    inp = dict(
        sensors=TickSensors(jnp.zeros(n_pads), z, z, z, f32(CFG.dt_s), f32([0, 0, -5])), live=jnp.asarray(False),
        new_contact=jnp.asarray(False), contact_pad=jnp.asarray(1),
        pads=metrics.policies.PolicyInputs(jnp.zeros((n_pads, 3)), pads, jnp.eye(6), jnp.ones(n_pads),
                                           jnp.zeros(n_pads, jnp.int32), jnp.asarray(False)),
        policy=metrics.policies.policy_params(), levels_before=jnp.zeros(n_pads, jnp.int32),
        force_est_before_n=jnp.zeros(n_pads), mass_est_before_kg=jnp.zeros(n_pads), hit_speed_m_s=f32(speed_m_s),
        mode_before=jnp.asarray(mode_before), dt_s=f32(CFG.dt_s), point_vel_m_s=jnp.zeros((n_pads, 3)),
        point_jacp=pads, mass_matrix=jnp.eye(6), mode_after=jnp.asarray(mode_before), continued=jnp.asarray(False))
    inp.update(over)
    return metrics.Inputs(**inp)


def test_avoid_distance_is_the_hit_pads_travel_while_moving_away():
    # 3 ticks away at 0.4 m/s, 2 at 0.2 m/s, then returning and stopped: 3 x 4 mm + 2 x 2 mm = 16 mm
    import types

    # metrics.update reads the series spring of the row's tissue and pad
    prm = types.SimpleNamespace(human=types.SimpleNamespace(stiffness_n_m=f32(75e3), pad_stiffness_n_m=f32(25e3)))
    ms = metrics.init(3)
    seq = [(Mode.AVOID_AWAY, 0.4)] * 3 + [(Mode.AVOID_AWAY, 0.2)] * 2 + [(Mode.AVOID_RETURN, 0.5),
                                                                       (Mode.STOPPED, 0.5), (Mode.TASK, 0.5)]
    for mode, v in seq:
        ms, _ = metrics.update(ms, _metrics_inputs(mode, v), prm, SYS)
    assert float(ms.avoid_distance_m) == pytest.approx(0.016, abs=1e-7)
    assert int(ms.n_interruptions) == 0  # the mode never changed within one tick (mode_after = mode_before)
    ms, _ = metrics.update(ms, _metrics_inputs(Mode.TASK, 0.5, mode_after=jnp.asarray(Mode.STOPPED)), prm, SYS)
    ms, _ = metrics.update(ms, _metrics_inputs(Mode.STOPPED, 0.0), prm, SYS)  # still stopped: not a new one
    ms, _ = metrics.update(ms, _metrics_inputs(Mode.TASK, 0.5, mode_after=jnp.asarray(Mode.AVOID_AWAY)), prm, SYS)
    assert int(ms.n_interruptions) == 2


def test_reacted_needs_a_detection_after_the_contact():
    r = _results(det_t=0.5)  # detected before the contact began (a false detection)
    assert not r["reacted"] and np.isnan(r["reaction_time_s"])
    # one penalty per run with any detection, however many (the paper's rule)
    assert _results(n_det=2)["total_time_s"] == pytest.approx(5.0 + D.DETECTION_PENALTY_S)
    assert _results(n_det=0, detected=False, det_t=np.nan)["total_time_s"] == pytest.approx(5.0)
    assert not _results(had_contact=False)["reacted"]
    assert not _results(spring=280.0)["exceeded_limit"]


def test_nonfinite_rollouts_get_nan_results():
    r = _results(nonfinite=True)
    for k in ("total_time_s", "task_time_s", "peak_force_n", "peak_contact_force_n", "peak_spring_force_n",
              "impulse_ns", "energy_j"):
        assert np.isnan(r[k]), k


# ----------------------------------------------------------------------------- backends.common
class _SensMeta:
    pad_touch_sensor_adr = np.array([0, 1])
    human_touch_sensor_adr = 2
    spring_sensor_adr = 3
    human_pos_sensor_adr = 4
    human_qpos_adr, human_dof_adr, spring_qpos_adr, spring_dof_adr = 2, 1, 9, 7


def test_sensor_reduction_same_in_numpy_and_jax(rng):
    sd = rng.uniform(0, 3, size=(5, 20, 7))
    sd[1, :, 2] = 0.0  # no contact in rollout 1
    a = common.reduce_sensors(sd, _SensMeta, 5e-4, 1.0)
    b = common.reduce_sensors(jnp.asarray(sd, jnp.float32), _SensMeta, 5e-4, 1.0, xp=jnp)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(y, x, rtol=1e-6)
    first = np.argmax(sd[0, :, 2] > 1.0)
    assert a.contact_onset_s[0] == pytest.approx((first + 1) * 5e-4)
    assert a.contact_onset_s[1] == pytest.approx(20 * 5e-4)
    np.testing.assert_allclose(a.pad_force_max_n, sd[:, :, :2].max(axis=1))
    np.testing.assert_allclose(a.human_pos_m, sd[:, -1, 4:7])  # where the body part is at the tick's end


def test_spawn_and_park_same_in_numpy_and_jax(rng):
    qpos, qvel = rng.normal(size=(3, 10)), rng.normal(size=(3, 8))
    cmd = np.array([HumanCmd.NONE, HumanCmd.SPAWN, HumanCmd.PARK])
    pose = rng.normal(size=(3, 7))
    a = common.apply_human(qpos, qvel, cmd, pose, _SensMeta)
    b = common.apply_human(jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(cmd), jnp.asarray(pose), _SensMeta,
                           xp=jnp)
    np.testing.assert_allclose(b[0], a[0], rtol=1e-6)
    np.testing.assert_allclose(b[1], a[1], rtol=1e-6)
    np.testing.assert_array_equal(a[0][0], qpos[0])  # NONE leaves the state alone
    np.testing.assert_array_equal(a[1][0], qvel[0])
    np.testing.assert_array_equal(a[0][1, 2:9], pose[1])
    np.testing.assert_array_equal(a[0][2, 2:9], common.PARK_QPOS)
    assert a[0][1, 9] == 0.0 and np.all(a[1][1:, 1:8] == 0.0)
    np.testing.assert_array_equal(a[0][1, :2], qpos[1, :2])  # the arm is untouched


def test_unknown_backend_option_is_an_error():
    from skinjax import backends, params as P

    prm = P.to_params(P.grid())
    with pytest.raises(InputError, match="nthread"):
        backends.run(prm, backend="mjx", nthread=2)
    with pytest.raises(InputError, match="backend"):
        backends.run(prm, backend="bullet")
    assert backends.options("mujoco") == ("nthread", "slots", "groups", "progress", "trace", "on_tick", "workers",
                                          "stepping", "coarse_substeps")
    assert backends.options("mjx") == ("impl", "chunk_ticks", "refill", "slots", "devices", "progress", "trace",
                                       "solver_iterations", "ls_iterations", "stepping", "coarse_substeps",
                                       "contact_slots", "table_rows")


# ----------------------------------------------------------------------------- the authors' skin (distance model)
class _NumpyZScore:
    """A direct numpy statement of the authors' detector (airskin_pain/utils.py,
    AirskinFeedbackStandAlone with lag 30, influence 0), one sample at a time."""

    def __init__(self, lag=30, influence=0.0):
        self.lag, self.influence, self.i, self.touched, self.release_t, self.pad = lag, influence, 0, False, None, -1
        self.y = None

    def __call__(self, x, thr, t):
        x = np.asarray(x, np.float64)
        if self.y is None:
            self.y, self.ys = np.tile(x, (self.lag, 1)), np.tile(x, (self.lag, 1))
            self.avg, self.std, self.old, self.sig = x.copy(), np.zeros_like(x), x.copy(), np.zeros(x.shape, bool)
        if self.i >= self.lag:
            self.sig = (x - self.avg) > thr * self.std
        if self.release_t is not None and t - self.release_t > 2.0:
            self.release_t = None
        if self.release_t is None and self.i >= 2 * self.lag and not self.touched and self.sig.any():
            self.touched, self.pad = True, int(np.flatnonzero(self.sig)[0])
        elif self.touched and not self.sig.any():
            self.touched, self.release_t = False, t
        k = self.i % self.lag
        held = self.influence * x + (1 - self.influence) * self.old
        new_y = np.where(self.sig, held, x)
        new_ys = np.where(self.sig, self.ys[k], self.y[k])
        self.old = self.y[k].copy()
        self.y[k], self.ys[k] = new_y, new_ys
        self.avg = self.y.mean(axis=0)
        self.std = np.where(self.sig, self.std, self.ys.std(axis=0))
        self.i += 1


def _pressure_trace():
    """A recorded trace: the distance skin's 30 Hz samples of a paper-compat STOP rollout (+y:hand,
    level 0 everywhere; a touch, the 1 s hold, a release), after 60 noise samples of warm-up, with
    two spikes added in the lockout after the release."""
    from skinjax import backends, params as P, rollout

    prm = P.to_params(P.grid(scenario="+y:hand", policy="uniform", reaction="stop", skin_model="distance"))
    # the first 3 s: the time limit does not change them
    res = backends.run_mujoco(prm, cfg=rollout.SimConfig(paper_compat=True, max_time_s=3.0), trace=True)
    t = res.traces["t_s"][0][:300]  # the first 3 s
    t_old = np.concatenate([[0.0], t[:-1]]).astype(np.float32)
    due = np.asarray(crossed(jnp.asarray(t_old), jnp.asarray(t), CFG.skin_hz))
    x, firing = res.traces["pressure"][0][:300][due], res.traces["firing"][0][:300][due]
    warm = np.asarray(jax.random.uniform(jax.random.PRNGKey(D.ZSCORE_WARMUP_SEED), (60, x.shape[1]),
                                         jnp.float32, -1.0, 1.0))
    return x, t[due], firing, warm


@jax.jit
def _zscore_scan(zs, samples, thr, t_s):
    """The detector over a whole trace in one compiled scan; its state after every sample."""
    def one(zs, xt):
        zs = detection.zscore_sample(zs, xt[0], thr, xt[1])
        return zs, zs

    return jax.lax.scan(one, zs, (samples, t_s))[1]


def test_zscore_detector_equals_a_direct_numpy_implementation():
    x, t, firing, warm = _pressure_trace()
    # the rollout: one touch, reported on pad 10 and held while the pressure stays up, then released
    assert firing.any() and not firing[-1] and np.diff(firing.astype(int)).tolist().count(1) == 1
    # with two spikes in the lockout after the release: no new touch, as in their code
    rel = int(np.flatnonzero(firing)[-1]) + 1
    spiked = x.copy()
    spiked[rel + 5, 3] += 500.0
    spiked[rel + 30, 7] += 500.0
    for trace, check_rollout in ((x, True), (spiked, False)):
        ref = _NumpyZScore()
        thr = np.full(x.shape[1], D.ZSCORE_THRESHOLDS[0])
        t_all = np.concatenate([np.arange(-60, 0) / 30.0, t])
        samples = np.concatenate([warm, trace])
        out = _zscore_scan(detection.zscore_init(samples[0]), f32(samples), f32(thr), f32(t_all))
        out = jax.tree_util.tree_map(np.asarray, out)
        touched = []
        for k, (xk, tk) in enumerate(zip(samples, t_all)):  # the detector's state after each sample
            ref(xk, thr, tk)
            assert bool(out.touched[k]) == ref.touched and int(out.pad[k]) == ref.pad, k
            np.testing.assert_array_equal(out.signals[k], ref.sig, err_msg=str(k))
            np.testing.assert_allclose(out.avg[k], ref.avg, rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(out.std[k], ref.std, rtol=1e-4, atol=1e-4)
            touched.append(ref.touched)
        if check_rollout:  # the stage inside the rollout saw the same reports
            np.testing.assert_array_equal(np.array(touched[60:]), firing)
            assert ref.pad == 10
        else:
            assert not any(touched[60 + rel:])  # the spikes fell in the 2 s lockout


def test_distance_pressure_and_pad_distance():
    axis = f32([[1, 0, 0], [0, 0, 1]])
    d = detection.pad_distance_m(f32([[0, 0, 0], [1, 0, 0]]), axis, f32([0.1, 0.1]), 0.03, f32([0.05, 0.09, 0]), 0.04)
    np.testing.assert_allclose(d, [0.09 - 0.07, np.hypot(0.95, 0.09) - 0.07], atol=1e-6)  # side; the other pad
    p = detection.distance_pressure(f32([0.02, 0.5, 0.01]))
    np.testing.assert_allclose(p, [0.0, 0.0, 200.0], atol=1e-3)  # only the closest pad: (0.03 - 0.01) 1e4
    assert float(detection.distance_pressure(f32([0.05, 0.04]))[0]) == 0.0
