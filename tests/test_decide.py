"""The DECIDE reaction (docs/method.md §15.4): the successor paper's stop-or-continue decision,
its three modes, the rest-speed rule, the state machine, and the estimate on both robots."""
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import skinjax.system
from skinjax import defaults as D, iso
from skinjax.effective_mass import effective_mass_kg
from skinjax.model import load_model
from skinjax.params import grid, to_params
from skinjax.rollout import reaction, thresholds
from skinjax.rollout.types import Mode, Reaction, ReactionParams, SimConfig

f32 = lambda x: jnp.asarray(x, jnp.float32)
LIMIT_N = 280.0


@pytest.mark.parametrize("force_n, speed_m_s, stop", [
    (279.0, 0.5, False),  # under the limit, moving: continue
    (280.0, 0.5, True),  # reaches the limit
    (10.0, 0.01, True),  # at rest (<= 0.01 m/s): always stop
    (10.0, 0.0101, False),
    (np.nan, 0.5, True),  # no estimate (FACTORY: uniform, body_parts) or a non-finite one
    (np.inf, 0.5, True),
    (10.0, np.nan, True),
])
def test_decide_stop(force_n, speed_m_s, stop):
    assert bool(reaction.decide_stop(f32(force_n), f32(speed_m_s), f32(LIMIT_N))) is stop


def _run(decide_stop, fire):
    upd = jax.jit(functools.partial(reaction.update, system=skinjax.system.build(SimConfig())))
    rs = reaction.init(np.zeros(6))
    modes = []
    for k, on in enumerate(fire):
        rising = on and not (fire[k - 1] if k else False)
        inp = reaction.Inputs(q=f32(np.zeros(6)), fire=jnp.asarray(on), rising=jnp.asarray(rising),
                              new_contact=jnp.asarray(k == 0), contact_present=jnp.asarray(True),
                              hit_pos_m=f32(np.zeros(3)), hit_vel_m_s=f32([0.5, 0, 0]), hit_normal=f32([0, 0, 1]),
                              det_pad=jnp.asarray(3 if on else -1), det_frame_vel_m_s=f32(np.zeros(3)),
                              task_speed_m_s=f32(0.5), decide_stop=jnp.asarray(decide_stop[k]))
        rs, _ = upd(rs, inp, ReactionParams(kind=jnp.asarray(Reaction.DECIDE)))
        modes.append(int(rs.mode))
    return modes


def test_decide_state_machine():
    """A stop decision holds STOPPED while the pad fires and resumes after it, like STOP (a later
    tick's "continue" does not take it back); a continue decision leaves the task running until a
    later tick of the same detection judges "stop" (a clamp come to rest), which then holds; a new
    detection is judged anew."""
    fire = [True] * 3 + [False] * 2 + [True] * 3 + [False]
    judged = [True, False, False, False, False, False, True, False, False]
    assert _run(judged, fire) == [Mode.STOPPED] * 3 + [Mode.TASK] * 2 + [Mode.TASK] + [Mode.STOPPED] * 2 + [Mode.TASK]
    judged = [False, False, False, True, True, True, False, False, False]
    assert _run(judged, fire) == [Mode.TASK] * 5 + [Mode.STOPPED] * 3 + [Mode.TASK]


def test_decide_puts_every_pad_at_level_0_and_returns_this_ticks_estimate(model):
    """DECIDE replaces the thresholds: levels are 0 whatever the policy; the fresh estimate is the
    policy's (effective_mass: the Khatib mass along the pad's velocity)."""
    from skinjax import kinematics, policies

    m, meta = model
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = meta.description.start_pose_rad
    d.qvel[meta.joint_dof_adr] = [0.3, 0.2, -0.3, 0.2, 0.1, 0.1]
    kin = kinematics.from_mujoco(m, d, meta)
    pads = policies.make_inputs(jax.tree_util.tree_map(f32, kin), meta)
    inp = thresholds.Inputs(pads, jnp.asarray(True))
    cfg = skinjax.system.build(SimConfig())
    for reaction_name, want_zero in (("stop", False), ("decide", True)):
        p = jax.tree_util.tree_map(lambda x: x[0], to_params(grid(policy="effective_mass", reaction=reaction_name)))
        ts, est = thresholds.update(thresholds.init(meta.n_pads), inp, p, cfg)
        ref = policies.evaluate(p.policy_id, pads, thresholds.policy_for(p, cfg))
        np.testing.assert_array_equal(est.force_n, ref.force_n)
        assert (np.asarray(ts.levels) == 0).all() == want_zero and (np.asarray(ref.levels) > 0).any()


