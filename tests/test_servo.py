"""The stop's position hold (rollout/servo.py, docs/method.md §6): the loop against its closed form,
and the paper's worst stalled hand clamp ends with it and stalls without it."""
import numpy as np
import pandas as pd
import pytest

from skinjax import backends, defaults as D, params as P, rollout
from skinjax.model import build
from skinjax.rollout import servo
from skinjax.rollout.types import ServoState


def test_outside_a_stop_the_command_is_the_velocity_servos_own():
    ss = ServoState(q_ref=np.full(6, 0.3, np.float32), qd_ff=np.zeros(6, np.float32))
    qd_ff = np.linspace(-0.5, 0.5, 6).astype(np.float32)
    _, u = servo.update(ss, np.zeros(6, np.float32), qd_ff, False, 20.0, np.inf, 0.01)
    np.testing.assert_array_equal(np.asarray(u), qd_ff)  # bit for bit: the task and approach are unchanged
    _, u = servo.update(ss, np.zeros(6, np.float32), qd_ff, True, 20.0, np.full(6, 0.1, np.float32), 0.01)
    np.testing.assert_allclose(np.asarray(u), qd_ff + 20.0 * 0.1, rtol=1e-6)  # the error clipped at 0.1 rad


def test_the_reference_follows_the_joint_outside_a_stop_and_is_dragged_along_beyond_the_bound():
    q = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.5], np.float32)
    qd_ff = np.full(6, 0.2, np.float32)
    far = ServoState(q_ref=q + np.float32(1.0), qd_ff=np.zeros(6, np.float32))
    # outside a stop the stored error is dropped: the next reference is where the command takes q
    nxt, _ = servo.update(far, q, qd_ff, False, 20.0, np.full(6, 0.1, np.float32), 0.01)
    np.testing.assert_allclose(np.asarray(nxt.q_ref), q + qd_ff * 0.01, rtol=0, atol=1e-7)
    # held, an error beyond the bound is cut to it: no wind-up past the torque limit
    nxt, _ = servo.update(far, q, qd_ff, True, 20.0, np.full(6, 0.1, np.float32), 0.01)
    np.testing.assert_allclose(np.asarray(nxt.q_ref), q + 0.1 + qd_ff * 0.01, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(nxt.qd_ff), qd_ff)


def test_a_slow_control_rate_gets_a_hold_its_loop_can_sample():
    assert rollout.SimConfig(control_hz=30.0).hold_kp_1_s == 15.0  # the default capped at control_hz / 2


def test_the_error_bound_is_where_the_servo_reaches_its_torque_limit():
    e = np.asarray(servo.max_error_rad(build.SERVO_KV, build.EFFORT_LIMIT_NM, 20.0))
    np.testing.assert_allclose(np.asarray(build.SERVO_KV) * 20.0 * e, build.EFFORT_LIMIT_NM, rtol=1e-6)
    assert np.all(np.isinf(np.asarray(servo.max_error_rad(build.SERVO_KV, build.EFFORT_LIMIT_NM, 0.0))))


@pytest.mark.parametrize("kp", [10.0, 20.0])
def test_a_held_joint_deflects_by_tau_over_kv_kp_and_does_not_drift(kp):
    # wrist_2 (kv 10 N m s/rad, about 0.1 kg m^2) at standstill under the 12 N m of the hand clamp:
    # the velocity servo alone turns at tau / kv = 1.2 rad/s; held, it settles at tau / (kv kp)
    kv, inertia, tau, dt_phys, n_sub = 10.0, 0.1, 12.0, 0.0005, 20
    q = qd = 0.0
    ss = servo.init(np.zeros(1))
    emax = servo.max_error_rad([kv], [56.0], kp)
    for _ in range(300):  # 3 s of 100 Hz ticks
        ss, u = servo.update(ss, np.array([q], np.float32), np.zeros(1, np.float32), True, kp, emax, 0.01)
        for _ in range(n_sub):
            qdd = (kv * (float(u[0]) - qd) + tau) / inertia
            qd += qdd * dt_phys
            q += qd * dt_phys
    assert q == pytest.approx(tau / (kv * kp), rel=0.01)
    assert abs(qd) < 1e-3


def _worst_clamp() -> pd.DataFrame:
    """The paper grid's -x:hand clamp that stalled the longest: LINK_VELOCITY, STOP, rep 2."""
    return P.grid(contact_type="quasi_static", policy="link_velocity", reaction="stop", scenario="-x:hand", rep=2)


@pytest.mark.parametrize("kp, ends", [(None, True), (0.0, False)])
def test_the_worst_stalled_hand_clamp_ends_with_the_hold(kp, ends):
    df = _worst_clamp()
    prm = P.to_params(df)
    cfg = rollout.SimConfig(servo_kp_1_s=kp)
    assert cfg.hold_kp_1_s == (D.SERVO_KP_1_S if kp is None else kp)
    m = rollout.results(backends.run(prm, cfg, backend="mujoco").state, prm)
    assert m["contact"][0] and m["reacted"][0]
    if ends:  # the task done in about 6 s, far from the 20 s limit
        assert not m["timed_out"][0] and m["task_time_s"][0] < 8.0, m["task_time_s"][0]
    else:  # the velocity servo alone: the wrist is back-driven and the task stalls (docs/method.md §6)
        assert m["timed_out"][0]


def test_paper_compat_keeps_the_velocity_servo_alone():
    assert rollout.SimConfig(paper_compat=True).hold_kp_1_s == 0.0
    assert rollout.SimConfig().hold_kp_1_s == D.SERVO_KP_1_S


def test_a_replaced_config_gets_its_own_default_hold():
    """The default stays None in the config, so a copy with another variant or control rate is
    that config's default, not the gain resolved for the first (and not refused for it)."""
    import dataclasses

    cfg = rollout.SimConfig()
    assert dataclasses.replace(cfg, paper_compat=True).hold_kp_1_s == 0.0
    assert dataclasses.replace(cfg, control_hz=20.0).hold_kp_1_s == 10.0
    assert dataclasses.replace(rollout.SimConfig(servo_kp_1_s=5.0), paper_compat=True).hold_kp_1_s == 5.0


def test_avoid_never_stops_so_the_hold_leaves_its_rollouts_bit_for_bit():
    df = P.grid(policy=["uniform", "effective_mass"], reaction="avoid", scenario=["+y:lower", "-x:hand"])
    prm = P.to_params(df)
    a = rollout.results(backends.run(prm, rollout.SimConfig(servo_kp_1_s=0.0), backend="mujoco").state, prm)
    b = rollout.results(backends.run(prm, rollout.SimConfig(), backend="mujoco").state, prm)
    assert np.asarray(b["contact"]).all()
    for k in a:
        np.testing.assert_array_equal(np.asarray(b[k]), np.asarray(a[k]), err_msg=k)


def test_a_setting_file_carries_the_holds_gain_into_verify(tmp_path):
    from skinjax.sweeps import setting

    src = (__import__("pathlib").Path(__file__).resolve().parents[1]
           / "results/sweeps/speed_region/hand_setting.toml").read_text()
    f = tmp_path / "s.toml"
    f.write_text(src.replace('[sim]\n', '[sim]\nservo_kp_1_s = 10.0\n'))
    s = setting.load(str(f))
    assert s.sim["servo_kp_1_s"] == 10.0
    assert rollout.SimConfig(**s.sim).servo_kp_1_s == 10.0
