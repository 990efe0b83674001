"""One policy registry for the batch and the live path (``policies.Policy``, ``register``): every
registered policy gives the same levels through ``policies.thresholds`` (jitted, float32) and
``realtime.ThresholdEstimator`` (its numpy twin, or the jitted function), on the UR10e and the iiwa;
a policy added in one file (tests/example_policy.py) is selectable everywhere."""
import importlib
import json
import os
import pathlib
import sys

import jax
import numpy as np
import pytest

from skinjax import kinematics, params as P, policies, realtime
from skinjax.cli import main
from skinjax.errors import InputError

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # example_policy, however pytest imports
ROBOTS = ("nominal", "iiwa14")
# a user's robot as a description file (examples/robots/arm3): the live path reads it like a built-in
ARM3 = pathlib.Path(__file__).resolve().parents[1] / "examples" / "robots" / "arm3" / "arm3.toml"
N_STATES = 240
BUILTIN_IDS = {"uniform": 0, "body_parts": 1, "link_velocity": 2, "effective_mass": 3}
LIMIT_FRACTION = {"half_limit": 0.5}  # the force limit a policy judges by, as a fraction of force_limit_n


@pytest.fixture
def example():
    """tests/example_policy.py imported afresh (it registers at import), unregistered afterwards."""
    sys.modules.pop("example_policy", None)
    mod = importlib.import_module("example_policy")
    yield mod.POLICY
    policies.unregister(mod.POLICY.name)
    sys.modules.pop("example_policy", None)


def random_states(est, n=N_STATES, seed=0):
    """q within the joint ranges; qd up to the velocity limits, scaled down log-uniformly per state so
    that the forces spread over the three levels; some states with pads exactly at rest."""
    r, nj = est.meta.description, est.n_joints
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (n, nj)) * np.asarray(r.joint_range_rad)
    qd = rng.uniform(-1, 1, (n, nj)) * np.asarray(r.velocity_limit_rad_s) * 10 ** rng.uniform(-2, 0, (n, 1))
    qd[0] = 0.0  # every pad at rest
    for i in range(1, n, 10):  # only the distal joints move: the pads before them are exactly at rest
        qd[i, : 1 + i % (nj - 1)] = 0.0
    return q, qd


def batch(est, pid, q, qd):
    """``policies.thresholds`` on MuJoCo C kinematics, float32, jitted and vmapped (the batch path;
    the id traced, so ``evaluate`` dispatches with ``lax.switch`` as in a sweep)."""
    m, meta = est.m, est.meta
    stack = jax.tree_util.tree_map(lambda x: x.astype(np.float32), kinematics.from_mujoco_states(m, meta, q, qd))
    f = jax.jit(jax.vmap(lambda p, k: policies.thresholds(p, k, meta, est.params), in_axes=(None, 0)))
    return jax.tree_util.tree_map(np.asarray, f(np.int32(pid), stack))


def live(est, q, qd):
    outs = [est.update(qi, qdi) for qi, qdi in zip(q, qd)]
    return policies.PolicyOutput(*(np.stack([getattr(o, f) for o in outs]) for f in
                                   ("levels", "force_n", "effective_mass_kg", "speed_m_s")))


def assert_same(got, ref, est, what):
    """Levels equal, except pads whose float32 force lies within 1e-5 relative of F_lim or F_lim/2
    (rounding may put them either side; counted, < 1 %); forces, masses, speeds within 2e-5."""
    f_lim = LIMIT_FRACTION.get(est.policy, 1.0) * est.live_params.force_limit_n
    near = np.zeros(ref.levels.shape, bool)
    for boundary in (f_lim, 0.5 * f_lim):
        near |= np.abs(ref.force_n - boundary) <= 1e-5 * boundary
    assert near.sum() < 0.01 * near.size, f"{what}: {near.sum()} pads on a level boundary"
    assert np.array_equal(got.levels[~near], ref.levels[~near]), what
    for field in ("force_n", "effective_mass_kg", "speed_m_s"):
        a, b = getattr(got, field), getattr(ref, field)
        assert np.array_equal(np.isnan(a), np.isnan(b)), f"{what}: {field}"
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=2e-5, atol=1e-6, err_msg=f"{what}: {field}")
    return int(near.sum())