def _iiwa_link_estimates(v_scale):
    """(FIXED MASS, ADAPTIVE MASS) force estimates (N) and the speed (m/s) of the iiwa's link 4
    COM, moving with the start pose's joint velocity scaled by ``v_scale`` (the body part: the
    defaults' hand, 5.6 kg, 75 N/mm)."""
    m, meta = load_model(None, "iiwa14")
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = meta.description.start_pose_rad
    mujoco.mj_forward(m, d)
    qd = v_scale * np.array([0.3, 0.2, -0.1, 0.3, 0.1, 0.1, 0.1])
    jp = np.zeros((3, m.nv))
    body = meta.chain_body_ids[3]
    mujoco.mj_jac(m, d, jp, None, d.xipos[body], body)
    jp = jp[:, meta.joint_dof_adr]
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    mm = full[np.ix_(meta.joint_dof_adr, meta.joint_dof_adr)]
    v = jp @ qd
    speed = float(np.linalg.norm(v))
    fixed = iso.transient_force_n(speed, 0.5 * meta.chain_body_mass_kg[:4].sum(), D.HUMAN_MASS_KG, D.STIFFNESS_N_M)
    m_u = effective_mass_kg(f32(mm), f32(jp), f32(v))
    adaptive = iso.transient_force_n(speed, m_u, D.HUMAN_MASS_KG, D.STIFFNESS_N_M)
    return float(fixed), float(adaptive), speed


def test_modes_decide_differently_on_the_iiwa():
    """On the torque-sensing robot the decision needs only the hit link's point: at a speed between
    the two at which FIXED MASS (half the chain up to link 4: 9.555 kg) and ADAPTIVE MASS (the
    Khatib mass there: 11.3 kg) reach the limit, the mode with the larger estimate stops and
    the other continues; FACTORY (no estimate) stops; a contact at rest stops in every mode."""
    fixed, adaptive, _ = _iiwa_link_estimates(1.0)
    assert adaptive > fixed
    scale = 0.5 * (LIMIT_N / fixed + LIMIT_N / adaptive)  # F is linear in the speed
    fixed, adaptive, speed = _iiwa_link_estimates(scale)
    assert fixed < LIMIT_N < adaptive
    decide = lambda f, s: bool(reaction.decide_stop(f32(f), f32(s), f32(LIMIT_N)))
    assert decide(adaptive, speed) and not decide(fixed, speed) and decide(np.nan, speed)
    assert all(decide(f, D.DECIDE_REST_SPEED_M_S) for f in (fixed, adaptive, 1.0))


def test_interruptions_and_continued_detections_are_counted():
    """``n_interruptions`` counts the reactions that took effect and ``n_continued`` the detections
    DECIDE let pass at their onset (docs/method.md §7): every detection is one or the other (a
    continued one may be stopped later and then is both), STOP and AVOID never continue, FACTORY
    (uniform) always stops, and ADAPTIVE MASS at 0.3 m/s judges every detection on the hand
    "continue" (estimates under 100 N against 280 N), at 1.0 m/s stops once (322 N)."""
    from skinjax.sweeps import runner

    df = grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid", "decide"],
              scenario="-x:hand", v_max_m_s=[0.3, 1.0])
    r = runner.run_frame(df).set_index(["policy", "reaction", "v_max_m_s"]).sort_index()
    assert len(r) == len(df) and (r["n_detections"] > 0).sum() >= 10
    assert (r["n_interruptions"] + r["n_continued"] >= r["n_detections"]).all()
    fixed = r.xs("stop", level="reaction"), r.xs("avoid", level="reaction"), r.loc[("uniform", "decide")]
    for t in fixed:
        np.testing.assert_array_equal(t["n_interruptions"], t["n_detections"])
    assert (r.xs("stop", level="reaction")["n_continued"] == 0).all()
    assert (r.xs("avoid", level="reaction")["n_continued"] == 0).all()
    assert (r.loc[("uniform", "decide"), "n_continued"] == 0).all()
    slow, fast = r.loc[("effective_mass", "decide", 0.3)], r.loc[("effective_mass", "decide", 1.0)]
    assert slow["n_interruptions"] == 0 and slow["n_continued"] >= 1
    assert fast["n_interruptions"] == 1
