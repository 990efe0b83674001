"""The sweep engine's slot refill: the same rows as lock-step, on both backends, on 1 or 4 devices."""
import os
import pickle
import subprocess
import sys

import jax
import numpy as np
import pandas as pd
import pytest

from skinjax import params as P, rollout
from skinjax.backends import mjx, mujoco_c, scheduler
from skinjax.backends.common import EngineStalled, ProgressGuard
from skinjax.errors import InputError


def _same(a, b, prm, rtol=0.0):
    ra, rb = rollout.results(a.state, prm), rollout.results(b.state, prm)
    for k in ra:
        x, y = np.asarray(ra[k]), np.asarray(rb[k])
        if x.dtype.kind == "f" and rtol:
            np.testing.assert_allclose(y, x, rtol=rtol, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(y, x, err_msg=k)


def _mujoco_refill_equals_lockstep(prm, cfg):
    lock = mujoco_c.run(prm, cfg)
    _same(lock, mujoco_c.run(prm, cfg, slots=3), prm)
    # slot groups stepped by their own threads take rows from one queue in whatever order they
    # free up: the same results (3 groups of 2 slots, so the queue is shared while rows remain)
    _same(lock, mujoco_c.run(prm, cfg, slots=5, groups=3), prm)
    return np.asarray(lock.state.ticks)


def test_mujoco_refill_equals_lockstep_for_rollouts_of_many_lengths():
    # the queue refilled many times, with contacts and both reactions: 0.25 m/s rows end at the
    # time limit (300 ticks), 1.5 m/s ones after 246-258, a non-finite row in its first tick
    df = P.grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid"], scenario="+y:hand",
                v_max_m_s=[0.25, 1.5]).assign(trigger_progress=0.2, trigger_jitter=0.0)
    prm = P.to_params(df)
    prm.task.v_max_m_s[2] = np.nan
    ticks = _mujoco_refill_equals_lockstep(prm, rollout.SimConfig(max_time_s=3.0))
    assert ticks.tolist() == [300, ticks[1], 1, ticks[3], 300, ticks[5], 300, ticks[7]]
    assert 240 < ticks[1::2].min() and ticks[1::2].max() < 260, ticks


@pytest.mark.slow
def test_mujoco_refill_equals_lockstep_for_rollouts_10x_apart():
    # 0.1 m/s rollouts run the full 25 s (2.2 k ticks), 1 m/s ones end after 270-500 ticks
    df = P.grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid"], scenario=["+y:hand", "-x:lower"],
                v_max_m_s=[0.1, 1.0])
    ticks = _mujoco_refill_equals_lockstep(P.to_params(df), rollout.SimConfig(max_time_s=25.0))
    assert ticks.max() >= 4 * ticks.min() and ticks[df.v_max_m_s.to_numpy() == 1.0].max() * 4 < ticks.max()


def test_mujoco_worker_processes_give_the_same_rows():
    # every 2nd row of the longest-first queue to each of 2 processes (their own controller and
    # MuJoCo threads): the rows come back in row order, bit for bit, with progress up to all rows
    df = P.grid(policy=["uniform", "effective_mass"], reaction=["stop"], scenario=["+y:hand", "-x:lower", "none"],
                v_max_m_s=[0.5, 1.0])
    prm, cfg = P.to_params(df), rollout.SimConfig(max_time_s=1.5)
    # the reference at each worker's slot count (2): the workers load its compiled step from the
    # session's compile cache instead of compiling it again
    one, seen = mujoco_c.run(prm, cfg, slots=2), []
    two = mujoco_c.run(prm, cfg, slots=4, workers=2, progress=seen.append)
    _same(one, two, prm)
    assert seen == sorted(seen) and seen[-1] == len(df)
    with pytest.raises(InputError) as e:  # checked before any worker starts
        mujoco_c.run(prm, cfg, workers=2, groups=2.5)
    assert e.value.field == "groups"
    e = pickle.loads(pickle.dumps(InputError("groups", "must be an integer")))  # as a worker hands it back
    assert (e.field, e.reason, str(e)) == ("groups", "must be an integer", "groups: must be an integer")


