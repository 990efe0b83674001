"""Effective mass and kinematics: MuJoCo C (float64) vs MJX (float32) vs an impulse measurement.

Independent references used here: numpy float64 with explicit inverses, MuJoCo's own
``mj_fullM`` on model copies whose bodies are made massless, and a measured impulse response.
"""
import copy
import dataclasses
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import impulse_mass

from skinjax import kinematics, policies
from skinjax.effective_mass import chain_mass_matrix, effective_mass_kg
from skinjax.model.build import START_POSE_RAD


def random_states(n, seed=0):
    r = np.random.default_rng(seed)
    return r.uniform(-np.pi, np.pi, (n, 6)), r.uniform(-1.0, 1.0, (n, 6))


@pytest.fixture(scope="module", params=["nominal", "authors"])
def mjx_kin(request):
    """(model, meta, MJX kinematics of it) for our UR10e and the authors' (the paper-compatible mode
    reads its chains: body Jacobians, inertias and pad frames; the slow tier runs its rollouts)."""
    from skinjax._mjx import mjx
    from skinjax.model import load_model

    m, meta = load_model("paper", request.param)
    mx = mjx().put_model(m)
    d0 = mjx().make_data(m)

    @jax.jit
    def f(qpos, qvel):
        d = d0.replace(qpos=qpos, qvel=qvel)
        return kinematics.from_mjx(mx, kinematics.refresh_mjx(mx, d), meta)

    return m, meta, f


def c_kin(m, meta, q, qd):
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = q
    d.qvel[meta.joint_dof_adr] = qd
    return kinematics.from_mujoco(m, d, meta), d


def massless_mass_matrix(m, meta, q, massless_bodies):
    """The arm's 6x6 M from ``mj_fullM`` of a model copy in which the given bodies have no mass
    and no inertia (an independent reference for truncated and partial chains)."""
    m2 = copy.copy(m)
    for b in massless_bodies:
        m2.body_mass[b] = 0.0
        m2.body_inertia[b] = 0.0
    d = mujoco.MjData(m2)
    d.qpos[meta.joint_qpos_adr] = q
    kinematics.mujoco_inertia(m2, d)
    full = np.zeros((m2.nv, m2.nv))
    mujoco.mj_fullM(m2, d, full)
    return full[np.ix_(meta.joint_dof_adr, meta.joint_dof_adr)]


def np_effective_mass(mass, jacp, u):
    """1 / (u^T J M^-1 J^T u), float64, explicit inverse; u normalised here."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    return 1.0 / (u @ jacp @ np.linalg.inv(mass) @ jacp.T @ u)


# MJX (float32) vs MuJoCo C (float64), field by field: (rtol, atol). Measured maximum absolute
# differences over 48 random states: q 1.2e-7 rad, qd 3.0e-8 rad/s, positions (tcp, pads, pad
# frames) 2.6e-7 m, Jacobians 4.1e-7 m/rad, unit vectors (normals, axes) 4.5e-7, M 5.2e-6 kg m^2
# (entries up to 12.8), body inertias 2.3e-7 kg m^2 (up to 0.42): float32 rounding. Each bound
# is about 5x the measurement.
KIN_TOL = {
    "q": (0, 1e-6), "qd": (0, 1e-6),
    "tcp_pos": (0, 2e-6), "tcp_jac": (0, 2e-6),
    "pad_pos": (0, 2e-6), "pad_jacp": (0, 2e-6), "pad_normal": (0, 2e-6), "pad_axis": (0, 2e-6),
    "pad_frame_pos": (0, 2e-6), "pad_frame_jacp": (0, 2e-6),
    "mass_matrix": (1e-6, 2e-5),
    "body_jacp": (0, 2e-6), "body_jacr": (0, 2e-6), "body_inertia": (1e-6, 1e-6),
}


def test_mjx_matches_mujoco_c(mjx_kin):
    m, meta, mjx_kin = mjx_kin
    names = [f.name for f in dataclasses.fields(kinematics.Kinematics)]
    assert sorted(names) == sorted(KIN_TOL), "every Kinematics field needs a stated tolerance"
    qs, qds = random_states(8, seed=1)
    qs, qds = np.vstack([START_POSE_RAD, qs]), np.vstack([np.full(6, 0.3), qds])
    worst_em = 0.0
    for q, qd in zip(qs, qds):
        kc, d = c_kin(m, meta, q, qd)
        kx = mjx_kin(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
        for name in names:
            rtol, atol = KIN_TOL[name]
            np.testing.assert_allclose(np.asarray(getattr(kx, name), np.float64), getattr(kc, name),
                                       rtol=rtol, atol=atol,
                                       err_msg=name)
        vel = np.einsum("pij,j->pi", kc.pad_jacp, qd)
        ref = np.array([np_effective_mass(kc.mass_matrix, kc.pad_jacp[p], vel[p]) for p in range(meta.n_pads)])
        em_x = np.asarray(effective_mass_kg(kx.mass_matrix, kx.pad_jacp, jnp.asarray(vel, jnp.float32)))
        worst_em = max(worst_em, float(np.abs(em_x / ref - 1).max()))
    # MJX inputs, float32 Cholesky vs float64 inverse: measured 2.8e-5 worst over 48 random states
    # (ill-conditioned poses amplify the float32 rounding of M)
    assert worst_em < 2e-4, worst_em


def pad_impulse_mass(m, meta, q, pad, u):
    """``conftest.impulse_mass`` at pad ``pad``'s contact point at pose q."""
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    point = d.site_xpos[meta.pad_site_ids[pad]].copy()
    return impulse_mass(m, meta, q, int(meta.pad_body_ids[pad]), point, u)


