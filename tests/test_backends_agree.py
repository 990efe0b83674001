"""MJX (float32) and MuJoCo C (float64) run the same rollouts and must agree.

Default tier: four rollouts to 0.45 s, past their contact (at 0.31 s), detection, reaction and peak (the body part
comes at 20 % of the +y phase): STOP on the hand, AVOID on the lower arm with another body mass and
spring (MJX's in_axes model tree), a quasi-static clamp with STOP, EFFECTIVE_MASS with AVOID; on MJX
in lock-step, the compiled batch ``test_refill`` shares. Slow tier (``-m slow``; on the CPU MJX steps
this model at a few hundred env-steps/s): three rollouts to the end of the task (-x:hand with STOP;
-x:lower with AVOID, another mass and spring; +y:hand clamped, STOP) and, in the paper-compatible mode
(the authors' robot, skin, AVOID and timing), two (-x:lower with AVOID, -x:hand with EFFECTIVE_MASS and
STOP, both against the static obstacle), and those modes' levels tick by tick; ``SKINJAX_FULL_AGREEMENT=1``
(or a GPU) runs all 9 scenarios x 2 reactions x 2 policies x both contact types, in both modes.

Tolerances: on an H100 the peak forces agreed to 0.03 % and, but for two clamps, every time to the
tick (``results/bench/agreement_gpu.md``), so forces are held to 0.2 % and times to one tick.
"""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from skinjax import params as P, rollout
from skinjax.sweeps import runner

FULL = os.environ.get("SKINJAX_FULL_AGREEMENT") == "1" or any(d.platform == "gpu" for d in jax.devices())
TICK_S = 1.0 / rollout.SimConfig().control_hz
EXACT = ["contact", "reacted", "contact_pad", "target_pad", "level_at_impact", "n_detections", "timed_out"]
SHOW = ["policy", "reaction", "scenario", "reacted", "total_time_s", "reaction_time_s", "level_at_impact",
        "contact_pad", "peak_force_n", "avoid_distance_m"]


def _grid(paper_compat: bool):
    if FULL:
        return P.grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid"], scenario=list(P.SCENARIOS),
                      contact_type=["transient", "quasi_static"])
    if paper_compat:
        return pd.concat([P.grid(policy="uniform", reaction="avoid", scenario="-x:lower", contact_type="quasi_static"),
                          P.grid(policy="effective_mass", reaction="stop", scenario="-x:hand",
                                 contact_type="quasi_static")], ignore_index=True)
    # two scenarios, both reactions, and a per-rollout body mass and spring (MJX's in_axes model tree)
    return pd.concat([P.grid(policy="uniform", reaction="stop", scenario="-x:hand"),
                      P.grid(policy="uniform", reaction="avoid", scenario="-x:lower", human_mass_kg=2.0,
                             stiffness_n_m=40e3),
                      P.grid(policy="uniform", reaction="stop", scenario="+y:hand", contact_type="quasi_static")],
                     ignore_index=True)


@pytest.fixture(scope="session", params=[False, True], ids=["default", "paper_compat"])
def both_backends(request):
    cfg = rollout.SimConfig(paper_compat=request.param, max_time_s=20.0 if FULL else 7.0)
    # paper-compat: the authors' skin
    df = _grid(request.param).assign(skin_model="distance" if request.param else "force")
    return runner.run_frame(df, cfg, backend="mujoco"), runner.run_frame(df, cfg, backend="mjx")


# four rows of the default tier: one MJX batch shape with test_refill's (4 rows, lock-step, 4-tick chunks)
SHORT = pd.concat([P.grid(policy="uniform", reaction="stop", scenario="+y:hand"),
                   P.grid(policy="uniform", reaction="avoid", scenario="+y:lower", human_mass_kg=2.0,
                          stiffness_n_m=40e3),
                   P.grid(policy="uniform", reaction="stop", scenario="+y:hand", contact_type="quasi_static"),
                   P.grid(policy="effective_mass", reaction="avoid", scenario="+y:hand")],
                  ignore_index=True).assign(trigger_progress=0.2, trigger_jitter=0.0)


@pytest.mark.xdist_group("mjx")
@pytest.mark.slow  # MJX on the CPU: ~2-4 min of compile on a slow 2-core machine
def test_short_rollouts_agree_through_contact_and_reaction():
    from skinjax import backends

    prm, cfg = P.to_params(SHORT), rollout.SimConfig(max_time_s=0.45)
    frame = lambda res: SHORT.assign(**rollout.results(res.state, prm))
    c = frame(backends.run(prm, cfg, backend="mujoco"))
    x = frame(backends.run(prm, cfg, backend="mjx", refill=False, chunk_ticks=4))
    assert c["timed_out"].all()  # the horizon ends before the task: every row is compared mid-task
    assert c["level_at_impact"].tolist() == [0, 0, 0, 1] and (c["avoid_distance_m"][[1, 3]] > 0.005).all()
    _assert_agree(c, x)


