"""The paper-compat robot (the authors' URDF) against an independent re-implementation of their
effective-mass computation (docs/method.md §14): KDL's chain from base_link to each pad, its
joint-space inertia with the centre of mass rotated by the inertial rpy (their kdl_parser_py),
Khatib's mass along the pad frame's velocity, and the "larger than the chain's mass -> 0" rule.

The values below are copied from ctu-vras/adaptive-skin src/ur10e_simulator/bullet_ros/urdf/ur10e.urdf,
not read from skinjax.model.build, so a wrong constant there is caught.
"""
import jax
import mujoco
import numpy as np
import pytest

from skinjax import kinematics, policies
from skinjax.model import load_model
from skinjax.model.build import START_POSE_RAD

PI = 3.141592653589793
# joint origins (xyz, rpy), shoulder_pan .. wrist_3, all about their z axis
JOINTS = (
    ((0.0, 0.0, 0.1809877580908094), (0.0, 0.0, -1.90097651550647e-07)),
    ((0.0001654711577649769, 0.0, 0.0), (1.570460766672098, 0.0, -3.944537106944846e-06)),
    ((-0.6123211101113366, 0.0, 0.0), (3.1398871213204, -3.14132430956149, -3.141592613259764)),
    ((-0.5711103346125506, 0.0006004070349949782, 0.1746033163278061),
     (3.138153975097802, 3.141169145914082, -3.141586795892695)),
    ((0.0001127593189565299, -0.1197786351506083, -1.792208295275806e-05),
     (1.570945953502502, 0.0, -2.84695771717025e-06)),
    ((7.250097681839555e-05, 0.115643181850237, -0.0001160681323719041), (1.569792652461999, PI, 3.141592621107618)),
)
# (mass, com xyz, inertial rpy, ixx, iyy, izz) of shoulder .. wrist_3
LINKS = (
    (7.778, (0, 0, 0), (0, 0, 0), 0.03147431257693659, 0.03147431257693659, 0.021875624999999996),
    (12.93, (-0.306, 0.0, 0.175), (0.0, 1.5707963267948966, 0.0), 0.42175380379841093, 0.42175380379841093,
     0.03636562499999999),
    (3.87, (-0.285775, 0.0, 0.0393), (0.0, 1.5707963267948966, 0.0), 0.11079302548902206, 0.11079302548902206,
     0.010884375),
    (1.96, (0, 0, 0), (0, 0, 0), 0.005108247956699999, 0.005108247956699999, 0.005512499999999999),
    (1.96, (0, 0, 0), (0, 0, 0), 0.005108247956699999, 0.005108247956699999, 0.005512499999999999),
    (0.202, (0, 0, -0.025), (0, 0, 0), 0.00014434577559500002, 0.00014434577559500002, 0.00020452500000000002),
)
BASE_MASS = 4.0
RG6 = (0.7, np.array([[0.001, 1e-6, 1e-6], [1e-6, 0.001, 1e-6], [1e-6, 1e-6, 0.001]]))
# pad joints: (parent: 0..5 a link, 6 the RG6 base), xyz, rpy
PADS = ((1, (0, 0, 0), (0, 0, 0)), (1, (-0.325, 0, 0.175), (-1.57, 0, 0)), (1, (-0.325, 0, 0.175), (1.57, 0, 0)),
        (1, (-0.625, 0, 0.175), (0, 0, 0)), (2, (-0.01, 0, 0.04), (0, 3.14, 0)), (2, (-0.325, 0, 0.04), (-1.57, 0, 0)),
        (2, (-0.325, 0, 0.04), (1.57, 0, 0)), (2, (-0.575, 0, 0.04), (0, 3.14, 0)), (3, (0, 0, 0), (-1.57, 0, 0)),
        (4, (0, 0, 0), (1.57, 0, 0)), (6, (0, 0, 0.1), (0, 1.57, 0)))


def rpy(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
            @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))


def tf(xyz, r):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rpy(*r), xyz
    return t


def rot_z(q):
    t = np.eye(4)
    t[:2, :2] = [[np.cos(q), -np.sin(q)], [np.sin(q), np.cos(q)]]
    return t