def test_effective_mass_equals_impulse_response(model):
    """Every pad, three random poses and directions each: the float32 Khatib mass against the
    measured impulse response (measured agreement: 5.3e-7 relative worst; tolerance 1e-5)."""
    m, meta = model
    r = np.random.default_rng(7)
    for k in range(3 * meta.n_pads):
        pad = k % meta.n_pads
        q = r.uniform(-np.pi, np.pi, 6)
        kc, _ = c_kin(m, meta, q, np.zeros(6))
        u = r.normal(size=3)
        u /= np.linalg.norm(u)
        m_u = float(effective_mass_kg(jnp.asarray(kc.mass_matrix, jnp.float32),
                                      jnp.asarray(kc.pad_jacp[pad], jnp.float32),
                                      jnp.asarray(u, jnp.float32)))
        assert m_u == pytest.approx(pad_impulse_mass(m, meta, q, pad, u), rel=1e-5), (pad, q)


def test_effective_mass_is_the_minimum_energy_mass(model):
    """For every pad, with its own velocity v = J qd: qd^T M qd >= m_u |v|^2 (Khatib's mass is
    the least inertia any joint motion giving the pad that speed along u can have), and the
    bound is attained by qd* = M^-1 J^T u, where qd*^T M qd* = m_u (u . J qd*)^2."""
    m, meta = model
    r = np.random.default_rng(11)
    qs, _ = random_states(6, seed=4)
    for q in qs:
        kc, _ = c_kin(m, meta, q, np.zeros(6))
        mass = kc.mass_matrix
        for pad in range(meta.n_pads):
            jp = kc.pad_jacp[pad]
            qd = r.uniform(-1.0, 1.0, 6)
            v = jp @ qd
            m_u = float(effective_mass_kg(jnp.asarray(mass, jnp.float32), jnp.asarray(jp, jnp.float32),
                                          jnp.asarray(v, jnp.float32)))
            # float32 m_u: relative error measured 4.8e-7, slack 1e-5; the random qd here are at
            # least 1.7 % above the bound
            assert 0 < m_u * (v @ v) <= (qd @ mass @ qd) * (1 + 1e-5), (pad, q)
            u = v / np.linalg.norm(v)
            qd_star = np.linalg.solve(mass, jp.T @ u)
            energy_ratio = (qd_star @ mass @ qd_star) / (u @ jp @ qd_star) ** 2
            assert m_u == pytest.approx(energy_ratio, rel=1e-5), (pad, q)


# Hand pad (pad 10) at START_POSE_RAD, along its own velocity while the TCP moves at 0.5 m/s along
# the task axes x, y, z of base_link (the sign does not change the mass): float64 values.
HAND_MASS_ALONG_TASK_AXES_KG = (1.85898, 5.13426, 0.65683)


def test_hand_pad_effective_mass_along_task_motions(model):
    """Two-sided bounds from MuJoCo alone, tight to 0.12 %: locking any one joint can only raise
    the effective mass (upper bound: the best 5-joint sub-arm), and removing the shoulder's mass
    can only lower it (lower bound: mj_fullM of a copy with a massless shoulder_link). Measured
    gaps: upper 0.00 / 0.15 / 0.02 %, lower 0.00 / 1.04 / 0.00 %. Using M instead of M^-1 gives
    0.77 / 7.13 / 0.71 kg and breaks both sides."""
    m, meta = model
    kc, _ = c_kin(m, meta, START_POSE_RAD, np.zeros(6))
    mass, jp = kc.mass_matrix, kc.pad_jacp[10]
    light = massless_mass_matrix(m, meta, START_POSE_RAD, meta.chain_body_ids[:1])
    for axis, expected in zip(np.eye(3), HAND_MASS_ALONG_TASK_AXES_KG):
        for sign in (1.0, -1.0):
            qd = np.linalg.pinv(kc.tcp_jac) @ np.concatenate([sign * axis * 0.5, np.zeros(3)])
            v = jp @ qd
            em = float(effective_mass_kg(jnp.asarray(mass), jnp.asarray(jp), jnp.asarray(v)))
            assert em == pytest.approx(expected, rel=1e-5)  # float32 vs the float64 value above
            assert em == pytest.approx(np_effective_mass(mass, jp, v), rel=1e-5)
            upper = min(np_effective_mass(mass[np.ix_(s, s)], jp[:, s], v)
                        for s in map(list, itertools.combinations(range(6), 5)))
            lower = np_effective_mass(light, jp, v)
            assert lower * (1 - 1e-5) <= em <= upper * (1 + 1e-5)
            assert upper / lower < 1.02


