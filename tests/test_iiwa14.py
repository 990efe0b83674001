"""The KUKA LBR iiwa 14 R820 model (docs/method.md §15) against independent references: KUKA's
published DH chain, the published limits and inertials (written out here, not read from
skinjax.model.iiwa14), and an impulse measurement of the Khatib mass."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import impulse_mass

from skinjax import kinematics
from skinjax.effective_mass import effective_mass_kg
from skinjax.model import load_model

# KUKA LBR iiwa 14 R820, standard DH (m, rad): link lengths of KUKA's specification
DH_D = (0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126)
DH_ALPHA = (-np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, np.pi / 2, 0.0)
# KUKA's specification sheet: ranges and speeds (deg, deg/s), torques (N m)
RANGE_DEG = (170, 120, 170, 120, 170, 120, 175)
SPEED_DEG_S = (85, 85, 100, 75, 130, 135, 135)
TORQUE_NM = (320, 320, 176, 176, 110, 40, 40)
# Drake iiwa14 URDF inertials: mass kg, COM m
MASS_KG = (5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2)
COM_M = ((0, -0.03, 0.12), (0.0003, 0.059, 0.042), (0, 0.03, 0.13), (0, 0.067, 0.034), (0.0001, 0.021, 0.076),
         (0, 0.0006, 0.0004), (0, 0, 0.02))


@pytest.fixture(scope="module")
def iiwa():
    return load_model(None, "iiwa14")


def dh_frames(q):
    T, out = np.eye(4), []
    for i in range(7):
        ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        T = T @ np.array([[ct, -st * ca, st * sa, 0.0], [st, ct * ca, -ct * sa, 0.0], [0, sa, ca, DH_D[i]],
                          [0, 0, 0, 1]])
        out.append(T.copy())
    return out


def test_fk_matches_kuka_dh_within_1mm(iiwa):
    """Shoulder (A2), elbow (A4), wrist (A6) and flange positions and the flange frame over 200
    random poses inside the joint ranges. Measured: 1.0e-15 m, 2.3e-15 (the URDF's pi/2 written to
    16 digits): the issue's 1 mm is far looser than needed, so 1 um is asserted."""
    m, meta = iiwa
    d = mujoco.MjData(m)
    rng = np.random.default_rng(14)
    lim = np.deg2rad(RANGE_DEG)
    worst_pos, worst_rot = 0.0, 0.0
    for _ in range(200):
        q = rng.uniform(-lim, lim)
        d.qpos[meta.joint_qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        T = dh_frames(q)
        for i, site in ((0, "iiwa_link_2_origin"), (2, "iiwa_link_4_origin"), (4, "iiwa_link_6_origin"), (6, "tcp")):
            worst_pos = max(worst_pos, float(np.linalg.norm(T[i][:3, 3] - d.site(site).xpos)))
        worst_rot = max(worst_rot, float(np.abs(T[6][:3, :3] - d.site("tool0").xmat.reshape(3, 3)).max()))
    assert worst_pos < 1e-6 and worst_rot < 1e-6, (worst_pos, worst_rot)


def test_published_limits_and_inertials(iiwa):
    m, meta = iiwa
    np.testing.assert_allclose(m.jnt_range[:7, 1], np.deg2rad(RANGE_DEG), rtol=1e-12)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], np.deg2rad(SPEED_DEG_S), rtol=1e-12)
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], TORQUE_NM, rtol=1e-12)
    np.testing.assert_allclose(meta.chain_body_mass_kg, MASS_KG, rtol=1e-12)
    np.testing.assert_allclose(m.body_ipos[meta.chain_body_ids], COM_M, atol=1e-12)
    assert m.opt.gravity.tolist() == [0, 0, 0] and not m.dof_damping.any() and not m.dof_armature.any()


def test_start_pose_and_task_within_reach(iiwa):
    """Every corner of the task's lines is between 0.2 m and the 0.82 m reach from A2 (d3 + d5 +
    flange: the iiwa's reach about its shoulder)."""
    m, meta = iiwa
    d = mujoco.MjData(m)
    r = meta.description
    d.qpos[meta.joint_qpos_adr] = r.start_pose_rad
    mujoco.mj_kinematics(m, d)
    p, shoulder = d.site_xpos[meta.tcp_site_id].copy(), np.array([0.0, 0.0, 0.36])
    for seg in (None, *r.task.segments):
        if seg is not None:
            p = np.asarray(seg.to_m) if seg.absolute else p + np.asarray(seg.move_m)
        assert 0.2 < np.linalg.norm(p - shoulder) < 0.42 + 0.40 + 0.126 - 0.1, p


def test_khatib_mass_equals_impulse_response(iiwa):
    """The effective mass (float32 Cholesky, ``effective_mass_kg``) from our own arm chain's M and
    COM Jacobians (``kinematics.ArmChain``, not MuJoCo's M) against MuJoCo's impulse response, at
    each link's COM, 4 random poses and directions per link. Measured: 7.0e-7 relative worst;
    the issue's 1 % is far looser, so 1e-5 is asserted."""
    m, meta = iiwa
    chain = kinematics.ArmChain(m, meta)
    rng = np.random.default_rng(20184)
    lim = np.deg2rad(RANGE_DEG)
    worst = 0.0
    for _ in range(4):
        q = rng.uniform(-lim, lim)
        qpos = m.qpos0.copy()[None]
        qpos[0, meta.joint_qpos_adr] = q
        kin = kinematics.empty_batch(meta, 1)
        chain.fill(kin, np.arange(1), qpos, np.zeros((1, m.nv)))
        d = mujoco.MjData(m)
        d.qpos[:] = qpos[0]
        mujoco.mj_kinematics(m, d)
        for k, b in enumerate(meta.chain_body_ids):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            m_u = float(effective_mass_kg(jnp.asarray(kin.mass_matrix[0], jnp.float32),
                                          jnp.asarray(kin.body_jacp[0, k], jnp.float32), jnp.asarray(u, jnp.float32)))
            ref = impulse_mass(m, meta, q, int(b), d.xipos[b].copy(), u)
            worst = max(worst, abs(m_u / ref - 1))
    assert worst < 1e-5, worst
