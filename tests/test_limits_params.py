"""Controller limits, parameter frames and policy dispatch (no physics)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from skinjax import iso, params as P, policies
from skinjax.model.build import VELOCITY_LIMIT_RAD_S
from skinjax.rollout import rrmc


def test_joint_speed_limit_scales_the_whole_command():
    qd = jnp.asarray([4.188, 1.0, 0.5, 0.0, -0.2, 0.1], jnp.float32)  # joint 0 at twice its 2.094 rad/s
    out = np.asarray(rrmc.limit_joint_speed(qd, VELOCITY_LIMIT_RAD_S))
    np.testing.assert_allclose(out, np.asarray(qd) / 2.0, rtol=1e-6)  # direction kept
    assert np.all(np.abs(out) <= np.asarray(VELOCITY_LIMIT_RAD_S) + 1e-6)
    small = jnp.asarray([0.1] * 6, jnp.float32)
    np.testing.assert_array_equal(rrmc.limit_joint_speed(small, VELOCITY_LIMIT_RAD_S), small)


def test_joint_acceleration_limit():
    prev = jnp.zeros(6, jnp.float32)
    target = jnp.asarray([1.0, -0.5, 0, 0, 0, 0.25], jnp.float32)
    out = np.asarray(rrmc.limit_joint_accel(target, prev, 10.0, 0.01))  # at most 0.1 rad/s per tick
    np.testing.assert_allclose(out, np.asarray(target) * 0.1, rtol=1e-6)
    near = prev + 0.05
    np.testing.assert_allclose(rrmc.limit_joint_accel(near, prev, 10.0, 0.01), near, rtol=1e-6)


def test_rrmc_tcp_follows_a_twist_on_a_regular_jacobian(rng):
    jac = jnp.asarray(rng.normal(size=(6, 6)), jnp.float32)
    v = jnp.asarray([0.01, -0.02, 0.015], jnp.float32)
    qd = rrmc.rrmc_tcp(jac, v, VELOCITY_LIMIT_RAD_S)
    np.testing.assert_allclose(np.asarray(jac) @ np.asarray(qd), [0.01, -0.02, 0.015, 0, 0, 0], atol=1e-4)
    # an arm of fewer than 6 joints tracks the position only: J_p qd = v on a 3-joint Jacobian
    jac3 = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    qd3 = rrmc.rrmc_tcp(jac3, v, (10.0,) * 3, hold_orientation=False)
    np.testing.assert_allclose(np.asarray(jac3)[:3] @ np.asarray(qd3), v, atol=1e-5)


def test_regions_set_stiffness_and_limits():
    df = P.table(P.grid(region=["", "lower_arm_wrist", "chest"]))
    r = iso.BODY_REGIONS
    assert df.stiffness_n_m.tolist() == [75_000.0, r["lower_arm_wrist"].stiffness_n_m, r["chest"].stiffness_n_m]
    assert df.region_force_limit_n.tolist() == [280.0, 320.0, 280.0]
    assert df.force_limit_n.tolist() == [280.0, 320.0, 280.0]
    prm = P.to_params(df)
    np.testing.assert_allclose(prm.human.force_limit_n, [280.0, 320.0, 280.0])
    np.testing.assert_allclose(prm.policy.stiffness_n_m, [75e3, 40e3, 25e3])


def test_a_clamping_row_takes_the_quasi_static_limit_and_a_support():
    from skinjax.contacts import body_fields

    df = P.table(P.grid(region="lower_arm_wrist", contact_type=["transient", "quasi_static"]))
    assert df.region_force_limit_n.tolist() == [320.0, 160.0]  # 2x and 1x the Annex A force
    prm = P.to_params(df)
    assert prm.human.contact_type.tolist() == [0, 1]
    mass, inertia = body_fields(prm.human.mass_kg, prm.human.contact_type)
    assert mass[0] == pytest.approx(prm.human.mass_kg[0]) and mass[1] >= 1e7 and inertia[1] >= 1e5


def test_batched_policy_id_dispatch_equals_static_dispatch():
    rng = np.random.default_rng(1234)  # its own generator: the shared one's state depends on test order
    P_ = 11
    m = rng.normal(size=(6, 6))
    inp = policies.PolicyInputs(
        pad_vel_m_s=jnp.asarray(rng.normal(size=(P_, 3)) * 0.5, jnp.float32),
        pad_jacp=jnp.asarray(rng.normal(size=(P_, 3, 6)), jnp.float32),
        pad_mass_matrix=jnp.asarray(m @ m.T + 6 * np.eye(6), jnp.float32),
        moving_mass_kg=jnp.asarray(np.linspace(8, 30, P_), jnp.float32),
        pad_body_part=jnp.asarray([0] * 4 + [1] * 6 + [2]), stale=jnp.asarray(False))
    pp = policies.policy_params(body_part_levels=(2, 1, 0))
    traced = jax.jit(lambda pid: policies.evaluate(pid, inp, pp))
    for pid in range(len(policies.POLICIES)):
        a, b = policies.evaluate(pid, inp, pp), traced(jnp.asarray(pid))
        np.testing.assert_array_equal(a.levels, b.levels)
        np.testing.assert_allclose(a.force_n, b.force_n, rtol=1e-6)
    # the four policies differ on this input, so a dispatch to the wrong one would show
    levels = {tuple(np.asarray(traced(jnp.asarray(k)).levels)) for k in range(4)}
    assert len(levels) == 4


@pytest.mark.parametrize("kw, field", [
    (dict(v_max_m_s=3.5), "v_max_m_s"), (dict(noise_std=-0.1), "noise_std"), (dict(hand_level=3), "hand_level"),
    (dict(trigger_progress=1.5), "trigger_progress"), (dict(obstacle_lifetime_s=-1.0), "obstacle_lifetime_s"),
    (dict(seed=-1), "seed"), (dict(pressure_tau_s=0.0), "pressure_tau_s"),
    (dict(contact_type="clamped"), "contact_type"),
    (dict(contact_type="quasi_static", scenario="none"), "contact_type"),
    (dict(trigger_delay_s=-0.1), "trigger_delay_s"), (dict(trigger_delay_s=float("inf")), "trigger_delay_s"),
    (dict(skin_model="pneumatic"), "skin_model"),
])
def test_more_invalid_parameters(kw, field):
    from skinjax.errors import InputError

    with pytest.raises(InputError) as e:
        P.to_params(P.grid(**kw))
    assert e.value.field == field


def test_trigger_delay_default_and_skin_model_column():
    """The paper-compat disturbance delay: NaN -> trigger_progress x the phase's length / v_max
    (docs/method.md §3), unjittered; a given value is kept. skin_model maps to SkinModel."""
    prm = P.to_params(P.grid(scenario=["+y:hand", "-z:lower", "-x:upper"], v_max_m_s=0.5, skin_model="distance"))
    np.testing.assert_allclose(prm.human.trigger_delay_s, [0.6, 0.35, 0.75], rtol=1e-6)
    np.testing.assert_array_equal(prm.skin.model, [1, 1, 1])
    prm = P.to_params(P.grid(scenario="+y:hand", trigger_delay_s=1.25, trigger_jitter=0.1, rep=[0, 1]))
    np.testing.assert_allclose(prm.human.trigger_delay_s, [1.25, 1.25])
    np.testing.assert_array_equal(prm.skin.model, [0, 0])

