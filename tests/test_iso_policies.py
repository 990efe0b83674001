import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from skinjax import iso, kinematics, policies
from skinjax.kinematics import Kinematics
from skinjax.model.build import START_POSE_RAD


def test_transient_force_hand_computed():
    # v=0.5 m/s, m_H=5.6 kg, k=75 N/mm: mu = m_R m_H / (m_R + m_H); F = v sqrt(k mu)
    for m_r, expected in ((2.0, 166.23), (10.0, 259.44), (40.0, 303.51)):
        assert float(iso.transient_force_n(0.5, m_r, 5.6, 75_000.0)) == pytest.approx(expected, abs=0.05)
    assert float(iso.transient_force_n(0.0, 10.0, 5.6, 75_000.0)) == 0.0
    assert float(iso.transient_force_n(0.5, 0.0, 5.6, 75_000.0)) == 0.0
    assert float(iso.transfer_energy_j(280.0, 75_000.0)) == pytest.approx(280.0**2 / 150_000.0)
    v = float(iso.max_transient_speed_m_s(280.0, 10.0, 5.6, 75_000.0))
    assert float(iso.transient_force_n(v, 10.0, 5.6, 75_000.0)) == pytest.approx(280.0, rel=1e-5)


def test_level_boundaries():
    f = jnp.array([280.0, 279.99, 140.0, 139.99, 0.0, 1e6])
    assert iso.force_to_level(f, 280.0).tolist() == [0, 1, 1, 2, 2, 0]
    assert iso.force_to_level(jnp.array([jnp.nan, jnp.inf, -jnp.inf]), 280.0).tolist() == [0, 0, 0]
    # configurable limit, per pad
    assert iso.force_to_level(jnp.array([100.0, 100.0]), jnp.array([100.0, 300.0])).tolist() == [0, 2]


def test_body_region_table():
    t = iso.body_region_table()
    assert len(t) == 12
    hand = iso.body_region("hand_fingers")
    assert hand.stiffness_n_m == 75_000.0 and hand.transient_force_limit_n == 280.0
    assert iso.body_region("face").transient_force_limit_n == 0.0
    with pytest.raises(ValueError, match="region"):
        iso.body_region("elbowish")


def fake_kin(qd, meta, vel_scale=1.0):
    """A kinematics record with simple Jacobians: pad i moves along x at qd[0] * scale.

    The URDF pad frame (quirk e) is a different point: it also moves along y at half that
    rate, so its speed is sqrt(1.25) times the pad point's and a mix-up shows.
    """
    P = meta.n_pads
    jacp = np.zeros((P, 3, 6))
    jacp[:, 0, 0] = vel_scale
    frame_jacp = jacp.copy()
    frame_jacp[:, 1, 0] = 0.5 * vel_scale
    m = np.diag([10.0, 10, 5, 1, 1, 0.5])
    return Kinematics(
        q=np.zeros(6), qd=np.asarray(qd, float), tcp_pos=np.zeros(3), tcp_jac=np.eye(6), pad_pos=np.zeros((P, 3)),
        pad_jacp=jacp, pad_normal=np.tile([0, 0, 1.0], (P, 1)), pad_axis=np.tile([1.0, 0, 0], (P, 1)),
        pad_frame_pos=np.zeros((P, 3)), pad_frame_jacp=frame_jacp, mass_matrix=m, body_jacp=np.zeros((7, 3, 6)),
        body_jacr=np.zeros((7, 3, 6)), body_inertia=np.tile(np.eye(3), (7, 1, 1)),
    )


def general_kin(meta, seed=11):
    """Non-diagonal SPD M (condition number 23) and a different random Jacobian per pad; the
    pad frames get other Jacobians again. Seed 11 gives per-pad forces 82..472 N whose nearest
    level boundary (140 or 280 N) is 12.7 % away, so float32 rounding cannot flip a level."""
    r = np.random.default_rng(seed)
    a = r.normal(size=(6, 6))
    mass = a @ a.T + np.diag([2.0, 2, 1, 0.5, 0.5, 0.2])
    jacp = r.normal(size=(meta.n_pads, 3, 6)) * 0.5
    qd = np.array([0.5, -0.3, 0.4, 0.2, -0.6, 0.3])
    kin = fake_kin(qd, meta)
    return dataclasses.replace(kin, pad_jacp=jacp, pad_frame_jacp=np.roll(jacp, 1, axis=0), mass_matrix=mass)


