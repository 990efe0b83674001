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
