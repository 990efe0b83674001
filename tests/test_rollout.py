"""Rollout engine on the MuJoCo C backend (CPU), small batches, one shared run per fixture."""
import numpy as np
import pandas as pd
import pytest

import skinjax.system
from skinjax import backends, iso, params as P, rollout
from skinjax.errors import InputError
from skinjax.rollout import task as controller
from skinjax.sweeps import runner


@pytest.fixture(scope="session")
def free_run():
    df = P.grid(scenario="none", policy="uniform")
    prm = P.to_params(df)
    return backends.run_mujoco(prm, trace=True), prm


def test_task_without_disturbance_traces_four_segments(free_run):
    res, prm = free_run
    m = rollout.results(res.state, prm)
    assert not m["timed_out"][0] and not m["contact"][0] and m["n_detections"][0] == 0
    # 2.05 m of straight lines at 0.5 m/s with decelerations: 4.90 s measured (MuJoCo C and MJX alike)
    assert abs(m["total_time_s"][0] - 4.90) <= 0.015  # within a tick and a half
    tcp, phase = res.traces["tcp_pos"][0], res.traces["phase"][0]
    start = tcp[0]
    for k, s in enumerate(skinjax.system.of().task.segments):
        axis = int(np.flatnonzero(s.move_m)[0])  # the paper's lines are axis-aligned moves
        dist = s.move_m[axis]
        seg = tcp[phase == k]
        # a straight line along the phase axis: the other coordinates stay within 5 mm
        off = np.delete(seg - start, axis, axis=1)
        assert np.abs(off).max() < 5e-3, (k, np.abs(off).max())
        end = tcp[np.nonzero(phase == k)[0][-1] + 1]
        travelled = (end - start)[axis]
        assert abs(travelled - dist) < controller.PHASE_END_M + 6e-3, (k, travelled)
        start = end


@pytest.fixture(scope="session")
def stiffness_mass_sweep():
    # never-firing thresholds: the contact runs its course undetected
    df = P.grid(policy="uniform", scenario="-x:lower", pressure_range_n=1e7,
                stiffness_n_m=[25_000.0, 75_000.0, 150_000.0], human_mass_kg=[2.0, 5.6, 20.0])
    return runner.run_frame(df)


def test_undetected_peak_force_vs_iso_and_monotone(stiffness_mass_sweep):
    """The undetected peak against the ISO/TS 15066 closed form with the Khatib mass at impact and the
    series stiffness of tissue and pad, servos on. -x:lower hits pad 9 (the paper's pad rule), whose
    Khatib mass is 3.2 kg: the velocity servo adds 17-18 % with a 2 kg body part and more the longer a
    heavier one loads the arm (measured 1.33-1.34 at 5.6 kg, 1.59-1.68 at 20 kg; docs/method.md §7.1,
    the passive arm meets the closed form within 5 %: tests/test_contact_physics.py). Leaving out the
    pad's compliance would raise every ratio by sqrt(1 + k / k_pad) >= 1.41."""
    df = stiffness_mass_sweep
    assert df["contact"].all() and not df["reacted"].any()
    k_s = 1.0 / (1.0 / df["stiffness_n_m"].to_numpy() + 1.0 / df["pad_stiffness_n_m"].to_numpy())  # in series
    closed = np.asarray(iso.transient_force_n(df["speed_at_impact_m_s"].to_numpy(),
                                              df["effective_mass_at_impact_kg"].to_numpy(),
                                              df["human_mass_kg"].to_numpy(), k_s))
    ratio = df["peak_force_n"].to_numpy() / closed
    print("\npeak / closed form:\n", df.assign(ratio=ratio)[
        ["stiffness_n_m", "human_mass_kg", "peak_force_n", "ratio"]].round(3).to_string())
    m_h = df["human_mass_kg"].to_numpy()
    # measured: 1.166-1.180 at 2 kg, 1.327-1.339 at 5.6 kg, 1.592-1.679 at 20 kg (softer springs higher)
    np.testing.assert_allclose(ratio[m_h == 2.0], 1.17, atol=0.03)
    np.testing.assert_allclose(ratio[m_h == 5.6], 1.333, atol=0.02)
    assert np.all((ratio[m_h == 20.0] > 1.57) & (ratio[m_h == 20.0] < 1.70))
    for _, g in df.assign(ratio=ratio).groupby("stiffness_n_m"):  # the servo's share grows with m_H
        assert g.sort_values("human_mass_kg")["ratio"].is_monotonic_increasing
    for _, g in df.groupby("human_mass_kg"):
        assert g.sort_values("stiffness_n_m")["peak_force_n"].is_monotonic_increasing
    for _, g in df.groupby("stiffness_n_m"):
        assert g.sort_values("human_mass_kg")["peak_force_n"].is_monotonic_increasing


