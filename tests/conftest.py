import atexit
import os
import shutil
import tempfile

import pytest

# One persistent compilation cache per test session, set before anything imports JAX: a function
# compiled again (a new jit of the same step, a worker or CLI subprocess, which inherit the
# variable) loads it instead of compiling, and no run's timing rests on a cache an earlier run
# left behind. SKINJAX_TEST_COMPILE_CACHE=DIR keeps one across runs (local iteration only).
# The xdist workers inherit the variable from the controlling process and share its directory.
if not os.environ.get("SKINJAX_TEST_COMPILE_CACHE"):
    _cache = tempfile.mkdtemp(prefix="skinjax-test-jax-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["SKINJAX_TEST_COMPILE_CACHE"] = _cache
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["SKINJAX_TEST_COMPILE_CACHE"]
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"

import numpy as np


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Work units of ``--dist loadgroup`` (pytest-xdist): a test file's tests run on one worker, so
    its module and session fixtures are made once; tests marked ``xdist_group("mjx")`` run on one
    worker, which compiles the small MJX batches they share once."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:  # a slow test is a unit of its own
            item.add_marker(pytest.mark.xdist_group(item.name if item.get_closest_marker("slow") else item.path.stem))
    # longest first (with --no-loadscope-reorder the workers take groups in this order), so no
    # long group starts last and runs alone: the default tier's slowest groups, measured
    slow = {g: i for i, g in enumerate(LONGEST_GROUPS)}
    items.sort(key=lambda item: slow.get(item.get_closest_marker("xdist_group").args[0], len(slow)))


# each tier's groups by their time on 2 cores, longest first (``--durations``); the rest follow
LONGEST_GROUPS = ("mjx", "test_sweep", "test_refill", "test_reproduce", "test_iiwa_rollouts", "test_rollout",
                  "test_stages", "test_joint_torque", "test_contact_physics", "test_effective_mass", "test_serve",
                  "test_decide", "test_cli",
                  "test_warp_physics_agrees_with_jax_through_contact_and_reaction",
                  "test_same_reactions_times_and_forces[default]", "test_mjx_sharded_over_4_devices_equals_1",
                  "test_same_reactions_times_and_forces[paper_compat]", "test_paper_compat_levels_agree_tick_by_tick",
                  "test_default_run_matches_the_committed_tables",
                  "test_mujoco_refill_equals_lockstep_for_rollouts_10x_apart")


@pytest.fixture(scope="session")
def model():
    from skinjax.model import load_model

    return load_model()


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(1234)


def impulse_mass(m, meta, q, body, point, u, impulse_ns=1e-3):
    """The effective mass measured as m = p / (dv . u): an impulse p along u at ``point`` (world) of
    ``body``, one explicit Euler step of a torque-free arm (no actuation), dv of that material point."""
    import copy

    import mujoco

    m2 = copy.copy(m)
    m2.actuator_gainprm[:] = 0
    m2.actuator_biasprm[:] = 0
    m2.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    d = mujoco.MjData(m2)
    d.qpos[meta.joint_qpos_adr] = q
    mujoco.mj_forward(m2, d)
    jp = np.zeros((3, m2.nv))
    mujoco.mj_jac(m2, d, jp, None, point, body)
    mujoco.mj_applyFT(m2, d, u * impulse_ns / m2.opt.timestep, np.zeros(3), point, body, d.qfrc_applied)
    mujoco.mj_step(m2, d)
    return impulse_ns / float(jp @ d.qvel @ u)



def fake_results(df):
    """``runner.run_frame``'s output without physics: the frame and every result column in its
    dtype (0.5 for floats, 0 / False otherwise; total time falling with speed)."""
    import pandas as pd

    from skinjax import rollout

    n = len(df)
    m = {c: np.full(n, 0.5) for c in rollout.METRIC_COLUMNS}
    for c in ("n_detections", "n_interruptions", "n_continued", "contact_pad", "target_pad", "level_at_impact"):
        m[c] = np.zeros(n, np.int32)
    for c in ("reacted", "contact", "exceeded_limit", "timed_out", "nonfinite"):
        m[c] = np.zeros(n, bool)
    m["total_time_s"] = 2.05 / df["v_max_m_s"].to_numpy() + 1.0
    return pd.concat([df.reset_index(drop=True), pd.DataFrame(m)], axis=1)