def _workers_under(tmp) -> list[int]:
    """Pids of the worker processes whose arguments live under ``tmp``."""
    pids = []
    for d in os.listdir("/proc"):
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read().decode(errors="replace")
        except OSError:
            continue
        if "skinjax._c_worker" in cmd and str(tmp) in cmd:
            pids.append(int(d))
    return pids


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_workers_exit_when_their_caller_is_killed(tmp_path):
    # SIGKILL runs no finally: the workers themselves notice the caller is gone
    import signal
    import time

    script = ("from skinjax import params as P, rollout\nfrom skinjax.backends import mujoco_c\n"
              "prm = P.to_params(P.grid(policy='uniform', scenario='none', v_max_m_s=0.1, rep=[0, 1]))\n"
              "mujoco_c.run(prm, rollout.SimConfig(max_time_s=60.0), workers=2)\n")
    caller = subprocess.Popen([sys.executable, "-c", script], env=dict(os.environ, TMPDIR=str(tmp_path)),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    def threads(pid):
        try:
            return int(next(x for x in open(f"/proc/{pid}/status") if x.startswith("Threads:")).split()[1])
        except (OSError, StopIteration):
            return 0

    try:
        t = time.monotonic()  # armed: a worker arms the signal before it imports JAX, whose threads show it
        while not (len(_workers_under(tmp_path)) == 2 and all(threads(w) > 4 for w in _workers_under(tmp_path))):
            assert time.monotonic() - t < 120, "the workers did not start"
            time.sleep(0.2)
    finally:
        caller.send_signal(signal.SIGKILL)
        caller.wait()
    t = time.monotonic()
    while _workers_under(tmp_path) and time.monotonic() - t < 3:
        time.sleep(0.05)
    assert not _workers_under(tmp_path), "a worker outlived its killed caller by 3 s"


@pytest.fixture(scope="module")
def mjx_rows():
    """Four MJX rollouts; row 1 turns non-finite in its first tick, so it ends 10x sooner than the
    others and its slot is refilled (CPU MJX is slow: a short horizon keeps this test small). The
    batch shape of test_backends_agree's lock-step run: one compile for both."""
    prm = P.to_params(P.grid(policy=["uniform", "effective_mass"], scenario=["+y:hand", "none"]))
    prm.task.v_max_m_s[1] = np.nan
    return prm, rollout.SimConfig(max_time_s=0.1)


@pytest.fixture(scope="module")
def mjx_refill(mjx_rows):
    prm, cfg = mjx_rows
    return mjx.run(prm, cfg, slots=2, chunk_ticks=4)


@pytest.mark.slow  # MJX compiles for ~4 min on a slow 2-core CPU: the default tier keeps its C twin above
@pytest.mark.xdist_group("mjx")
def test_mjx_refill_equals_lockstep(mjx_rows, mjx_refill):
    prm, cfg = mjx_rows
    lock = mjx.run(prm, cfg, refill=False, chunk_ticks=4)
    np.testing.assert_array_equal(mjx_refill.state.ticks, [10, 1, 10, 10])
    assert mjx_refill.state.nonfinite.tolist() == [False, True, False, False]
    _same(lock, mjx_refill, prm, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.xdist_group("mjx")
def test_a_refill_that_stops_handing_out_rows_raises_naming_them(mjx_rows, mjx_refill, monkeypatch):
    """An off-by-one in the queue (one row never handed out): the loop would wait forever for it;
    the progress guard raises within the time limit's worth of chunks and names the row. The same
    compiled functions as ``mjx_refill`` (the queue sizes are an argument)."""
    prm, _ = mjx_rows
    cfg = rollout.SimConfig(max_time_s=0.05)  # the limit is an argument: no new compile
    order, _, _ = mjx.device_queues(prm.task.v_max_m_s, 4, 1)
    real = mjx._device_rows
    monkeypatch.setattr(mjx, "_device_rows", lambda B, n: real(B, n) - 1)
    with pytest.raises(EngineStalled) as e:
        mjx.run(prm, cfg, slots=2, chunk_ticks=4)
    assert e.value.rows.tolist() == [int(order[-1])]  # the queue's last (shortest) row
    # the C backend's queue one row short: its slots run dry and the row is named, not left as zeros
    monkeypatch.setattr(scheduler, "longest_first", lambda v, n: np.arange(n)[:-1])
    with pytest.raises(EngineStalled) as e:
        mujoco_c.run(prm, cfg, slots=2)
    assert e.value.rows.tolist() == [3]


def test_progress_guard_counts_ticks_since_a_row_last_finished():
    g = ProgressGuard(n_ticks=10, slack_ticks=2)
    g.update(0, 4, lambda: [7])
    for _ in range(3):  # 12 ticks with no row finished: the limit, not past it
        g.update(0, 4, lambda: [7])
    g.update(1, 4, lambda: [7])  # a row finished: counting starts again
    for _ in range(3):
        g.update(1, 4, lambda: [7])
    with pytest.raises(EngineStalled, match="no progress for 16 ticks; 2 rows not finished: 7, 9"):
        g.update(1, 4, lambda: [7, 9])


@pytest.mark.parametrize("B, n_dev", [(1, 1), (4, 1), (5, 4), (8, 4), (11, 3)])
def test_device_queues_hand_every_row_to_one_device_longest_first(B, n_dev):
    """What sharding adds to the one-device engine (its 4-device run is in the slow tier): each row
    in exactly one queue, queues within one row of each other, longest first within each, real rows
    before the padding, and the table back in row order."""
    v = np.random.default_rng(B).uniform(0.1, 2.0, B)
    order, n_rows, rows = mjx.device_queues(v, B, n_dev)
    assert order.shape == (n_dev * rows,) and n_rows.sum() == B and n_rows.max() - n_rows.min() <= 1
    q = order.reshape(n_dev, rows)
    assert sorted(order[order < B].tolist()) == list(range(B))
    for k in range(n_dev):
        real = q[k, :n_rows[k]]
        assert (real < B).all() and (q[k, n_rows[k]:] >= B).all()
        assert np.all(np.diff(v[real]) >= 0)  # slowest (longest) first
    np.testing.assert_array_equal(order[scheduler.row_positions(order, B)], np.arange(B))


SHARDED = """
import sys, numpy as np, pandas as pd
from skinjax import params as P, rollout
from skinjax.backends import mjx
import jax
assert len(jax.local_devices()) == 4
prm = P.to_params(P.grid(policy=["uniform", "effective_mass"], scenario=["+y:hand", "none"]))
prm.task.v_max_m_s[1] = np.nan
res = mjx.run(prm, rollout.SimConfig(max_time_s=0.1), slots=2, chunk_ticks=4, devices=4)
pd.DataFrame(rollout.results(res.state, prm)).to_parquet(sys.argv[1])
"""


@pytest.mark.slow
def test_mjx_sharded_over_4_devices_equals_1(mjx_rows, mjx_refill, tmp_path):
    prm, _ = mjx_rows
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    out = tmp_path / "sharded.parquet"
    subprocess.run([sys.executable, "-c", SHARDED, str(out)], env=env, check=True, timeout=1200)
    four = pd.read_parquet(out)
    one = pd.DataFrame(rollout.results(mjx_refill.state, prm))
    pd.testing.assert_frame_equal(four, one, check_exact=False, rtol=1e-5)


@pytest.mark.parametrize("kw, field", [(dict(slots=0), "slots"), (dict(chunk_ticks=-5), "chunk_ticks"),
                                       (dict(devices=len(jax.local_devices()) + 1), "devices"),
                                       (dict(slots=2.5), "slots"), (dict(impl="cuda"), "impl"),
                                       (dict(solver_iterations=0), "solver_iterations"),
                                       (dict(ls_iterations=True), "ls_iterations")])
def test_bad_engine_settings(kw, field):
    prm = P.to_params(P.grid())
    with pytest.raises(InputError) as e:
        mjx.run(prm, **kw)
    assert e.value.field == field
    if field == "slots":
        with pytest.raises(InputError):
            mujoco_c.run(prm, **kw)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_bad_worker_count(workers):
    with pytest.raises(InputError) as e:
        mujoco_c.run(P.to_params(P.grid()), workers=workers)
    assert e.value.field == "workers"


def test_solver_caps_reach_the_model(monkeypatch):
    seen = []
    monkeypatch.setattr(mjx, "_run_refill", lambda params, cfg, opts: seen.append(opts.solver))
    prm = P.to_params(P.grid(policy=["uniform"], scenario=["none"]))
    mjx.run(prm, solver_iterations=2)
    mjx.run(prm, solver_iterations=1, ls_iterations=4)
    mjx.run(prm)
    assert seen == [(2, None), (1, 4), None]
    mx = mjx._stages(rollout.SimConfig(), "jax", (1, 4))[0]
    assert (mx.opt.iterations, mx.opt.ls_iterations) == (1, 4)
    mx = mjx._stages(rollout.SimConfig(), "jax", (2, None))[0]
    assert (mx.opt.iterations, mx.opt.ls_iterations) == (2, 8)  # a cap not given keeps the model's (4 / 8)
