import mujoco
import numpy as np
import pytest

from skinjax.model import build, load_model
from skinjax.model.build import START_POSE_RAD

D = build


# UR10e DH parameters as Universal Robots publishes them (m), written out here rather than read
# from skinjax.model.build so that a wrong constant there (regenerated into the MJCF) is caught.
UR10E_DH_D = (0.1807, 0, 0, 0.17415, 0.11985, 0.11655)
UR10E_DH_A = (0, -0.6127, -0.57155, 0, 0, 0)
UR10E_DH_ALPHA = (np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0)


def dh_frames(q):
    """Independent UR DH forward kinematics (UR controller 'base' frame)."""
    T, out = np.eye(4), []
    for i in range(6):
        ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(UR10E_DH_ALPHA[i]), np.sin(UR10E_DH_ALPHA[i])
        a, d = UR10E_DH_A[i], UR10E_DH_D[i]
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
                          [0, 0, 0, 1]])
        out.append(T.copy())
    return out


BASE_LINK_FROM_BASE = np.diag([-1.0, -1.0, 1.0])  # ur_description: base_link = Rz(pi) base

# The MJCF writes joint rpy with 6 significant digits (pi/2 -> 1.5708, 3.7e-6 rad off; pi ->
# 3.14159, 2.7e-6 rad off). Measured over 3000 random poses: 5.9e-6 m worst position error
# (3.5e-6 m at these 5 poses) and 1.2e-5 worst tool-frame matrix entry (the five rounded angles
# sum to 1.6e-5 rad), hence 1e-5 m and 2e-5; a 0.1 mm error in a length fails.
FK_POS_TOL_M = 1e-5
FK_ROT_TOL = 2e-5


@pytest.mark.parametrize("seed", range(5))
def test_fk_matches_dh_within_10um(model, seed):
    m, meta = model
    d = mujoco.MjData(m)
    q = START_POSE_RAD if seed == 0 else np.random.default_rng(seed).uniform(-np.pi, np.pi, 6)
    d.qpos[meta.joint_qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    T = dh_frames(q)
    for i, link in zip((3, 4, 5), ("wrist_1_link", "wrist_2_link", "wrist_3_link")):
        err = np.linalg.norm(BASE_LINK_FROM_BASE @ T[i][:3, 3] - d.site(f"{link}_origin").xpos)
        assert err < FK_POS_TOL_M, (link, err)
    tcp = BASE_LINK_FROM_BASE @ (T[5][:3, 3] + D.TCP_OFFSET_M * T[5][:3, 2])
    assert np.linalg.norm(tcp - d.site_xpos[meta.tcp_site_id]) < FK_POS_TOL_M
    # tool frame orientation too (tool0 = DH frame 6)
    np.testing.assert_allclose(BASE_LINK_FROM_BASE @ T[5][:3, :3], d.site("tool0").xmat.reshape(3, 3), atol=FK_ROT_TOL)


def test_committed_mjcf_is_generated():
    assert build.MJCF_PATH.read_text() == build.build_mjcf("paper")


def test_gripper_is_a_uniform_box_of_the_rg6_envelope():
    """The default RG6 body against MuJoCo's own inertia of a solid box geom of the datasheet
    envelope and weight, standing on the flange (docs/method.md §1)."""
    import mujoco

    a, b, c = build.GRIPPER_ENVELOPE_M
    box = mujoco.MjModel.from_xml_string(
        f'<mujoco><worldbody><body><geom type="box" size="{a / 2} {b / 2} {c / 2}" pos="0 0 {c / 2}"'
        f' mass="{build.GRIPPER_MASS_KG}"/></body></worldbody></mujoco>')
    m, _ = load_model("paper")
    rg6 = m.body("rg6")
    np.testing.assert_allclose(rg6.mass, box.body_mass[1], rtol=1e-12)
    np.testing.assert_allclose(rg6.ipos, box.body_ipos[1], atol=1e-12)
    np.testing.assert_allclose(rg6.inertia, box.body_inertia[1], rtol=1e-5)  # the MJCF's 6 digits
    np.testing.assert_allclose(np.abs(rg6.iquat), [1, 0, 0, 0], atol=1e-12)  # principal axes = tool0's


def test_metadata_and_mass_sets():
    _, meta = load_model("paper")
    assert meta.n_pads == 11
    assert list(meta.pad_body_part) == [0] * 4 + [1] * 6 + [2]
    np.testing.assert_allclose(meta.chain_body_mass_kg[:6], build.MASS_SETS_KG["paper"])
    assert meta.chain_body_mass_kg[6] == pytest.approx(1.25)  # the RG6 datasheet's weight
    _, meta_ur = load_model("ur")
    np.testing.assert_allclose(meta_ur.chain_body_mass_kg[:6], build.MASS_SETS_KG["ur"])
    with pytest.raises(ValueError, match="mass_set"):
        load_model("bogus")


def test_primitives_only_and_contacts_only_pad_human(model):
    m, meta = model
    primitive = {mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_BOX,
                 mujoco.mjtGeom.mjGEOM_CYLINDER}
    assert all(int(t) in {int(p) for p in primitive} for t in m.geom_type)
    human = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "human_contact")
    pads = set(meta.pad_geom_ids.tolist())
    for i in range(m.ngeom):
        for j in range(i + 1, m.ngeom):
            can = (m.geom_contype[i] & m.geom_conaffinity[j]) or (m.geom_contype[j] & m.geom_conaffinity[i])
            assert bool(can) == ({i, j} & {human} != set() and {i, j} & pads != set()), (i, j)
    # pad boxes are avoided: MJX treats boxes as meshes
    assert all(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in meta.pad_geom_ids)


def test_velocity_actuators_with_ur_limits(model):
    m, _ = model
    np.testing.assert_allclose(m.actuator_forcerange[:, 1], build.EFFORT_LIMIT_NM)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], build.VELOCITY_LIMIT_RAD_S)
