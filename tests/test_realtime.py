"""``realtime.ThresholdEstimator.update``: fail-safe on bad messages, batch-equal on good ones."""
import mujoco
import numpy as np
import pytest

from skinjax import kinematics, policies, realtime
from skinjax.model.build import START_POSE_RAD

# A fast motion at the start pose: the pads' forces spread over all three levels (see test_cli)
QD = np.array([0.4, 1.2, -1.6, 0.8, 0.6, 0.4])
NOW_S = 1000.0


@pytest.fixture(scope="session")
def estimators():
    return {(name, paper): realtime.ThresholdEstimator(realtime.PolicySetting(name),
                                                       system=realtime.served_system(paper_compat=paper))
            for name in policies.POLICIES for paper in (False, True)}


def batch_reference(est, q, qd):
    m, meta = est.m, est.meta
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = q
    d.qvel[meta.joint_dof_adr] = qd
    return policies.thresholds(est.policy_id, kinematics.from_mujoco(m, d, meta), meta, est.params)


@pytest.mark.parametrize("paper", [False, True])
@pytest.mark.parametrize("name", list(policies.POLICIES))
def test_fresh_message_equals_batch_thresholds(estimators, name, paper):
    est = estimators[name, paper]
    out = est.update(START_POSE_RAD, QD, stamp_s=NOW_S - 0.05, now_s=NOW_S)  # 50 ms old, limit 100 ms
    ref = batch_reference(est, START_POSE_RAD, QD)
    assert np.asarray(out.levels).tolist() == np.asarray(ref.levels).tolist()
    # the batch functions run in float32, the real-time path in float64 (paper_compat: float32 too)
    for field in ("speed_m_s", "effective_mass_kg", "force_n"):
        np.testing.assert_allclose(getattr(out, field), np.asarray(getattr(ref, field)), rtol=1e-5, atol=1e-6,
                                   err_msg=field)
    if name in ("link_velocity", "effective_mass"):
        assert set(np.asarray(out.levels).tolist()) == {0, 1, 2}  # an estimator stuck at level 0 fails here
    # no stamp means "now": the same answer
    assert np.asarray(est.update(START_POSE_RAD, QD).levels).tolist() == np.asarray(ref.levels).tolist()


def all_level_0(out, n_pads=11):
    return np.asarray(out.levels).tolist() == [0] * n_pads


@pytest.mark.parametrize("paper", [False, True])
@pytest.mark.parametrize("stamp", [NOW_S - 0.1001, NOW_S - 5.0, float("nan"), float("-inf")])
def test_stale_stamp_gives_level_0(estimators, paper, stamp):
    est = estimators["effective_mass", paper]
    assert not all_level_0(est.update(START_POSE_RAD, QD, stamp_s=NOW_S - 0.0999, now_s=NOW_S))
    assert all_level_0(est.update(START_POSE_RAD, QD, stamp_s=stamp, now_s=NOW_S))


def test_max_age_is_configurable():
    est = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass"), max_age_s=0.5)
    assert not all_level_0(est.update(START_POSE_RAD, QD, stamp_s=NOW_S - 0.4, now_s=NOW_S))
    assert all_level_0(est.update(START_POSE_RAD, QD, stamp_s=NOW_S - 0.6, now_s=NOW_S))


BAD_MESSAGES = {
    "q too short": (START_POSE_RAD[:5], QD),
    "qd too long": (START_POSE_RAD, np.append(QD, 0.1)),
    "q empty": (np.zeros(0), QD),
    "NaN in q": (np.where(np.arange(6) == 2, np.nan, START_POSE_RAD), QD),
    "inf in q": (np.where(np.arange(6) == 0, np.inf, START_POSE_RAD), QD),
    "NaN in qd": (START_POSE_RAD, np.where(np.arange(6) == 4, np.nan, QD)),
    "-inf in qd": (START_POSE_RAD, np.where(np.arange(6) == 1, -np.inf, QD)),
    # finite, but no state the arm can be in: outside the joint range or the speed limits (state_fault)
    "q = 1e308": (np.full(6, 1e308), QD),
    "a joint at 1e6 rad": (np.where(np.arange(6) == 2, 1e6, START_POSE_RAD), QD),
    "a speed 25x the limit": (START_POSE_RAD, np.where(np.arange(6) == 1, 50.0, QD)),
}


@pytest.mark.parametrize("paper", [False, True])
@pytest.mark.parametrize("policy", ["link_velocity", "effective_mass"])
@pytest.mark.parametrize("what", list(BAD_MESSAGES))
def test_malformed_or_nonfinite_message_gives_level_0(estimators, what, policy, paper):
    est = estimators[policy, paper]
    q, qd = BAD_MESSAGES[what]
    out = est.update(q, qd, stamp_s=NOW_S, now_s=NOW_S)
    assert all_level_0(out), what
    assert np.asarray(out.levels).shape == (11,)
    # the estimator is not left in a bad state: the next good message is answered normally
    ref = batch_reference(est, START_POSE_RAD, QD)
    good = est.update(START_POSE_RAD, QD, stamp_s=NOW_S, now_s=NOW_S)
    assert np.asarray(good.levels).tolist() == np.asarray(ref.levels).tolist()


