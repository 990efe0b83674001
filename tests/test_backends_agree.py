"""MJX (float32) and MuJoCo C (float64) run the same rollouts and must agree.

On the CPU, MJX steps this model at ~200 env-steps/s, so CI checks the three +y scenarios x
STOP/AVOID on a 1.6 s horizon; ``SKINJAX_FULL_AGREEMENT=1`` (or a GPU) runs all 9 x 2 to the end.
"""
import os

import jax
import numpy as np
import pytest

from skinjax import params as P, rollout
from skinjax.sweeps import runner

FULL = os.environ.get("SKINJAX_FULL_AGREEMENT") == "1" or any(d.platform == "gpu" for d in jax.devices())


@pytest.fixture(scope="session")
def both_backends():
    scenarios = list(P.SCENARIOS) if FULL else [s for s in P.SCENARIOS if s.startswith("+y")]
    cfg = rollout.SimConfig() if FULL else rollout.SimConfig(max_time_s=1.6)
    df = P.grid(policy="uniform", reaction=["stop", "avoid"], scenario=scenarios)
    return runner.run_frame(df, cfg, backend="mujoco"), runner.run_frame(df, cfg, backend="mjx"), FULL


def test_same_reactions_times_and_forces(both_backends):
    c, x, full = both_backends
    cols = ["reaction", "scenario", "reacted", "total_time_s", "task_time_s", "peak_force_n", "contact_pad"]
    print("\nMuJoCo C:\n", c[cols].round(3).to_string(), "\nMJX:\n", x[cols].round(3).to_string())
    assert not c["nonfinite"].any() and not x["nonfinite"].any()
    assert (c["contact"] == x["contact"]).all()
    assert (c["reacted"] == x["reacted"]).all()
    assert (c["contact_pad"] == x["contact_pad"]).all()
    np.testing.assert_allclose(x["total_time_s"], c["total_time_s"], rtol=0.02)
    hit = c["contact"].to_numpy()
    np.testing.assert_allclose(x["peak_force_n"][hit], c["peak_force_n"][hit], rtol=0.10)