@pytest.mark.parametrize("robot", [*ROBOTS, pytest.param(str(ARM3), id="arm3.toml", marks=pytest.mark.skipif(
    not ARM3.exists(), reason="no examples/robots/arm3"))])
def test_every_registered_policy_live_equals_batch(robot, example):
    q, qd = None, None
    for name in policies.POLICIES:  # the example too: its live path is the jitted function
        est = realtime.ThresholdEstimator(realtime.PolicySetting(name), system=realtime.served_system(robot))
        assert (est.pads is None) == (policies.POLICIES[name].live is None)
        if q is None:
            q, qd = random_states(est)
        ref = batch(est, policies.policy_id(name), q, qd)
        got = live(est, q, qd)
        if name in ("uniform", "body_parts"):
            assert np.array_equal(got.levels, ref.levels), name  # no estimate, no boundary: equal everywhere
        assert_same(got, ref, est, f"{robot} {name}")
        if name in ("link_velocity", "effective_mass", "half_limit"):
            assert set(np.unique(ref.levels)) == {0, 1, 2}, name  # the states exercise every level
            assert got.levels[0].tolist() == [0] * est.meta.n_pads  # at rest: no direction, level 0
        if policies.POLICIES[name].live is not None:  # the jitted fallback of a twin's policy: the same
            jitted = realtime.ThresholdEstimator(realtime.PolicySetting(name), system=est.system, use_twin=False)
            assert jitted.pads is None
            assert_same(live(jitted, q[:40], qd[:40]), policies.PolicyOutput(
                *(x[:40] for x in (ref.levels, ref.force_n, ref.effective_mass_kg, ref.speed_m_s))), jitted,
                f"{robot} {name} jitted")


@pytest.mark.parametrize("use_twin", [True, False])
def test_iiwa_wrong_joint_count_fails_safe(use_twin):
    est = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass"), system=realtime.served_system("iiwa14"),
                                      use_twin=use_twin)
    assert est.n_joints == 7 and est.joint_names[0] == "iiwa_joint_1" and est.meta.n_pads == 5
    qd = np.full(7, 0.8)
    good = est.update(est.start_pose_rad, qd)
    assert good.levels.tolist() != [0] * 5
    for q, v in ((est.start_pose_rad[:6], qd[:6]), (est.start_pose_rad, np.append(qd, 0.1)), (np.zeros(0), qd),
                 (np.where(np.arange(7) == 3, np.nan, est.start_pose_rad), qd), ("not numbers", qd)):
        assert est.update(q, v).levels.tolist() == [0] * 5
    assert est.update(est.start_pose_rad, qd, stamp_s=0.0, now_s=1.0).levels.tolist() == [0] * 5  # stale
    assert est.update(est.start_pose_rad, qd).levels.tolist() == good.levels.tolist()


def test_a_policy_in_one_file_is_selectable_everywhere(example):
    name = example.name
    assert example.live is None
    pid = policies.policy_id(name)
    assert pid == len(policies.POLICIES) - 1 and list(policies.POLICIES)[pid] == name
    assert {n: policies.policy_id(n) for n in BUILTIN_IDS} == BUILTIN_IDS  # the built-ins keep their ids
    assert policies.policy_id("Half-Limit") == pid
    # the parameter table: a choice of the policy column, and its id in the rollouts' params
    assert name in P.COLUMNS["policy"].choices and name in P.COLUMNS["policy"].valid_range()
    prm = P.to_params(P.grid(policy=[name, "effective_mass"], reaction="stop", scenario="+y:hand"))
    assert np.asarray(prm.policy_id).tolist() == [pid, BUILTIN_IDS["effective_mass"]]
    # the live path: the jitted batch function, the same levels as the batch path on random states
    est = realtime.ThresholdEstimator(realtime.PolicySetting(name))
    assert est.pads is None and est.policy_id == pid
    q, qd = random_states(est, n=40, seed=3)
    ref = batch(est, pid, q, qd)
    assert_same(live(est, q, qd), ref, est, name)
    # half the limit: never a less sensitive level than EFFECTIVE_MASS
    em = batch(est, BUILTIN_IDS["effective_mass"], q, qd)
    assert np.all(ref.levels <= em.levels) and np.any(ref.levels < em.levels)


