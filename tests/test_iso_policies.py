import jax.numpy as jnp
import numpy as np
import pytest

from skinjax import iso, policies
from skinjax.kinematics import Kinematics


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
    """A kinematics record with simple Jacobians: pad i moves along x at qd[0] * scale."""
    P = meta.n_pads
    jacp = np.zeros((P, 3, 6))
    jacp[:, 0, 0] = vel_scale
    m = np.diag([10.0, 10, 5, 1, 1, 0.5])
    return Kinematics(
        q=np.zeros(6), qd=np.asarray(qd, float), tcp_pos=np.zeros(3), tcp_jac=np.eye(6), pad_pos=np.zeros((P, 3)),
        pad_jacp=jacp, pad_normal=np.tile([0, 0, 1.0], (P, 1)), pad_axis=np.tile([1.0, 0, 0], (P, 1)),
        pad_frame_pos=np.zeros((P, 3)), pad_frame_jacp=jacp, mass_matrix=m, body_jacp=np.zeros((7, 3, 6)),
        body_jacr=np.zeros((7, 3, 6)), body_inertia=np.tile(np.eye(3), (7, 1, 1)),
    )


def test_effective_mass_policy_on_known_inertia(model):
    _, meta = model
    kin = fake_kin([0.5, 0, 0, 0, 0, 0], meta)
    out = policies.thresholds(policies.policy_id("effective_mass"), kin, meta, policies.policy_params())
    # A = J M^-1 J^T = 1/10 along x: m_u = 10 kg, F = 259.4 N -> level 1
    np.testing.assert_allclose(np.asarray(out.effective_mass_kg), 10.0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out.force_n), 259.44, atol=0.05)
    assert set(np.asarray(out.levels).tolist()) == {1}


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


def test_paper_quirks_only_under_paper_compat(model):
    _, meta = model
    pid = policies.policy_id("effective_mass")
    paper = policies.policy_params(paper_compat=True)
    # (c) a pad at rest gets F = 0 -> level 2
    out = policies.thresholds(pid, fake_kin(np.zeros(6), meta), meta, paper)
    assert np.all(np.asarray(out.levels) == 2) and np.all(np.asarray(out.force_n) == 0)
    # (b) an effective mass above the chain's mass becomes 0 -> F = 0 -> level 2
    inp = policies.make_inputs(fake_kin([0.5, 0, 0, 0, 0, 0], meta), meta, paper_compat=False)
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
    assert np.asarray(bp.levels).tolist() == [1] * 4 + [0] * 7
    with pytest.raises(ValueError, match="policy"):
        policies.policy_id("random")


def test_link_velocity_uses_half_moving_mass(model):
    _, meta = model
    kin = fake_kin([0.5, 0, 0, 0, 0, 0], meta)
    out = policies.thresholds(policies.policy_id("link_velocity"), kin, meta, policies.policy_params())
    cum = np.cumsum(meta.chain_body_mass_kg)[meta.pad_chain_len - 1]
    np.testing.assert_allclose(np.asarray(out.effective_mass_kg), cum / 2, rtol=1e-6)
    paper = policies.thresholds(policies.policy_id("link_velocity"), kin, meta, policies.policy_params(paper_compat=True))
    np.testing.assert_allclose(np.asarray(paper.effective_mass_kg), (cum + meta.base_mass_kg) / 2, rtol=1e-6)
