"""Phase-adaptive stepping on the MuJoCo C backend (docs/method.md §12.1): the full model at 0.5 ms
while a body part is present, a contact-free model at the coarse step otherwise. Against the
uniform path on the same rows: identical discrete outcomes and floats within the convergence
study's 2 % criterion (measured on the paper grid: 0.2 % at most); a body part present on the
contact-free model is caught by the engine."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from skinjax import backends, params as P, rollout, system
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


def test_a_sweep_takes_stepping_and_refuses_it_where_mjx_cannot(tmp_path):
    from skinjax.sweeps import runner, sweep

    with pytest.raises(InputError) as e:
        sweep.run("examples/tiny.toml", out=str(tmp_path / "r"), backend="mjx", dry_run=True,
                  options={"stepping": "adaptive", "solver_iterations": 1})
    assert e.value.field == "--stepping" and not (tmp_path / "r").exists()
    with pytest.raises(InputError, match="stepping"):
        backends.make_options("mjx", {"stepping": "adaptive", "refill": False})
    # adaptive is part of the run (another hash); uniform, the default, is the run of before
    cfg = rollout.SimConfig()
    assert runner._physics_options({"stepping": "uniform"}, cfg) == {}
    assert runner._physics_options({"stepping": "adaptive"}, cfg) == {"stepping": "adaptive"}


def test_an_adaptive_mjx_sweep_chunk_spreads_its_contact_pool_over_more_slots(monkeypatch):
    """A 262,144-row MJX chunk runs 65,536 slots adaptive (its contact pool is latency-bound) and
    32,768 uniform: 4 and 8 rows per slot."""
    from skinjax.sweeps import runner

    seen = []

    class Stop(Exception):
        pass

    def capture(params, cfg, backend=None, **opts):
        seen.append(opts["slots"])
        raise Stop

    monkeypatch.setattr(backends, "run", capture)
    monkeypatch.setattr(backends, "jax_device_count", lambda: 1)
    df = pd.DataFrame({"seed": np.arange(backends.get("mjx").sweep_chunk)})
    for stepping in ("adaptive", "uniform", None):
        with pytest.raises(Stop):
            runner.run_frame(df, backend="mjx", options={"stepping": stepping} if stepping else None,
                             params=object())
    assert seen == [65_536, 32_768, 32_768]


def test_migration_keeps_present_rollouts_on_the_contact_pool_and_loses_no_row():
    """MJX's chunk-boundary migration (``mjx.migration_order``) over random mixes of 3 contact-pool
    and 4 contact-free slots: the result is a permutation (no row lost or doubled); a rollout whose
    body part is present never leaves the contact pool, a held one (present on the contact-free
    pool) moves in while there is room, and a running rollout without one leaves the contact pool
    only to make that room."""
    import jax.numpy as jnp

    from skinjax.backends.mjx import migration_order

    n_f, n_c = 3, 4
    EMPTY, DONE, RUNNING, PRESENT = range(4)
    rng = np.random.default_rng(0)
    for _ in range(300):
        kf, kc = rng.integers(0, 4, n_f), rng.integers(0, 4, n_c)
        rf, rc = np.where(kf == EMPTY, -1, np.arange(n_f)), np.where(kc == EMPTY, -1, 100 + np.arange(n_c))
        order = np.asarray(migration_order(jnp.asarray(rf), jnp.asarray(kf == DONE), jnp.asarray(kf == PRESENT),
                                           jnp.asarray(rc), jnp.asarray(kc == DONE), jnp.asarray(kc == PRESENT)))
        assert sorted(order) == list(range(n_f + n_c))
        rows, kind = np.concatenate([rf, rc]), np.concatenate([kf, kc])
        assert sorted(rows[order][rows[order] >= 0]) == sorted(rows[rows >= 0])
        new_f = kind[order[:n_f]]
        assert set(np.flatnonzero(kf == PRESENT)) <= set(order[:n_f])
        assert (new_f == PRESENT).sum() == min((kind == PRESENT).sum(), n_f)
        left = [k for k in order[n_f:] if k < n_f and kf[k] == RUNNING]  # moved out of the contact pool
        if left:
            assert (new_f == PRESENT).sum() + (new_f == RUNNING).sum() == n_f
            assert all(order[:n_f][new_f == RUNNING] < n_f)  # only contact-pool ones kept beside the present
            assert (new_f == PRESENT).sum() > (kf == PRESENT).sum()  # displaced by a held one


def _mjx_rows() -> pd.DataFrame:
    """Contacts early in the first phase with both reactions, and two spawns at the first tick (held
    from tick 1 on), over ``MJX_CFG``'s 2 s: MJX on the CPU steps ~200x slower than MuJoCo C."""
    df = P.grid(policy=["effective_mass"], reaction=["stop", "avoid"], scenario=["+y:lower", "+y:hand"],
                trigger_progress=0.2)
    first = P.grid(policy="effective_mass", reaction="stop", scenario=["+y:lower", "+y:hand"], trigger_progress=0.0)
    return pd.concat([df, first], ignore_index=True)


