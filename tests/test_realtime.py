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
    return {(name, paper): realtime.ThresholdEstimator(name, paper_compat=paper)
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
    est = realtime.ThresholdEstimator("effective_mass", max_age_s=0.5)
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