def test_same_seed_same_result_other_seed_other_result():
    df = P.grid(policy="effective_mass", reaction="avoid", scenario="+y:lower", seed=3)
    a, b = runner.run_frame(df).iloc[0], runner.run_frame(df).iloc[0]  # two separate runs
    for col in rollout.METRIC_COLUMNS:
        assert (a[col] == b[col]) or (pd.isna(a[col]) and pd.isna(b[col])), col
    c = runner.run_frame(df.assign(seed=4)).iloc[0]
    # the seed moves the trigger point (0.417 vs 0.589 of the phase) and the noise
    assert c["peak_force_n"] != a["peak_force_n"] and c["reaction_time_s"] != a["reaction_time_s"]


def test_nonfinite_physics_is_flagged_and_excluded():
    """Springs far stiffer than a 0.5 ms step resolves blow up: validation refuses them, and
    when they get in anyway (here written into the arrays) the guard flags the row."""
    with pytest.raises(InputError, match="stiffness_n_m"):
        P.to_params(P.grid(stiffness_n_m=1e13))
    df = P.grid(policy="uniform", scenario="-x:lower", stiffness_n_m=[75_000.0, 75_000.0])
    prm = P.to_params(df)
    for arr in (prm.human.stiffness_n_m, prm.human.pad_stiffness_n_m):
        arr[1] = 1e13
    res = backends.run(prm, rollout.SimConfig(max_time_s=6.0), backend="mujoco")
    out = pd.DataFrame(rollout.results(res.state, prm))
    assert not out["nonfinite"].iloc[0] and out["nonfinite"].iloc[1]
    assert np.isnan(out["total_time_s"].iloc[1]) and np.isfinite(out["total_time_s"].iloc[0])
    assert len(runner.finite_rows(out)) == 1


@pytest.mark.parametrize("kw, field", [
    (dict(human_mass_kg=-1.0), "human_mass_kg"),
    (dict(stiffness_n_m=0.0), "stiffness_n_m"),
    (dict(scenario="+q:hand"), "scenario"),
    (dict(scenario="+y:foot"), "scenario"),
    (dict(level1=0.99, level2=0.95), "level_fractions"),
    (dict(policy="magic"), "policy"),
    (dict(reaction="dodge"), "reaction"),
    (dict(v_max_m_s=float("nan")), "v_max_m_s"),
    (dict(region="elbowish"), "region"),
])
def test_invalid_parameters_fail_before_compile(kw, field):
    with pytest.raises(InputError) as e:
        P.to_params(P.grid(**kw))
    assert e.value.field == field


def test_speed_profile():
    assert float(controller.phase_speed_m_s(1.0, 0.5)) == pytest.approx(0.5)
    assert float(controller.phase_speed_m_s(0.04, 0.5)) == pytest.approx(0.25)
    assert float(controller.phase_speed_m_s(0.001, 0.5)) == pytest.approx(0.05)


def test_avoid_after_a_noise_detection_finishes():
    """Contact at 0.74 s, AVOID, then a noise sample over level 0 at 4.07 s with no body part
    present. The returns used to drive the pad along +u for their 2 s timeouts (the short AVOID
    had not reversed the arm), out to full reach (y = 1.28 m), where phase 2's target was out of
    reach and the task crept until the 20 s limit (task_time 20 s)."""
    df = P.grid(policy="uniform", reaction="avoid", scenario="+y:lower", rep=[9514])
    res = backends.run_mujoco(P.to_params(df), trace=True)
    m = rollout.results(res.state, res.params)
    assert m["contact"][0] and m["n_detections"][0] == 2  # the contact and the noise sample
    assert not m["timed_out"][0]
    assert m["task_time_s"][0] < 5.5  # undisturbed 4.90 s
    tcp, mode = res.traces["tcp_pos"][0], res.traces["mode"][0]
    assert tcp[:, 1].max() < tcp[0, 1] + 0.60 + 0.02  # never far past the +y line's end
    assert (mode == rollout.Mode.AVOID_RETURN).sum() <= 5  # no return runs into its timeout