def numpy_effective_mass(mass, jacp, vel):
    """1 / (u^T J M^-1 J^T u) in float64 with an explicit inverse (independent of the Cholesky path)."""
    u = vel / np.linalg.norm(vel, axis=-1, keepdims=True)
    a = np.einsum("pij,jk,plk->pil", jacp, np.linalg.inv(mass), jacp)
    return 1.0 / np.einsum("pi,pij,pj->p", u, a, u)


def numpy_levels(force, limit=280.0):
    return np.where(force >= limit, 0, np.where(force >= 0.5 * limit, 1, 2))


def test_effective_mass_policy_on_known_inertia(model):
    _, meta = model
    kin = general_kin(meta)
    out = policies.thresholds(policies.policy_id("effective_mass"), kin, meta, policies.policy_params())
    vel = np.einsum("pij,j->pi", kin.pad_jacp, kin.qd)  # the pad points, not the frames
    speed = np.linalg.norm(vel, axis=-1)
    m_u = numpy_effective_mass(kin.mass_matrix, kin.pad_jacp, vel)
    mu = m_u * 5.6 / (m_u + 5.6)
    force = speed * np.sqrt(75_000.0 * mu)
    # float32 policy vs float64 numpy: measured max relative error 1.1e-7 (speed), 3.2e-7 (mass),
    # 1.9e-7 (force); rtol 1e-5
    np.testing.assert_allclose(np.asarray(out.speed_m_s), speed, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out.effective_mass_kg), m_u, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out.force_n), force, rtol=1e-5)
    # the pads really differ (0.62 .. 4.8 kg), so a policy giving every pad one value fails
    assert m_u.max() / m_u.min() > 5
    expected = [0, 0, 0, 2, 1, 2, 1, 0, 1, 0, 1]
    assert numpy_levels(force).tolist() == expected
    assert np.asarray(out.levels).tolist() == expected


@pytest.mark.parametrize("name", ["link_velocity", "effective_mass"])
def test_fail_safe_defaults(model, name):
    _, meta = model
    pid = policies.policy_id(name)
    pp = policies.policy_params()
    at_rest = policies.thresholds(pid, fake_kin(np.zeros(6), meta), meta, pp)
    assert np.all(np.asarray(at_rest.levels) == 0)  # undefined direction -> most sensitive
    for bad in (np.nan, np.inf):
        out = policies.thresholds(pid, fake_kin([bad, 0, 0, 0, 0, 0], meta), meta, pp)
        assert np.all(np.asarray(out.levels) == 0)
    slow = fake_kin([0.05, 0, 0, 0, 0, 0], meta)
    assert np.all(np.asarray(policies.thresholds(pid, slow, meta, pp).levels) == 2)
    assert np.all(np.asarray(policies.thresholds(pid, slow, meta, pp, stale=True).levels) == 0)


@pytest.mark.parametrize("name", list(policies.POLICIES))
@pytest.mark.parametrize("estimation", [policies.DEFAULT_ESTIMATION, policies.PAPER_COMPAT_ESTIMATION],
                         ids=lambda e: e.name)
def test_fail_safe_guard_on_every_policy(model, name, estimation):
    """The guard in ``policies.evaluate``, not each policy's own check: a non-finite pad velocity
    or a stale state gives that pad level 0 in every policy and mode. BODY_PARTS alone never
    looks at the velocity, so only the guard can put its upper-arm pads (level 1) at 0."""
    _, meta = model
    pid, pp = policies.policy_id(name), policies.policy_params(estimation=estimation)
    inp = policies.make_inputs(fake_kin([0.3, 0, 0, 0, 0, 0], meta), meta, estimation)
    fine = np.asarray(policies.evaluate(pid, inp, pp).levels)
    for bad in (np.nan, np.inf, -np.inf):
        vel = np.asarray(inp.pad_vel_m_s).copy()
        vel[[0, 4], 1] = bad  # pad 0 on the upper arm, pad 4 on the lower arm
        out = np.asarray(policies.evaluate(pid, dataclasses.replace(inp, pad_vel_m_s=vel), pp).levels)
        assert out[[0, 4]].tolist() == [0, 0], bad
        np.testing.assert_array_equal(np.delete(out, [0, 4]), np.delete(fine, [0, 4]))
    stale = np.asarray(policies.evaluate(pid, dataclasses.replace(inp, stale=jnp.asarray(True)), pp).levels)
    assert stale.tolist() == [0] * meta.n_pads
    if name == "body_parts":
        assert fine[0] == 1  # so the 0 above is the guard's