def test_registry_refuses_duplicates_and_keeps_the_built_ins():
    assert "half_limit" not in policies.POLICIES and list(policies.POLICIES)[:4] == list(BUILTIN_IDS)
    dup = policies.Policy("effective_mass", policies.effective_mass)
    with pytest.raises(InputError, match="already registered") as e:
        policies.register(dup)
    assert e.value.field == "policy"
    with pytest.raises(InputError, match="policy: .*built in"):
        policies.unregister("uniform")
    for bad in (policies.effective_mass, policies.Policy("Bad Name", policies.uniform),
                policies.Policy("no_fn", None)):
        with pytest.raises(InputError):
            policies.register(bad)
    with pytest.raises(TypeError):
        policies.POLICIES["sneaky"] = policies.uniform  # read-only: a policy is added with register only
    assert list(policies.POLICIES) == list(BUILTIN_IDS)


def test_an_id_not_registered_here_fails_safe():
    """An id from a process with more policies: level 0 and no estimate, not the clamped last policy."""
    est = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass"))
    q, qd = random_states(est, n=8, seed=5)
    n = len(policies.POLICIES)
    out = batch(est, n, q, qd)
    assert (out.levels == 0).all() and np.isnan(out.force_n).all() and np.isnan(out.effective_mass_kg).all()
    assert np.isfinite(out.speed_m_s).all()
    assert np.array_equal(batch(est, n - 1, q, qd).levels, batch(est, 3, q, qd).levels)
    kin = est.kinematics(q[1], qd[1])
    for pid in (n, -1):
        with pytest.raises(InputError, match="policy: id"):
            policies.thresholds(pid, kin, est.meta, est.params)


# ----------------------------------------------------------------------------- skinjax serve
def serve_stdin(monkeypatch, capsys, lines, *argv):
    r, w = os.pipe()
    os.write(w, ("\n".join(lines) + "\n").encode())
    os.close(w)
    with open(r, "rb", buffering=0) as stdin:
        monkeypatch.setattr(sys, "stdin", type("Stdin", (), {"buffer": stdin})())
        rc = main(["serve", "--stdin", "--per-message", *argv])
    cap = capsys.readouterr()
    return rc, [json.loads(x) for x in cap.out.splitlines()], cap.err


def test_serve_refuses_an_unregistered_policy(capsys):
    for argv in (["serve", "--stdin", "--policy", "half_limit"], ["serve", "--policy", "nope"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("skinjax: error: policy: unknown "), err
    assert main(["serve", "--stdin", "--robot", "nosuch"]) == 2
    assert capsys.readouterr().err.startswith("skinjax: error: robot: unknown robot 'nosuch'")
    assert main(["serve", "--rtde", "192.0.2.1", "--robot", "iiwa14"]) == 2
    assert capsys.readouterr().err.startswith("skinjax: error: --rtde: ")


def test_serve_the_iiwa_and_a_registered_policy(monkeypatch, capsys, example):
    est = realtime.ThresholdEstimator(realtime.PolicySetting("half_limit"), system=realtime.served_system("iiwa14"))
    q, qd = est.start_pose_rad.tolist(), [0.3, 0.6, -0.5, 0.7, 0.4, -0.6, 0.5]
    want = est.update(q, qd).levels.tolist()
    names = list(est.joint_names)
    perm = [6, 0, 5, 1, 4, 2, 3]  # the message's order
    lines = [json.dumps({"t": 1.0, "q": q, "qd": qd}),
             json.dumps({"t": 2.0, "q": q[:6], "qd": qd[:6]}),  # the UR10e's count: malformed, skipped
             json.dumps({"t": 3.0, "name": [names[i] for i in perm], "q": [q[i] for i in perm],
                         "qd": [qd[i] for i in perm]})]
    rc, out, err = serve_stdin(monkeypatch, capsys, lines, "--robot", "iiwa14", "--policy", "half_limit")
    assert rc == 0, err
    fresh = [x for x in out if x["fresh"]]
    # the three lines arrive in one read: only the newest good state is answered (the first is superseded)
    assert [x["stamp_s"] for x in fresh] == [3.0]
    assert all(x["levels"] == want for x in fresh) and len(want) == 5 and want != [0] * 5
    assert out[-1]["levels"] == [0] * 5 and not out[-1]["fresh"]
    stats = json.loads(err.split("skinjax serve: stats ")[1])
    assert stats["malformed_by_reason"] == {"q": 1} and stats["superseded"] == 1
