"""Rollout engine on the MuJoCo C backend (CPU), small batches, one shared run per fixture."""
import numpy as np
import pandas as pd
import pytest

from skinjax import backends, params as P, rollout
from skinjax.rollout import task as controller
from skinjax.errors import InputError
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
    # 2.05 m of straight lines at 0.5 m/s with decelerations: a little over 4.1 s
    assert 4.2 < m["total_time_s"][0] < 5.5
    tcp, phase = res.traces["tcp_pos"][0], res.traces["phase"][0]
    start = tcp[0]
    for k, (axis, dist) in enumerate(controller.TASK_SEGMENTS):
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
    df = stiffness_mass_sweep
    assert df["contact"].all() and not df["reacted"].any()
    ratio = df["peak_force_n"] / df["iso_em_force_at_impact_n"]
    print("\npeak / ISO(effective mass) ratio:\n", df.assign(ratio=ratio)[
        ["stiffness_n_m", "human_mass_kg", "peak_force_n", "iso_em_force_at_impact_n", "ratio"]].round(3).to_string())
    assert ratio.between(0.2, 3.0).all()
    for _, g in df.groupby("human_mass_kg"):
        assert g.sort_values("stiffness_n_m")["peak_force_n"].is_monotonic_increasing
    for _, g in df.groupby("stiffness_n_m"):
        assert g.sort_values("human_mass_kg")["peak_force_n"].is_monotonic_increasing


def test_same_seed_same_result():
    df = P.grid(policy="effective_mass", reaction="avoid", scenario="+y:lower", seed=[3, 3])
    out = runner.run_frame(df)
    a, b = out.iloc[0], out.iloc[1]
    for col in rollout.METRIC_COLUMNS:
        assert (a[col] == b[col]) or (pd.isna(a[col]) and pd.isna(b[col])), col


def test_nonfinite_physics_is_flagged_and_excluded():
    df = P.grid(policy="uniform", scenario="-x:lower", stiffness_n_m=[75_000.0, 1e13], pad_stiffness_n_m=1e13)
    out = runner.run_frame(df, rollout.SimConfig(max_time_s=6.0))
    assert not out["nonfinite"].iloc[0] and out["nonfinite"].iloc[1]
    assert np.isnan(out["total_time_s"].iloc[1])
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