def test_paper_quirks_only_under_paper_compat(model):
    _, meta = model
    pid = policies.policy_id("effective_mass")
    paper = policies.policy_params(estimation=policies.PAPER_COMPAT_ESTIMATION)
    # (c) a pad at rest gets F = 0 -> level 2
    out = policies.thresholds(pid, fake_kin(np.zeros(6), meta), meta, paper)
    assert np.all(np.asarray(out.levels) == 2) and np.all(np.asarray(out.force_n) == 0)
    # (b) an effective mass above the chain's mass becomes 0 -> F = 0 -> level 2
    inp = policies.make_inputs(fake_kin([0.5, 0, 0, 0, 0, 0], meta), meta, policies.DEFAULT_ESTIMATION)
    heavy = policies.PolicyInputs(inp.pad_vel_m_s, inp.pad_jacp, inp.pad_mass_matrix * 100.0, inp.moving_mass_kg,
                                  inp.pad_body_part, inp.stale)
    q_paper = policies.effective_mass(heavy, paper)
    q_default = policies.effective_mass(heavy, policies.policy_params())
    assert np.all(np.asarray(q_paper.levels) == 2) and np.all(np.asarray(q_paper.effective_mass_kg) == 0)
    assert np.all(np.asarray(q_default.effective_mass_kg) == pytest.approx(1000.0, rel=1e-4))
    assert np.all(np.asarray(q_default.levels) == 0)


def test_static_policies(model):
    _, meta = model
    kin = fake_kin([0.5, 0, 0, 0, 0, 0], meta)
    uni = policies.thresholds(policies.policy_id("uniform"), kin, meta, policies.policy_params())
    bp = policies.thresholds(policies.policy_id("body_parts"), kin, meta, policies.policy_params())
    assert np.asarray(uni.levels).tolist() == [0] * 11
    assert np.asarray(bp.levels).tolist() == [1] * 4 + [0] * 7  # default (1, 0, 0)
    # three distinct levels: upper arm, lower arm and hand can each be told apart
    bp3 = policies.thresholds(policies.policy_id("body_parts"), kin, meta,
                              policies.policy_params(body_part_levels=(2, 1, 0)))
    assert np.asarray(bp3.levels).tolist() == [2] * 4 + [1] * 6 + [0]
    with pytest.raises(ValueError, match="policy"):
        policies.policy_id("random")


# Half the moving mass up to each pad, by hand from MASS_SETS_KG["paper"] (shoulder 7.778,
# upper arm 12.93, forearm 3.87, wrist_1 1.96, wrist_2 1.96, wrist_3 0.202) + RG6 1.0 kg:
# upper arm (7.778 + 12.93) / 2 = 10.354; forearm 24.578 / 2 = 12.289; wrist_1 26.538 / 2 = 13.269;
# wrist_2 28.498 / 2 = 14.249; hand (28.498 + 0.202 + 1.25) / 2 = 14.975. Paper quirk (d) adds the
# 4.0 kg base: + 2.0 each.
HALF_MOVING_MASS_KG = [10.354] * 4 + [12.289] * 4 + [13.269, 14.249, 14.975]
HALF_MOVING_MASS_PAPER_KG = [12.354] * 4 + [14.289] * 4 + [15.269, 16.249, 16.975]


def test_link_velocity_uses_half_moving_mass(model):
    _, meta = model
    kin = fake_kin([0.5, 0, 0, 0, 0, 0], meta)
    pid = policies.policy_id("link_velocity")
    out = policies.thresholds(pid, kin, meta, policies.policy_params())
    np.testing.assert_allclose(np.asarray(out.effective_mass_kg), HALF_MOVING_MASS_KG, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(out.speed_m_s), 0.5, rtol=1e-6)
    # F = 0.5 m/s * sqrt(75 N/mm * mu): 261.0 N (upper arm) .. 276.4 N (hand), all level 1
    mu = np.array(HALF_MOVING_MASS_KG) * 5.6 / (np.array(HALF_MOVING_MASS_KG) + 5.6)
    np.testing.assert_allclose(np.asarray(out.force_n), 0.5 * np.sqrt(75_000.0 * mu), rtol=1e-5)
    assert np.asarray(out.levels).tolist() == [1] * 11
    paper = policies.thresholds(pid, kin, meta, policies.policy_params(estimation=policies.PAPER_COMPAT_ESTIMATION))
    np.testing.assert_allclose(np.asarray(paper.effective_mass_kg), HALF_MOVING_MASS_PAPER_KG, rtol=1e-6)
    # quirk (e): the speed is the URDF pad frame's, sqrt(0.5^2 + 0.25^2) = 0.559 m/s, not the pad's 0.5
    np.testing.assert_allclose(np.asarray(paper.speed_m_s), np.hypot(0.5, 0.25), rtol=1e-6)