def test_chain_mass_matrix_full_chain_equals_mass_matrix(model):
    m, meta = model
    qs, _ = random_states(4, seed=3)
    for q in qs:
        kc, _ = c_kin(m, meta, q, np.zeros(6))
        full = chain_mass_matrix(jnp.asarray(kc.body_jacp), jnp.asarray(kc.body_jacr), jnp.asarray(kc.body_inertia),
                                 jnp.asarray(meta.chain_body_mass_kg), jnp.asarray([7]))[0]
        np.testing.assert_allclose(np.asarray(full), kc.mass_matrix, rtol=1e-4, atol=1e-4)


def test_truncated_chain_equals_massless_distal_bodies(model):
    """Quirk (a): ``chain_mass_matrix`` for a chain of n bodies is MuJoCo's M of the same arm with
    every later body massless; joints outside the chain get a unit diagonal (documented), where
    the massless arm has zero rows, and the pad Jacobians have zero columns there. Measured
    float32 vs float64: 5.9e-7 kg m^2 worst (entries up to 12.9); tolerance rtol 1e-5, atol 1e-6."""
    m, meta = model
    qs, qds = random_states(3, seed=5)
    lens = jnp.arange(1, 8)
    for q, qd in zip(np.vstack([START_POSE_RAD, qs]), np.vstack([np.full(6, 0.3), qds])):
        kc, _ = c_kin(m, meta, q, qd)
        got = np.asarray(chain_mass_matrix(jnp.asarray(kc.body_jacp), jnp.asarray(kc.body_jacr),
                                           jnp.asarray(kc.body_inertia), jnp.asarray(meta.chain_body_mass_kg), lens))
        for n in range(1, 8):
            k = min(n, 6)
            ref = massless_mass_matrix(m, meta, q, meta.chain_body_ids[n:])
            np.testing.assert_allclose(got[n - 1][:k, :k], ref[:k, :k], rtol=1e-5, atol=1e-6, err_msg=f"chain {n}")
            assert np.all(ref[k:, :] == 0) and np.all(ref[:, k:] == 0)  # nothing beyond the chain moves mass
            assert np.all(got[n - 1][k:, :k] == 0) and np.all(got[n - 1][:k, k:] == 0)
            np.testing.assert_array_equal(got[n - 1][k:, k:], np.eye(6 - k))
        # the pads' own chains: Jacobian columns beyond the chain are exactly zero
        for p, n in enumerate(meta.pad_chain_len):
            assert np.all(kc.pad_jacp[p][:, min(n, 6):] == 0) and np.all(kc.pad_frame_jacp[p][:, min(n, 6):] == 0), p
        # what the paper-compatible policy computes with it, against the massless-arm reference
        trunc = policies.make_inputs(kc, meta, policies.PAPER_COMPAT_ESTIMATION)
        vel = np.einsum("pij,j->pi", kc.pad_jacp, qd)
        em = np.asarray(effective_mass_kg(trunc.pad_mass_matrix, jnp.asarray(kc.pad_jacp), jnp.asarray(vel)))
        em_full = np.asarray(effective_mass_kg(jnp.asarray(kc.mass_matrix), jnp.asarray(kc.pad_jacp), jnp.asarray(vel)))
        for p, n in enumerate(meta.pad_chain_len):
            k = min(n, 6)
            ref = massless_mass_matrix(m, meta, q, meta.chain_body_ids[n:])
            expected = np_effective_mass(ref[:k, :k], kc.pad_jacp[p][:, :k], vel[p])
            assert em[p] == pytest.approx(expected, rel=1e-5), p  # measured 4.1e-7
        # dropping the distal masses makes every arm pad lighter (measured 0.11 .. 0.93 of the full
        # arm's); the gripper pad's chain is the whole arm
        assert np.all(em[:10] < 0.99 * em_full[:10])
        assert em[10] == pytest.approx(em_full[10], rel=1e-5)


def test_unrolled_effective_mass_equals_the_lapack_one():
    """The per-tick metric's unrolled Cholesky (no custom calls) gives the library's value."""
    from skinjax.effective_mass import effective_mass_small_kg

    r = np.random.default_rng(11)
    for _ in range(20):
        a = r.normal(size=(6, 6))
        m = a @ a.T + 0.3 * np.eye(6)
        jacp, u = r.normal(size=(11, 3, 6)), r.normal(size=(11, 3))
        ref = np.array([np_effective_mass(m, jacp[p], u[p]) for p in range(11)])
        got = np.asarray(effective_mass_small_kg(jnp.asarray(m), jnp.asarray(jacp), jnp.asarray(u)))
        np.testing.assert_allclose(got, ref, rtol=2e-4)