def kdl_effective_mass(q, qd, rotated_com=True):
    """Per pad: (pad-frame speed, m_u after the authors' 'm > chain mass -> 0' rule, raw m_u)."""
    frames, axes, origins = [], [], []
    t = tf((0, 0, 0), (0, 0, PI))  # base_link -> base_link_inertia
    for k, (xyz, r) in enumerate(JOINTS):
        t = t @ tf(xyz, r)
        axes.append(t[:3, 2].copy())
        origins.append(t[:3, 3].copy())
        t = t @ rot_z(q[k])
        frames.append(t.copy())
    frames.append(frames[5] @ tf((0, 0, 0), (0, -PI / 2, -PI / 2)) @ tf((0, 0, 0), (0, 1.57, 0)))  # flange, RG6
    bodies = []  # (mass, com world, inertia world) of shoulder .. wrist_3, RG6
    for k, (mass, com, r, ixx, iyy, izz) in enumerate(LINKS):
        ri = rpy(*r)
        c = ri @ np.asarray(com, float) if rotated_com else np.asarray(com, float)
        rw = frames[k][:3, :3] @ ri
        bodies.append((mass, frames[k][:3, :3] @ c + frames[k][:3, 3], rw @ np.diag([ixx, iyy, izz]) @ rw.T))
    r6 = frames[6][:3, :3]
    bodies.append((RG6[0], frames[6][:3, 3], r6 @ RG6[1] @ r6.T))

    def jac(p, n, body=6):
        """Linear (3, n) and angular Jacobians of a point on ``body`` (moved by joints 0 .. body)."""
        on = [float(j <= body) for j in range(n)]
        return (np.stack([on[j] * np.cross(axes[j], p - origins[j]) for j in range(n)], axis=1),
                np.stack([on[j] * axes[j] for j in range(n)], axis=1))

    speed, m_rule, m_raw = [], [], []
    for parent, xyz, r in PADS:
        n = min(parent + 1, 6)
        nb = parent + 1  # bodies in the chain (the RG6 is body 6)
        mm = np.zeros((n, n))
        for b, (mass, c, inertia) in enumerate(bodies[:nb]):
            jv, jw = jac(c, n, b)
            mm += mass * jv.T @ jv + jw.T @ inertia @ jw
        jp = jac((frames[parent] @ tf(xyz, r))[:3, 3], n)[0]
        v = jp @ qd[:n]
        u = v / np.linalg.norm(v)
        m_u = 1.0 / (u @ (jp @ np.linalg.inv(mm) @ jp.T) @ u)
        chain_mass = BASE_MASS + sum(b[0] for b in bodies[:nb])
        speed.append(np.linalg.norm(v))
        m_raw.append(m_u)
        m_rule.append(0.0 if m_u > chain_mass else m_u)
    return np.array(speed), np.array(m_rule), np.array(m_raw)


@pytest.fixture(scope="module")
def authors():
    return load_model("paper", "authors")


@pytest.fixture(scope="module")
def task_poses(authors):
    """Start pose and poses along the task (kinematic RRMC of the TCP lines), with the task's
    joint velocities there."""
    m, meta = authors
    d = mujoco.MjData(m)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    dof = meta.joint_dof_adr
    q = np.array(START_POSE_RAD, float)
    out = []

    def qd_for(q, e):
        d.qpos[meta.joint_qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, jr, meta.tcp_site_id)
        return np.linalg.pinv(np.vstack([jp[:, dof], jr[:, dof]])) @ np.concatenate([0.5 * e, np.zeros(3)])

    for axis, dist in ((1, 0.6), (2, -0.35), (2, 0.35), (0, -0.75)):
        e = np.zeros(3)
        e[axis] = np.sign(dist)
        steps = int(round(abs(dist) / 0.005))  # 10 ms at 0.5 m/s
        for k in range(steps):
            qd = qd_for(q, e)
            if k in (0, steps // 2):
                out.append((q.copy(), qd))
            q = q + 0.01 * qd
    return out


def _policy_masses(m, meta, q, qd):
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = q
    d.qvel[meta.joint_dof_adr] = qd
    kin = kinematics.from_mujoco(m, d, meta)
    paper = policies.PAPER_COMPAT_ESTIMATION
    out = policies.effective_mass(policies.make_inputs(kin, meta, paper), policies.policy_params(estimation=paper))
    return np.asarray(out.speed_m_s), np.asarray(out.effective_mass_kg)


def test_paper_compat_effective_mass_equals_the_authors_kdl_computation(authors, task_poses):
    m, meta = authors
    assert len(task_poses) == 8
    worst32 = 0.0
    for q, qd in task_poses:
        speed, m_rule, m_raw = kdl_effective_mass(q, qd)
        with jax.enable_x64(True):
            got_speed, got = _policy_masses(m, meta, q, qd)
        assert got.dtype == np.float64
        np.testing.assert_allclose(got_speed, speed, rtol=1e-9, atol=1e-12)
        moving = speed > 1e-3  # quirk (c) gives the slower ones no estimate
        np.testing.assert_allclose(got[moving], m_rule[moving], rtol=1e-9, atol=0)
        # float32 (the rollout path): within 1e-5 relative where the mass is not zeroed
        _, got32 = _policy_masses(m, meta, q, qd)
        ok = moving & (m_rule > 0)
        worst32 = max(worst32, float(np.max(np.abs(got32[ok] / m_rule[ok] - 1.0))))
        assert np.array_equal(got32[moving] == 0, m_rule[moving] == 0)
    print("float32 worst relative error", worst32)
    assert worst32 < 1e-5, worst32  # measured 5.5e-7


def test_the_rotated_com_quirk_matters(task_poses):
    """The comparison above can tell the quirk from the correct COM: lower-arm and hand pads move
    by more than 1 % at some pose (the issue measured up to ~20 %)."""
    diff = 0.0
    for q, qd in task_poses:
        _, _, raw = kdl_effective_mass(q, qd)
        _, _, raw_true = kdl_effective_mass(q, qd, rotated_com=False)
        diff = max(diff, float(np.max(np.abs(raw[4:] / raw_true[4:] - 1.0))))
    print("quirk changes m_u by up to", diff)
    assert diff > 0.01, diff


def test_authors_robot_values(authors):
    m, meta = authors
    assert meta.robot == "authors"
    np.testing.assert_allclose(meta.chain_body_mass_kg, [lk[0] for lk in LINKS] + [RG6[0]], rtol=0, atol=0)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], [2.2863813201125716] * 2 + [3.3335788713091694] * 4,
                               rtol=0, atol=0)
    # the RG6's centre of mass is on the flange (the wrist_3 frame's origin)
    rg6 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "rg6")
    np.testing.assert_allclose(m.body_ipos[rg6], 0.0, atol=1e-15)
    np.testing.assert_allclose(meta.chain_com_local_m[1], [0.175, 0.0, 0.306], atol=1e-15)  # quirk (f)
