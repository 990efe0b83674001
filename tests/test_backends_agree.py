"""MJX (float32) and MuJoCo C (float64) run the same rollouts and must agree.

On the CPU, MJX steps this model at a few hundred env-steps/s, so CI runs one scenario with STOP
and AVOID to the end of the task; ``SKINJAX_FULL_AGREEMENT=1`` (or a GPU) runs all 9 scenarios
x 2 reactions x 2 policies, in the default and the paper-compatible mode.

Tolerances: on an H100 the peak forces agreed to 0.03 % and every time to the tick
(``results/bench/agreement_h100.log``), so forces are held to 0.2 % and times to one tick.
"""
import os

import jax
import numpy as np
import pytest

from skinjax import params as P, rollout
from skinjax.sweeps import runner

FULL = os.environ.get("SKINJAX_FULL_AGREEMENT") == "1" or any(d.platform == "gpu" for d in jax.devices())
TICK_S = 1.0 / rollout.SimConfig().control_hz
EXACT = ["contact", "reacted", "contact_pad", "target_pad", "level_at_impact", "n_detections", "timed_out"]
SHOW = ["policy", "reaction", "scenario", "reacted", "total_time_s", "reaction_time_s", "level_at_impact",
        "contact_pad", "peak_force_n", "avoid_distance_m"]


def _grid():
    if FULL:
        return P.grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid"], scenario=list(P.SCENARIOS))
    return P.grid(policy="uniform", reaction=["stop", "avoid"], scenario="-x:hand")


@pytest.fixture(scope="session", params=[False, True] if FULL else [False], ids=["default", "paper_compat"][:1 + FULL])
def both_backends(request):
    cfg = rollout.SimConfig(paper_compat=request.param, max_time_s=20.0 if FULL else 7.0)
    df = _grid()
    return runner.run_frame(df, cfg, backend="mujoco"), runner.run_frame(df, cfg, backend="mjx")


def test_same_reactions_times_and_forces(both_backends):
    c, x = both_backends
    print("\nMuJoCo C:\n", c[SHOW].round(4).to_string(), "\nMJX:\n", x[SHOW].round(4).to_string())
    assert not c["nonfinite"].any() and not x["nonfinite"].any()
    assert c["contact"].all(), "every scenario must hit the body part"
    assert c.loc[c.policy == "uniform", "reacted"].all(), "the most sensitive skin must detect every contact"
    assert not c["timed_out"].any()
    for col in EXACT:
        np.testing.assert_array_equal(x[col].to_numpy(), c[col].to_numpy(), err_msg=col)
    for col in ("total_time_s", "task_time_s", "reaction_time_s"):
        np.testing.assert_allclose(x[col], c[col], rtol=0, atol=TICK_S + 1e-6, err_msg=col)
    for col in ("peak_force_n", "peak_spring_force_n", "iso_em_force_at_impact_n", "iso_lv_force_at_impact_n"):
        np.testing.assert_allclose(x[col], c[col], rtol=2e-3, err_msg=col)
    np.testing.assert_allclose(x["avoid_distance_m"], c["avoid_distance_m"], rtol=2e-3, atol=1e-4)


@pytest.mark.parametrize("mass_set", ["paper", "ur"])
def test_batched_arm_kinematics_equal_mujoco_c(mass_set):
    """``kinematics.ArmChain`` (the MuJoCo C backend's batched float64 kinematics) against MuJoCo C's
    own functions row by row, over random arm poses, every ``Kinematics`` field."""
    import dataclasses

    import mujoco

    from skinjax import kinematics
    from skinjax.model import START_POSE_RAD, load_model

    m, meta = load_model(mass_set)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    S = 16
    qpos = np.tile(m.qpos0, (S, 1))
    qpos[:, meta.joint_qpos_adr] = START_POSE_RAD + rng.uniform(-np.pi, np.pi, (S, 6))
    qpos[:, meta.human_qpos_adr:meta.human_qpos_adr + 3] = rng.normal(0.0, 1.0, (S, 3))
    qvel = rng.normal(0.0, 1.0, (S, m.nv))
    ref, got = kinematics.empty_batch(meta, S), kinematics.empty_batch(meta, S)
    for i in range(S):
        d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
        kinematics.fill_from_mujoco(m, d, meta, ref, i, chains=True)
    rows = np.arange(S)[::-1]  # rows written in any order
    kinematics.ArmChain(m, meta).fill(got, rows, qpos[::-1], qvel[::-1], chains=True)
    for f in dataclasses.fields(ref):
        np.testing.assert_allclose(getattr(got, f.name), getattr(ref, f.name), rtol=0, atol=1e-12, err_msg=f.name)
