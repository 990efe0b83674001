"""Phase-adaptive stepping on the MuJoCo C backend (docs/method.md §12.1): the full model at 0.5 ms
while a body part is present, a contact-free model at the coarse step otherwise. Against the
uniform path on the same rows: identical discrete outcomes and floats within the convergence
study's 2 % criterion (measured on the paper grid: 0.2 % at most); a body part present on the
contact-free model is caught by the engine."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from skinjax import backends, params as P, rollout
from skinjax.backends import common, mujoco_c
from skinjax.errors import InputError
from skinjax.policies import POLICIES

TOL = 0.02  # bench/convergence.py's criterion (docs/method.md §12)
FLOATS = ("peak_force_n", "peak_contact_force_n", "reaction_time_s", "total_time_s", "impulse_ns",
          "force_est_at_impact_n", "speed_at_impact_m_s")


def both(df: pd.DataFrame, slots: int, cfg=rollout.SimConfig()):
    prm = P.to_params(df)
    out = {}
    for st in ("uniform", "adaptive"):
        r = backends.run(prm, cfg, backend="mujoco", stepping=st, slots=slots)
        out[st] = (rollout.results(r.state, prm), r)
    return out


def assert_agree(out) -> None:
    (a, _), (b, _) = out["uniform"], out["adaptive"]
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.dtype.kind in "biu":
            assert np.array_equal(x, y), (k, np.flatnonzero(x != y))
    for k in FLOATS:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        assert np.array_equal(np.isfinite(x), np.isfinite(y)), k
        ok = np.isfinite(x)
        rel = np.abs(x[ok] - y[ok]) / np.maximum(np.abs(x[ok]), 1e-3)
        assert rel.max(initial=0.0) <= TOL, (k, rel.max())


def assert_slot_ticks_add_up(out) -> None:
    """Every tick of every row is stepped once, on one of the two models: nothing lost or doubled
    through the refills and the phase changes."""
    _, r = out["adaptive"]
    ticks = int(np.asarray(r.state.ticks).astype(np.int64).sum())
    assert r.stage_s["full_slot_ticks"] + r.stage_s["free_slot_ticks"] == ticks
    assert 0 < r.stage_s["full_slot_ticks"] < 0.2 * ticks  # a body part is there for a few % of the time


def test_adaptive_agrees_with_uniform_on_paper_contacts():
    """A CI-sized subset of the paper grid's contact cases (6 rows; the full 72 in the slow tier),
    slots fewer than rows so refills and phase changes mix."""
    df = P.grid(policy=["effective_mass"], reaction=["stop", "avoid"], scenario=["+y:lower", "-z:hand", "-x:upper"])
    out = both(df, slots=4)
    assert_agree(out)
    assert_slot_ticks_add_up(out)
    assert np.asarray(out["adaptive"][0]["contact"]).all()


@pytest.mark.slow
def test_adaptive_agrees_with_uniform_on_the_whole_paper_grid():
    out = both(P.grid(policy=list(POLICIES), reaction=["stop", "avoid"], scenario=list(P.SCENARIOS)), slots=24)
    assert_agree(out)
    assert_slot_ticks_add_up(out)


def test_a_spawn_at_the_first_tick_steps_the_full_model_from_the_next():
    """trigger_progress 0: the body part appears at the end of the first tick, so every tick after it
    until the withdrawal runs the full model; the outcomes are the uniform path's."""
    df = P.grid(policy="effective_mass", reaction="stop", scenario=["+y:lower", "+y:hand"], trigger_progress=0.0)
    out = both(df, slots=2)
    assert_agree(out)
    assert np.asarray(out["adaptive"][0]["contact"]).all()
    assert_slot_ticks_add_up(out)


def test_a_body_part_left_on_the_contact_free_model_is_an_error(monkeypatch):
    """The engine checks, before every tick, that each slot about to step the contact-free model has
    its body part parked. A park that leaves it near the robot (a broken park) must not run on."""
    real = common.apply_human

    def broken_park(qpos, qvel, cmd, pose, meta, xp=np):
        qpos, qvel = real(qpos, qvel, cmd, pose, meta, xp)
        a = meta.human_qpos_adr
        parked = np.asarray(cmd) == rollout.HumanCmd.PARK
        qpos[parked, a:a + 3] = 0.5  # near the arm, not parked
        return qpos, qvel

    monkeypatch.setattr(mujoco_c, "apply_human", broken_park)
    prm = P.to_params(P.grid(policy="uniform", reaction="stop", scenario="+y:lower"))
    with pytest.raises(mujoco_c.ContactFreeStepError, match="not parked"):
        backends.run(prm, rollout.SimConfig(), backend="mujoco", stepping="adaptive")
    backends.run(prm, rollout.SimConfig(max_time_s=0.5), backend="mujoco", stepping="uniform")  # uniform: no check


def test_stepping_options_are_checked():
    with pytest.raises(InputError, match="stepping"):
        mujoco_c.MujocoOptions(stepping="fast")
    with pytest.raises(InputError, match="coarse_substeps"):
        mujoco_c.MujocoOptions(stepping="adaptive", coarse_substeps=0)


def test_a_sweep_takes_stepping_on_mujoco_only(tmp_path):
    from skinjax.sweeps import runner, sweep

    with pytest.raises(InputError) as e:
        sweep.run("examples/tiny.toml", out=str(tmp_path / "r"), backend="mjx", dry_run=True,
                  options={"stepping": "adaptive"})
    assert e.value.field == "--stepping" and not (tmp_path / "r").exists()
    # adaptive is part of the run (another hash); uniform, the default, is the run of before
    cfg = rollout.SimConfig()
    assert runner._physics_options({"stepping": "uniform"}, cfg) == {}
    assert runner._physics_options({"stepping": "adaptive"}, cfg) == {"stepping": "adaptive"}