def test_paper_compat_speed_is_the_pad_frames(model):
    """Quirk (e) on the generic fake: paper-compat mode reads pad_frame_jacp, the default pad_jacp."""
    _, meta = model
    kin = general_kin(meta)
    pid = policies.policy_id("link_velocity")
    frame_speed = np.linalg.norm(np.einsum("pij,j->pi", kin.pad_frame_jacp, kin.qd), axis=-1)
    pad_speed = np.linalg.norm(np.einsum("pij,j->pi", kin.pad_jacp, kin.qd), axis=-1)
    assert np.abs(frame_speed / pad_speed - 1).min() > 0.03  # measured: ratios 0.44 .. 2.9, nearest 0.959
    paper = policies.thresholds(pid, kin, meta, policies.policy_params(estimation=policies.PAPER_COMPAT_ESTIMATION))
    default = policies.thresholds(pid, kin, meta, policies.policy_params())
    np.testing.assert_allclose(np.asarray(paper.speed_m_s), frame_speed, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(default.speed_m_s), pad_speed, rtol=1e-5)


def test_paper_compat_effective_mass_on_the_real_arm(model):
    """Quirks (a), (b), (c), (e) together at a known pose, against float64 numpy: the pad frame's
    velocity and Jacobian, the chain-truncated M, masses above the chain's (with base) set to 0."""
    m, meta = model
    qd = np.array([0.4, 1.2, -1.6, 0.8, 0.6, 0.4])
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = START_POSE_RAD
    d.qvel[meta.joint_dof_adr] = qd
    kin = kinematics.from_mujoco(m, d, meta)
    out = policies.thresholds(policies.policy_id("effective_mass"), kin, meta,
                              policies.policy_params(estimation=policies.PAPER_COMPAT_ESTIMATION))
    v_frame = np.einsum("pij,j->pi", kin.pad_frame_jacp, qd)
    v_pad = np.einsum("pij,j->pi", kin.pad_jacp, qd)
    s_frame, s_pad = np.linalg.norm(v_frame, axis=-1), np.linalg.norm(v_pad, axis=-1)
    # frame and pad point speeds differ by 1.3 % .. 16 % (pad 0's frame is on the shoulder_lift axis: 0)
    assert np.abs(s_frame - s_pad).min() > 0.01 * s_pad.min()
    np.testing.assert_allclose(np.asarray(out.speed_m_s), s_frame, rtol=1e-5, atol=1e-6)
    bm = meta.chain_body_mass_kg
    expected = np.zeros(meta.n_pads)
    for p in range(1, meta.n_pads):  # pad 0 is at rest: quirk (c) below
        n = meta.pad_chain_len[p]
        k = min(n, 6)
        full = sum(bm[b] * kin.body_jacp[b].T @ kin.body_jacp[b]
                   + kin.body_jacr[b].T @ kin.body_inertia[b] @ kin.body_jacr[b]
                   for b in range(n))
        mmat = np.eye(6)
        mmat[:k, :k] = full[:k, :k]
        m_u = numpy_effective_mass(mmat, kin.pad_frame_jacp[p:p + 1], v_frame[p:p + 1])[0]
        expected[p] = 0.0 if m_u > np.cumsum(bm)[n - 1] + meta.base_mass_kg else m_u
    # measured: 2.28 kg (pad 7) .. 14.9 kg (upper arm); float32 vs float64 relative error 2.4e-7
    # (speeds 1.0e-7); rtol 1e-5
    np.testing.assert_allclose(np.asarray(out.effective_mass_kg)[1:], expected[1:], rtol=1e-5)
    assert float(out.force_n[0]) == 0.0  # (c): at rest F = 0 -> level 2
    # pad 3 at 277.3 N (1 % under 280 N) is level 1 here and level 0 without paper_compat; the
    # hand (pad 10, 2.31 kg with the datasheet RG6) is at 287.6 N: level 0
    assert np.asarray(out.levels).tolist() == [2, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0]
