"""Effective mass and kinematics: MuJoCo C (float64) vs MJX (float32) vs an impulse measurement."""
import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from skinjax import kinematics, policies
from skinjax.effective_mass import chain_mass_matrix, effective_mass_kg


def random_states(n, seed=0):
    r = np.random.default_rng(seed)
    return r.uniform(-np.pi, np.pi, (n, 6)), r.uniform(-1.0, 1.0, (n, 6))


@pytest.fixture(scope="session")
def mjx_kin(model):
    from skinjax._mjx import mjx

    m, meta = model
    mx = mjx().put_model(m)
    d0 = mjx().make_data(m)

    @jax.jit
    def f(qpos, qvel):
        d = d0.replace(qpos=qpos, qvel=qvel)
        return kinematics.from_mjx(mx, kinematics.refresh_mjx(mx, d), meta)

    return f


def c_kin(m, meta, q, qd):
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = q
    d.qvel[meta.joint_dof_adr] = qd
    return kinematics.from_mujoco(m, d, meta), d


def test_mjx_matches_mujoco_c(model, mjx_kin):
    m, meta = model
    qs, qds = random_states(8, seed=1)
    for q, qd in zip(qs, qds):
        kc, d = c_kin(m, meta, q, qd)
        kx = mjx_kin(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
        # float32 tolerances: lengths ~1 m, inertias ~10 kg m^2
        np.testing.assert_allclose(np.asarray(kx.mass_matrix), kc.mass_matrix, atol=2e-4 * np.abs(kc.mass_matrix).max())
        np.testing.assert_allclose(np.asarray(kx.pad_jacp), kc.pad_jacp, atol=2e-5)
        np.testing.assert_allclose(np.asarray(kx.tcp_jac), kc.tcp_jac, atol=2e-5)
        np.testing.assert_allclose(np.asarray(kx.pad_pos), kc.pad_pos, atol=2e-5)
        vel = np.einsum("pij,j->pi", kc.pad_jacp, qd)
        em_c = np.asarray(effective_mass_kg(jnp.asarray(kc.mass_matrix), jnp.asarray(kc.pad_jacp), jnp.asarray(vel)))
        em_x = np.asarray(effective_mass_kg(kx.mass_matrix, kx.pad_jacp, jnp.asarray(vel, jnp.float32)))
        np.testing.assert_allclose(em_x, em_c, rtol=5e-3)


def impulse_mass(m, meta, q, pad, u, impulse_ns=1e-3):
    """Measure m = J / (dv . u): a small impulse at the pad point along u, one explicit step, no actuation."""
    m2 = copy.copy(m)
    m2.actuator_gainprm[:] = 0
    m2.actuator_biasprm[:] = 0
    m2.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    d = mujoco.MjData(m2)
    d.qpos[meta.joint_qpos_adr] = q
    mujoco.mj_forward(m2, d)
    point = d.site_xpos[meta.pad_site_ids[pad]].copy()
    jp = np.zeros((3, m2.nv))
    mujoco.mj_jacSite(m2, d, jp, None, meta.pad_site_ids[pad])
    force = u * impulse_ns / m2.opt.timestep
    mujoco.mj_applyFT(m2, d, force, np.zeros(3), point, meta.pad_body_ids[pad], d.qfrc_applied)
    mujoco.mj_step(m2, d)
    dv = jp @ d.qvel  # velocity of the (material) pad point after the impulse
    return impulse_ns / float(dv @ u)


def test_effective_mass_equals_impulse_response(model):
    m, meta = model
    r = np.random.default_rng(7)
    checked = 0
    for k in range(24):
        q = r.uniform(-np.pi, np.pi, 6)
        kc, _ = c_kin(m, meta, q, np.zeros(6))
        pad = int(r.integers(0, meta.n_pads))
        u = r.normal(size=3)
        u /= np.linalg.norm(u)
        m_u = float(effective_mass_kg(jnp.asarray(kc.mass_matrix, jnp.float32), jnp.asarray(kc.pad_jacp[pad], jnp.float32),
                                      jnp.asarray(u, jnp.float32)))
        m_meas = impulse_mass(m, meta, q, pad, u)
        assert m_u == pytest.approx(m_meas, rel=1e-2)
        # Khatib's mass is the minimum-energy one: any qd giving the pad unit speed along u has
        # qd^T M qd >= m_u. (A fixed-base arm can exceed its own moving mass near a joint axis,
        # m = I / r^2, so the moving mass itself is no bound; see test_effective_mass_bounds.)
        jp = kc.pad_jacp[pad]
        qd = np.linalg.pinv(jp) @ u
        if np.linalg.norm(jp @ qd - u) < 1e-6:
            assert 0 < m_u <= qd @ kc.mass_matrix @ qd * (1 + 1e-4)
        checked += 1
    assert checked >= 20


def test_effective_mass_bounds(model):
    """A bound that does hold here: along its own velocity while the TCP moves along any task
    axis, the hand pad of the full arm is never heavier than the arm's whole moving mass."""
    m, meta = model
    from skinjax.model import START_POSE_RAD

    moving_mass = meta.chain_body_mass_kg.sum()
    kc, _ = c_kin(m, meta, START_POSE_RAD, np.zeros(6))
    for axis in np.eye(3):
        for sign in (1.0, -1.0):
            qd = np.linalg.pinv(kc.tcp_jac) @ np.concatenate([sign * axis * 0.5, np.zeros(3)])
            v = kc.pad_jacp[10] @ qd
            em = float(effective_mass_kg(jnp.asarray(kc.mass_matrix), jnp.asarray(kc.pad_jacp[10]), jnp.asarray(v)))
            assert 0 < em <= moving_mass


def test_chain_mass_matrix_full_chain_equals_mass_matrix(model):
    m, meta = model
    qs, _ = random_states(4, seed=3)
    for q in qs:
        kc, _ = c_kin(m, meta, q, np.zeros(6))
        full = chain_mass_matrix(jnp.asarray(kc.body_jacp), jnp.asarray(kc.body_jacr), jnp.asarray(kc.body_inertia),
                                 jnp.asarray(meta.chain_body_mass_kg), jnp.asarray([7]))[0]
        np.testing.assert_allclose(np.asarray(full), kc.mass_matrix, rtol=1e-4, atol=1e-4)


def test_truncated_chain_inertia(model):
    """Quirk (a): the chain-truncated inertia differs for arm pads and not for the gripper pad."""
    m, meta = model
    q, qd = random_states(1, seed=5)
    kc, _ = c_kin(m, meta, q[0], qd[0])
    full = policies.make_inputs(kc, meta, paper_compat=False)
    trunc = policies.make_inputs(kc, meta, paper_compat=True)
    vel = full.pad_vel_m_s
    em_full = np.asarray(effective_mass_kg(full.pad_mass_matrix, full.pad_jacp, vel))
    em_trunc = np.asarray(effective_mass_kg(trunc.pad_mass_matrix, full.pad_jacp, vel))
    assert np.all(np.isfinite(em_trunc)) and np.all(em_trunc > 0)
    assert not np.allclose(em_trunc[:4], em_full[:4], rtol=1e-3)
    assert em_trunc[10] == pytest.approx(em_full[10], rel=1e-4)  # the gripper pad's chain is the whole arm