MJX_POOLS = dict(slots=4, contact_slots=1)  # 3 contact-free slots, 1 contact slot: rollouts wait for it
MJX_CFG = rollout.SimConfig(max_time_s=2.0)


@pytest.mark.slow
@pytest.mark.xdist_group("mjx_adaptive")
def test_mjx_pools_agree_with_the_c_backend_and_lose_no_tick():
    """MJX's two slot pools (one compile, ~7 min on 2 cores) against the C backend's adaptive path
    on the same 6 rows: identical discrete outcomes, floats within the 2 % criterion (float32
    against float64); every tick of every row stepped once on one pool or the other; rollouts held
    for the single contact slot (the hold path runs), none stepping contact-free unparked."""
    prm = P.to_params(_mjx_rows())
    cfg = MJX_CFG
    r = backends.run(prm, cfg, backend="mjx", stepping="adaptive", **MJX_POOLS)
    c = backends.run(prm, cfg, backend="mujoco", stepping="adaptive", slots=4)
    out = {"uniform": (rollout.results(c.state, prm), c), "adaptive": (rollout.results(r.state, prm), r)}
    assert_agree(out)
    ticks = int(np.asarray(r.state.ticks).astype(np.int64).sum())
    st = r.stage_s
    assert st["full_slot_ticks"] + st["free_slot_ticks"] == ticks
    assert st["held_slot_ticks"] > 0 and 0 < st["present_slot_ticks"] <= st["full_slot_ticks"]
    assert np.asarray(out["adaptive"][0]["contact"]).all()


@pytest.mark.slow
@pytest.mark.xdist_group("mjx_adaptive")
def test_mjx_a_contact_free_slot_with_its_body_part_near_the_arm_is_an_error(monkeypatch):
    """The chunk counts contact-free ticks stepped with the body part not parked and the engine
    raises on any: here the contact-free pool's body parts are moved next to the arm before every
    chunk (the compiled chunk of the test above, reused)."""
    from skinjax.backends import mjx

    real = mjx._adaptive_fns
    meta = system.build(MJX_CFG).meta
    a = meta.human_qpos_adr

    def unparked(*args, **kw):
        engine = real(*args, **kw)
        chunk = engine.chunk

        def moved(carry, table, limit):
            free = carry.free
            data = free.data.replace(qpos=free.data.qpos.at[:, a:a + 3].set(0.5))
            return chunk(carry._replace(free=free._replace(data=data)), table, limit)

        return engine._replace(chunk=moved)

    monkeypatch.setattr(mjx, "_adaptive_fns", unparked)
    with pytest.raises(common.ContactFreeStepError, match="not parked"):
        backends.run(P.to_params(_mjx_rows()), MJX_CFG, backend="mjx", stepping="adaptive", **MJX_POOLS)


def test_the_contact_free_model_keeps_one_pair_and_the_joint_limits():
    """MJX's contact-free model: one pad-body-part pair (MJX's touch sensors need a contact), the
    tick's length at the coarse step, the joint limits kept; a model with no such pair is refused."""
    import copy

    from skinjax import system

    m = system.build(rollout.SimConfig()).model
    mc = common.contact_free_model(m, 20, 5)
    assert mc.opt.timestep == pytest.approx(m.opt.timestep * 4)

    def pairs(model):
        ct, ca, body = (np.asarray(x) for x in (model.geom_contype, model.geom_conaffinity, model.geom_bodyid))
        i, j = np.triu_indices(model.ngeom, 1)
        return int(((((ct[i] & ca[j]) | (ct[j] & ca[i])) != 0) & (body[i] != body[j])).sum())

    assert pairs(m) == 11 and pairs(mc) == 1  # the 11 pads against the body part, then one
    assert np.array_equal(mc.jnt_limited, m.jnt_limited) and np.array_equal(mc.jnt_range, m.jnt_range)
    none = copy.copy(m)
    none.geom_contype[:] = 0
    with pytest.raises(InputError, match="stepping"):
        common.contact_free_model(none, 20, 5)