@pytest.fixture(scope="module")
def frozen_arm():
    """The whole jitted ``rollout.step`` of one rollout with no physics: the arm frozen at its start
    pose, the sensors given by hand. Returns (cfg, meta, kin, prm, sens, step)."""
    import functools

    import jax
    import mujoco

    import skinjax.system
    from skinjax import kinematics
    from skinjax.rollout.types import TickSensors

    cfg = rollout.SimConfig()
    system = skinjax.system.build(cfg)
    m, meta = system.model, system.meta
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = system.robot.start_pose_rad
    mujoco.mj_forward(m, d)
    kin = kinematics.from_mujoco(m, d, meta)
    prm = jax.tree_util.tree_map(lambda x: np.asarray(x)[0],
                                 P.to_params(P.grid(scenario="none", policy="effective_mass")))
    z = np.float32(0.0)
    sens = TickSensors(pad_force_max_n=np.zeros(meta.n_pads, np.float32), contact_force_max_n=z,
                       contact_impulse_ns=z, spring_deflection_max_m=z, contact_onset_s=np.float32(cfg.dt_s),
                       human_pos_m=np.array([0.0, 0.0, -5.0], np.float32))
    return system, meta, kin, prm, sens, jax.jit(functools.partial(rollout.step, system=system))


def test_a_stalled_task_ends_the_rollout_as_timed_out(frozen_arm):
    """The whole step with the arm frozen at its start pose (no physics): the task makes no
    progress, and the stall guard ends the rollout after 2 s, as a time-out (20 s)."""
    system, meta, kin, prm, sens, step = frozen_arm
    cfg = system.cfg
    s = rollout.init(kin, system)
    for _ in range(250):
        s = step(s, kin, sens, prm)
    assert bool(s.done) and bool(s.timed_out) and not bool(s.nonfinite)
    assert int(s.tick) == round(controller.STALL_TIME_S / cfg.dt_s)  # frozen since it stalled
    assert float(s.total_time_s) == pytest.approx(cfg.max_time_s)
    np.testing.assert_allclose(s.qd_cmd, 0.0)


def test_the_step_reads_the_skin_at_30_hz_through_its_lag_and_the_policy_at_25_hz(frozen_arm):
    """The rates ``rollout.step`` itself passes to the stages (the stage tests drive them with
    their own): over 1 s at 100 Hz the noisy readout takes 30 new samples, the pad pressure follows
    the first-order lag of the row's time constant, and the thresholds are recomputed 25 times plus
    once at the start (the joint speeds change every tick, so every update changes the estimate)."""
    import dataclasses

    system, meta, kin, prm, sens, step = frozen_arm
    cfg = system.cfg
    assert (cfg.skin_hz, cfg.policy_hz, cfg.control_hz) == (30.0, 25.0, 100.0)
    sens = dataclasses.replace(sens, pad_force_max_n=np.full(meta.n_pads, 40.0, np.float32))
    s = rollout.init(kin, system)
    samples, forces, pressure = [np.asarray(s.detection.sample)], [np.asarray(s.thresholds.force_n)], []
    for k in range(100):
        moving = dataclasses.replace(kin, qd=np.asarray(kin.qd) + 0.05 * (k + 1))
        s = step(s, moving, sens, prm)
        samples.append(np.asarray(s.detection.sample))
        forces.append(np.asarray(s.thresholds.force_n))
        pressure.append(float(s.detection.pressure[0]))
    new_sample = [not np.array_equal(a, b) for a, b in zip(samples[1:], samples[:-1])]
    assert sum(new_sample) == 30 and new_sample.index(True) == 3  # the first period ends at 33 ms, in tick 4
    new_levels = [not np.array_equal(a, b, equal_nan=True) for a, b in zip(forces[1:], forces[:-1])]
    assert sum(new_levels) == 26 and np.flatnonzero(new_levels)[:3].tolist() == [0, 3, 7]  # t = 0, 40, 80 ms
    k = np.arange(1, 101)
    frac = 40.0 / float(prm.skin.pressure_range_n)
    np.testing.assert_allclose(pressure, frac * (1 - np.exp(-k * cfg.dt_s / float(prm.skin.pressure_tau_s))),
                               rtol=1e-5)


def test_paper_compat_timing_on_the_c_backend():
    """Paper-compat: the body part appears trigger_delay_s after its phase began (+y: 0.5 x 0.6 m /
    0.5 m/s = 0.6 s), STOP holds 1 s from the detection, and the run gets one 5 s penalty."""
    prm = P.to_params(P.grid(scenario="+y:hand", policy="uniform", reaction="stop"))
    res = backends.run_mujoco(prm, cfg=rollout.SimConfig(paper_compat=True, max_time_s=8.0), trace=True)
    m = rollout.results(res.state, prm)
    mode, t = res.traces["mode"][0], res.traces["t_s"][0]
    assert m["contact"][0] and m["n_detections"][0] == 1
    assert 0.6 <= float(res.state.contact_t_s[0]) < 0.62  # it appears 2 mm ahead of the pad
    assert (mode == rollout.Mode.STOPPED).sum() == 100  # 1 s at 100 Hz
    assert t[np.argmax(mode == rollout.Mode.STOPPED)] == pytest.approx(float(res.state.detection_t_s[0]))
    assert m["total_time_s"][0] == pytest.approx(m["task_time_s"][0] + 5.0)