@pytest.mark.slow
def test_same_reactions_times_and_forces(both_backends):
    c, x = both_backends
    assert not c["timed_out"].any()
    _assert_agree(c, x)


def _assert_agree(c, x):
    print("\nMuJoCo C:\n", c[SHOW].round(4).to_string(), "\nMJX:\n", x[SHOW].round(4).to_string())
    assert not c["nonfinite"].any() and not x["nonfinite"].any()
    assert c["contact"].all(), "every scenario must hit the body part"
    assert c.loc[c.policy == "uniform", "reacted"].all(), "the most sensitive skin must detect every contact"
    # A clamp (quasi-static) under STOP fires, stops, releases, presses again: how often it re-fires
    # depends on a noisy pressure hovering at a threshold, where float32 and float64 may part. On an
    # H100 (results/bench/agreement_gpu.md) 142 of 144 rows agreed exactly; 2 clamps did not (3 vs 2
    # detections and 0.19 s; 2 ticks), with the first detection, the reaction and the peak equal.
    # So on clamps the later detections and the times they cost are held to one detection and 0.25 s.
    clamp = (c["contact_type"] == "quasi_static").to_numpy()
    for col in EXACT:
        keep = ~clamp if col == "n_detections" else np.ones(len(c), bool)
        np.testing.assert_array_equal(x[col].to_numpy()[keep], c[col].to_numpy()[keep], err_msg=col)
    assert np.abs(x["n_detections"].to_numpy() - c["n_detections"].to_numpy())[clamp].max(initial=0) <= 1
    np.testing.assert_allclose(x["reaction_time_s"], c["reaction_time_s"], rtol=0, atol=TICK_S + 1e-6)
    for col in ("total_time_s", "task_time_s"):
        np.testing.assert_allclose(x[col][~clamp], c[col][~clamp], rtol=0, atol=TICK_S + 1e-6, err_msg=col)
        np.testing.assert_allclose(x[col][clamp], c[col][clamp], rtol=0, atol=0.25, err_msg=col)
    for col in ("peak_force_n", "peak_contact_force_n", "iso_em_force_at_impact_n", "iso_lv_force_at_impact_n"):
        np.testing.assert_allclose(x[col], c[col], rtol=2e-3, err_msg=col)
    np.testing.assert_allclose(x["avoid_distance_m"], c["avoid_distance_m"], rtol=2e-3, atol=1e-4)


@pytest.mark.parametrize("mass_set,robot", [("paper", "nominal"), ("ur", "nominal"), ("paper", "authors")])
def test_batched_arm_kinematics_equal_mujoco_c(mass_set, robot):
    """``kinematics.ArmChain`` (the MuJoCo C backend's batched float64 kinematics) against MuJoCo C's
    own functions row by row, over random arm poses, every ``Kinematics`` field."""
    import dataclasses

    import mujoco

    from skinjax import kinematics
    from skinjax.model import load_model
    from skinjax.model.build import START_POSE_RAD

    m, meta = load_model(mass_set, robot)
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
    chain = kinematics.ArmChain(m, meta)
    chain.fill(got, rows, qpos[::-1], qvel[::-1], chains=True)
    for f in dataclasses.fields(ref):
        np.testing.assert_allclose(getattr(got, f.name), getattr(ref, f.name), rtol=0, atol=1e-12, err_msg=f.name)
    # the same algebra traced with jnp, jitted in float64: the MuJoCo C backend's batch path
    with jax.enable_x64(True):
        traced = jax.jit(lambda q, v: chain.arrays(q, v, chains=True, xp=jnp))(qpos, qvel)
    assert set(traced) == {f.name for f in dataclasses.fields(ref)}
    for name, v in traced.items():
        assert v.dtype == np.float64, name
        np.testing.assert_allclose(np.asarray(v), getattr(ref, name), rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.slow
def test_paper_compat_levels_agree_tick_by_tick():
    """The paper-compatible policies (chain-truncated inertia, frame Jacobians, base mass) on MJX
    and MuJoCo C: the same level on every pad at every tick of the task's first 0.6 s (the levels
    change over it), and the TCP path to 0.1 mm."""
    from skinjax import backends

    prm = P.to_params(P.grid(policy=["link_velocity", "effective_mass"], scenario="none", v_max_m_s=1.0))
    cfg = rollout.SimConfig(paper_compat=True, max_time_s=0.6)
    c = backends.run(prm, cfg, backend="mujoco", trace=True).traces
    x = backends.run(prm, cfg, backend="mjx", trace=True).traces
    np.testing.assert_allclose(x["t_s"], c["t_s"], atol=1e-6)
    np.testing.assert_array_equal(x["levels"], c["levels"])
    assert len({tuple(r) for r in c["levels"][1].tolist()}) > 1, "the levels must change along the path"
    np.testing.assert_allclose(x["tcp_pos"], c["tcp_pos"], atol=1e-4)