@pytest.mark.parametrize("robot", ["nominal", "iiwa14"])
def test_state_limits_are_the_robots_with_the_stated_margins(robot):
    est = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass"), system=realtime.served_system(robot))
    r, n = est.meta.description, est.n_joints
    ids = [mujoco.mj_name2id(est.m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in est.joint_names]
    np.testing.assert_allclose(est.state_lo[:n], est.m.jnt_range[ids, 0] - realtime.JOINT_RANGE_MARGIN_RAD)
    np.testing.assert_allclose(est.state_hi[:n], est.m.jnt_range[ids, 1] + realtime.JOINT_RANGE_MARGIN_RAD)
    np.testing.assert_allclose(est.m.jnt_range[ids, 1], r.joint_range_rad, rtol=1e-5)  # the description's
    qd_max = np.asarray(r.velocity_limit_rad_s) * (1 + realtime.VELOCITY_LIMIT_MARGIN)
    np.testing.assert_allclose(est.state_hi[n:], qd_max)
    np.testing.assert_allclose(est.state_lo[n:], -qd_max)
    q0, qd = est.start_pose_rad, np.zeros(n)
    assert est.state_fault(np.concatenate([q0, qd])) is None
    for k in range(2 * n):  # each bound, just inside and just outside
        for side, bound in ((1, est.state_hi[k]), (-1, est.state_lo[k])):
            x = np.concatenate([q0, qd])
            x[k] = bound - side * 1e-6
            assert est.state_fault(x) is None
            x[k] = bound + side * 1e-6
            assert est.state_fault(x)[0] == "range"
    x = np.concatenate([q0, qd])
    x[n] = np.nan
    assert est.state_fault(x)[0] == "nonfinite"


def test_thresholds_command_refuses_an_impossible_state(capsys):
    """A typed state the arm cannot be in is refused (one line, exit 2); the live loop, which must
    not stop, answers the same state with level 0 (tests/test_serve.py)."""
    from skinjax.cli import main

    for q, qd, field in (("1e308," * 5 + "1e308", "0.4,1.2,-1.6,0.8,0.6,0.4", "--q"),
                         ("0.143,-1.785,1e6,-0.338,0.142,-0.032", "0.4,1.2,-1.6,0.8,0.6,0.4", "--q"),
                         ("0.143,-1.785,2.148,-0.338,0.142,-0.032", "0.4,50,-1.6,0.8,0.6,0.4", "--qd")):
        assert main(["thresholds", "--policy", "effective_mass", "--q", q, "--qd", qd, "--json"]) == 2
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert cap.out == "" and len(err) == 1 and err[0].startswith(f"skinjax: error: {field}: "), err
    assert main(["thresholds", "--policy", "effective_mass", "--q", "0.143,-1.785,2.148,-0.338,0.142,-0.032",
                 "--qd", "0.4,1.2,-1.6,0.8,0.6,0.4", "--json"]) == 0


@pytest.mark.parametrize("kw, field", [
    ({"human_mass_kg": 1e300}, "--human-mass"), ({"human_mass_kg": 500.1}, "--human-mass"),
    ({"human_mass_kg": 0.0}, "--human-mass"), ({"stiffness_n_m": 1e300}, "--stiffness"),
    ({"force_limit_n": 1e300}, "--force-limit"), ({"force_limit_n": float("nan")}, "--force-limit"),
    ({"force_limit_n": "280"}, "--force-limit"), ({"human_mass_kg": True}, "--human-mass"),
])
def test_parameters_take_the_parameter_tables_ranges(kw, field):
    from skinjax import params as P
    from skinjax.errors import InputError

    with pytest.raises(InputError) as e:
        realtime.PolicySetting("effective_mass", **kw)
    assert e.value.field == field
    col = P.COLUMNS[next(iter(kw))]
    if isinstance(next(iter(kw.values())), float):
        assert col.valid_range() in e.value.reason  # the one table's range, named in the error
    realtime.PolicySetting("effective_mass", **{next(iter(kw)): col.hi})  # its upper end is allowed


def test_a_setting_on_a_served_system():
    """``ThresholdEstimator(PolicySetting(...), system=served_system(...))``: the System picks the
    estimation (paper-compat mode's quirks) and the estimator follows it (the jitted function, the
    chains' fields); a policy's name or a robot flag in place of the setting and the System is refused."""
    kw = dict(human_mass_kg=10.0, stiffness_n_m=50e3, force_limit_n=200.0, body_part_levels=(2, 1, 0),
              part_force_limits_n=(float("nan"), 150.0, float("nan")))
    for paper in (False, True):
        setting = realtime.PolicySetting("effective_mass", **kw)
        new = realtime.ThresholdEstimator(setting, system=realtime.served_system(paper_compat=paper))
        assert new.setting == setting and new.system == realtime.served_system(paper_compat=paper)
        assert new.params.estimation == new.system.estimation == (
            policies.PAPER_COMPAT_ESTIMATION if paper else policies.DEFAULT_ESTIMATION)
        assert (new._live is None) == paper and new._chains == paper
        assert new.update(START_POSE_RAD, QD).levels.tolist() != [0] * new.meta.n_pads
    with pytest.raises(TypeError):
        realtime.ThresholdEstimator(realtime.PolicySetting(), robot="iiwa14")  # a System, not a flag, with a setting
    with pytest.raises(TypeError):
        realtime.ThresholdEstimator("effective_mass", system=realtime.served_system())  # a PolicySetting, not a name
