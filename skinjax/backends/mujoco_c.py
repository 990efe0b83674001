"""MuJoCo C backend: physics on all CPU cores through ``mujoco.rollout`` (one MjModel per rollout,
so masses and springs can differ), kinematics from MuJoCo C, one jitted ``vmap(rollout.step)``
per control tick. The CPU default."""
from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import functools
import os
import threading
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skinjax import kinematics, rollout
from skinjax.backends.common import (
    EngineStalled,
    ProgressGuard,
    apply_human,
    longest_first,
    reduce_sensors,
    sensing_torques,
)
from skinjax.model import load_model, set_human
from skinjax.rollout import HumanCmd, Record, RolloutParams, SimConfig
from skinjax.rollout.types import ContactType


@dataclasses.dataclass
class Result:
    """Per-rollout ``rollout.Record``s in row order (numpy) plus optional per-tick traces
    (``rollout.TRACE_FIELDS``, each (B, ticks, ...)); ``stage_s`` (MuJoCo C only): wall seconds per
    stage summed over the slot groups (physics, post, refill) and the group ticks run."""

    state: Record
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None
    stage_s: dict[str, float] | None = None


class TickView(NamedTuple):
    """The slots after one control tick (numpy, or JAX arrays for the controller state and kinematics).

    rows: (S,) row each slot runs, -1 free; state: (S, nstate) mjSTATE_FULLPHYSICS after the tick and
    the body part's spawn / park; cs: the controller ``State``; kin: the ``Kinematics`` it read;
    sens: the tick's ``TickSensors``; models: one MjModel per slot."""

    rows: np.ndarray
    state: np.ndarray
    cs: rollout.State
    kin: kinematics.Kinematics
    sens: rollout.TickSensors
    models: list


def start_state(m, meta) -> tuple[mujoco.MjData, np.ndarray]:
    """MjData at the task's start pose (forward-computed) and its mjSTATE_FULLPHYSICS vector."""
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = meta.description.start_pose_rad
    mujoco.mj_forward(m, d)
    s0 = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return d, s0


def _compiled(cfg: SimConfig):
    """The model and the jitted per-tick functions of ``cfg``; one set for every time limit (the
    limit is an argument of ``step``), kept for the process: the tests and a sweep's chunks run
    a few configs many times, and a config evicted would compile again."""
    return _compiled_for(cfg.without_time_limit())


@functools.cache
def _compiled_for(cfg: SimConfig):
    m, meta = load_model(cfg.mass_set, cfg.robot_key)
    chain = kinematics.ArmChain(m, meta)
    step = jax.jit(jax.vmap(lambda s, kin, sens, p, limit: rollout.step(s, kin, sens, p, cfg, meta, limit),
                            in_axes=(0, 0, 0, 0, None)))
    init = jax.jit(jax.vmap(functools.partial(rollout.init, n_pads=meta.n_pads, cfg=cfg)))

    def kin_update(kin, qpos, qvel, stepped, unstable):
        # float64 as MuJoCo C's (traced and called under enable_x64), handed on in the controller's
        # dtype; slots not stepped keep theirs
        new = chain.arrays(qpos, qvel, chains=cfg.paper_compat, xp=jnp)
        new["q"] = jnp.where(unstable[:, None], jnp.nan, new["q"])
        pick = lambda old, v: jnp.where(stepped.reshape((-1,) + (1,) * (old.ndim - 1)), v.astype(old.dtype), old)
        return dataclasses.replace(kin, **{k: pick(getattr(kin, k), v) for k, v in new.items()})

    return m, meta, chain, step, init, jax.jit(kin_update)


@jax.jit
def _refill(cs, kin, cs0, kin0, free, params, rows):
    """Freed slots back to the initial controller state and kinematics, and every slot's params
    gathered by row: on the device, so a refill does not move the slots' state through numpy."""
    reset = lambda x, x0: jnp.where(free.reshape((-1,) + (1,) * (x.ndim - 1)), x0, x)
    return (jax.tree_util.tree_map(reset, cs, cs0), jax.tree_util.tree_map(reset, kin, kin0),
            jax.tree_util.tree_map(lambda x: x[rows], params))


def last_constraint_force(g: _Slots, n: int, x0_spec) -> np.ndarray:
    """qfrc_constraint (n, nv) of each active slot's last substep of the tick: ``mujoco.rollout``
    records states and sensors only, so the forward of that substep (the state before it, its
    command) is run again on the group's first MjData (its threads are idle now). MJX keeps the
    same field of its last step."""
    d, out = g.datas[0], np.empty((n, g.datas[0].qfrc_constraint.size))
    before = g.st[:n, -2] if g.st.shape[1] > 1 else g.x0[:n]
    for k, s in enumerate(g.active):
        mujoco.mj_setState(g.models[s], d, before[k], x0_spec)
        d.ctrl[:] = g.ctrl[k, -1]
        mujoco.mj_forward(g.models[s], d)
        out[k] = d.qfrc_constraint
    return out


def default_groups(slots: int, nthread: int) -> int:
    """Slot groups ``run`` pipelines: one group's physics runs while the other's post runs. Needs
    cores to spare: on 2 cores 2 groups ran at 0.8x one (the physics already fills them). On a
    16-core host (``results/bench/sweep.json``, ``cpu_16``: 256 slots) 2 groups gave 0.45 of raw
    ``mujoco.rollout``, 1 group 0.32 and 4 groups 0.31 (the post of 4 groups contends for the GIL),
    so 2 from 8 threads, each of at least 64 slots."""
    return 1 if nthread < 8 else max(1, min(2, slots // 64))


def default_workers(rows: int, nthread: int) -> int:
    """Worker processes ``run`` splits a batch over: 1. On 2 cores 2 workers ran 1.04x one process
    (``results/bench/sweep.json``, ``cpu``); many cores are not measured yet."""
    return 1


def worker_share(slots: int | None, nthread: int, workers: int) -> tuple[int | None, int]:
    """Each worker's slots (None: all its rows) and MuJoCo threads."""
    return (None if slots is None else max(1, -(-slots // workers))), max(1, nthread // workers)


def _put_rows(out: Record | None, rec: Record, rows: np.ndarray, B: int, pick=slice(None)) -> Record:
    """``rec[pick]`` into rows ``rows`` of ``out`` (B rows, made on first use)."""
    if out is None:
        out = jax.tree_util.tree_map(lambda x: np.zeros((B,) + x.shape[1:], x.dtype), rec)
    for o, r in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(rec)):
        o[rows] = r[pick]
    return out


def _run_workers(params: RolloutParams, cfg: SimConfig, workers: int, nthread: int, slots: int | None,
                 groups: int | None, progress: Callable[[int], None] | None) -> Result:
    """``run`` over ``workers`` processes (``_c_worker``), each with its own controller (its own GIL
    and XLA runtime) and ``nthread // workers`` MuJoCo threads, on every ``workers``-th row of the
    longest-first queue."""
    import pickle
    import subprocess
    import sys
    import tempfile
    import warnings

    from skinjax.errors import InputError

    B = int(np.asarray(params.policy_id).shape[0])
    order = longest_first(params.task.v_max_m_s, B)
    shards = [np.sort(order[w::workers]) for w in range(workers)]
    per_slots, each = worker_share(slots, nthread, workers)
    counts = [0] * workers
    lock = threading.Lock()
    failed: list[BaseException] = []  # the first error of a progress reader (the caller's callback)

    def read(w: int, proc) -> None:  # one thread per worker: its finished-rollout counts
        for line in proc.stdout:  # drained to the end, so a worker never blocks on a full pipe
            with lock:
                try:
                    counts[w] = int(line)
                    if progress is not None and not failed:
                        progress(sum(counts))
                except Exception as e:  # raised in the caller's thread below
                    failed.append(e)

    # the package's own directory first: a worker imports the same skinjax as its caller
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + [x for x in [os.environ.get("PYTHONPATH")] if x]),
               SKINJAX_WORKER_PARENT=str(os.getpid()))
    with tempfile.TemporaryDirectory(prefix="skinjax-workers-") as tmp:
        procs, readers = [], []
        try:
            for w, idx in enumerate(shards):
                with open(f"{tmp}/{w}.in.pkl", "wb") as f:  # a file, not stdin: no write waits for a worker
                    pickle.dump(dict(params=jax.tree_util.tree_map(lambda x, i=idx: np.asarray(x)[i], params),
                                     cfg=cfg, nthread=each, slots=per_slots, groups=groups, workers=1), f)
                # its own session: Ctrl-C reaches the caller only, which ends the workers (below); a
                # worker whose caller was killed outright dies with it (_c_worker)
                with warnings.catch_warnings():  # JAX warns of any fork; this one execs at once
                    warnings.simplefilter("ignore", RuntimeWarning)
                    proc = subprocess.Popen([sys.executable, "-m", "skinjax._c_worker", f"{tmp}/{w}.in.pkl",
                                             f"{tmp}/{w}.pkl"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                            start_new_session=True, env=env)
                procs.append(proc)
                readers.append(threading.Thread(target=read, args=(w, proc), daemon=True))
                readers[-1].start()
            first_bad = None
            while first_bad is None and any(p.poll() is None for p in procs):  # a failure ends the call at once
                first_bad = next((w for w, p in enumerate(procs) if p.poll() not in (None, 0)), None)
                time.sleep(0.05)
            if first_bad is None:
                first_bad = next((w for w, p in enumerate(procs) if p.returncode != 0), None)
        finally:
            for proc in procs:  # interrupted or failed: no worker outlives the call
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for t in readers:  # every pipe ends once its worker has exited
                t.join()
        if failed:
            raise failed[0]

        def result(w: int):
            try:
                with open(f"{tmp}/{w}.pkl", "rb") as f:
                    return pickle.load(f)
            except (OSError, EOFError, pickle.UnpicklingError):
                return None

        if first_bad is not None:
            part = result(first_bad)
            if isinstance(part, InputError):
                raise part
            raise RuntimeError(f"MuJoCo C worker {first_bad} exited with status {procs[first_bad].returncode} "
                               "(its error is above)")
        parts = [result(w) for w in range(len(procs))]
        if any(p is None for p in parts):
            raise RuntimeError("a MuJoCo C worker wrote no result (its error is above)")
    out, stage_s = None, dict.fromkeys(parts[0][1], 0.0)
    for idx, (state, st) in zip(shards, parts):
        out = _put_rows(out, state, idx, B)
        for k, v in st.items():
            stage_s[k] += v
    return Result(out, params, None, stage_s)


class _Slots:
    """One group of slots stepped together: per slot a MjModel, the physics state, the controller
    state and the kinematics, plus the preallocated ``mujoco.rollout`` inputs and outputs of one
    tick, the group's own MjData per thread and its ``Rollout`` thread pool."""

    def __init__(self, n: int, m, s0, kin0, cs0, nstep: int, nthread: int):
        self.kin = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape[1:]), kin0)
        cs = jax.tree_util.tree_map(lambda x: np.repeat(x, n, axis=0), cs0)
        self.cs = dataclasses.replace(cs, done=np.ones(n, bool))  # every slot starts free
        self.state = np.tile(s0, (n, 1))
        self.models = [copy.copy(m) for _ in range(n)]
        self.row = np.full(n, -1)  # row each slot runs, -1: free
        self.p = None  # params of the slots' rows (on the device)
        self.active = np.zeros(0, int)
        self.st = np.empty((n, nstep, s0.size))
        self.sd = np.empty((n, nstep, m.nsensordata))
        self.ctrl = np.empty((n, nstep, m.nu))
        self.x0 = np.empty((n, s0.size))
        self.datas = [mujoco.MjData(m) for _ in range(nthread)]
        self.nthread = nthread


def check_options(slots: int | None = None, groups: int | None = None, nthread: int | None = None,
                  workers: int | None = None, **_) -> None:
    """``run``'s counts checked before anything runs (one ``InputError`` for the first bad one)."""
    from skinjax.errors import InputError

    for name, v in (("slots", slots), ("groups", groups), ("nthread", nthread), ("workers", workers)):
        if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
            raise InputError(name, f"must be an integer >= 1 (got {v!r})")


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), *, nthread: int | None = None,
        slots: int | None = None, groups: int | None = None, progress: Callable[[int], None] | None = None,
        trace: bool = False, on_tick: Callable[[TickView], None] | None = None, workers: int | None = None) -> Result:
    """Run a batch on MuJoCo C. ``params`` fields are numpy arrays with a leading batch axis.

    nthread: MuJoCo threads (default: all cores). slots: rollouts stepped together (default: all
    rows); a slot whose rollout is done takes the next row, longest first (``common.longest_first``),
    so no batch waits for its slowest row.
    groups: the slots split into this many groups, each stepped by its own Python thread, so one
    group's physics (GIL released) overlaps the others' sensors, kinematics and controller
    (default ``default_groups``; 1 with ``trace`` or ``on_tick``).
    progress: called with the count of finished rollouts. trace: per-tick traces (all rows at once).
    on_tick: called after every control tick with a ``TickView`` of the slots (``skinjax run`` paces,
    shows and records a rollout through it: the same per-tick code path as any batch).
    workers: processes the rows are split over (every ``workers``-th row of the longest-first queue
    each), each running this function with its share of the threads and slots
    (``worker_share``), so the controllers run in parallel (default ``default_workers``; 1 with
    ``trace`` or ``on_tick``).
    Results (``Record``s) come back in row order; slots, groups and workers change no integer outcome,
    and a float metric at most in its last float32 bits (XLA:CPU vectorises the controller by batch
    size, and the rounding of a batch of 64 can differ from one of 216).

    Per tick and group: the active slots' physics on the MuJoCo threads, then for all of them at
    once the sensor reduction, the kinematics (``kinematics.ArmChain``, jitted in float64), one jitted
    ``vmap(rollout.step)`` and spawn / park; Python loops only over rows that finish or start.
    """
    from mujoco import rollout as mj_rollout

    B = int(np.asarray(params.policy_id).shape[0])
    check_options(slots=slots, groups=groups, nthread=nthread, workers=workers)
    nthread = nthread or os.cpu_count() or 1
    W = 1 if (trace or on_tick is not None) else min(workers or default_workers(B, nthread), B)
    if W > 1:
        return _run_workers(params, cfg, W, nthread, slots, groups, progress)
    m, meta, chain, step, init, kin_update = _compiled(cfg)
    S = B if (slots is None or trace) else min(slots, B)
    G = 1 if (trace or on_tick is not None) else min(groups or default_groups(S, nthread), S)
    d, s0 = start_state(m, meta)
    qa, va = 1, 1 + m.nq  # FULLPHYSICS layout: time, qpos, qvel, ...
    kin0 = kinematics.from_mujoco(m, d, meta)
    cs0 = jax.tree_util.tree_map(
        np.asarray, init(jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (1,) + np.shape(x)), kin0)))
    # kinematics on the device in the controller's dtype (float64 numpy into a float32 jit is
    # converted leaf by leaf in Python on every call)
    kin0_dev = jax.device_put(jax.tree_util.tree_map(lambda x: np.asarray(x)[None], kin0))
    cs0_dev, params_dev = jax.device_put((cs0, params))
    # equal groups: one compiled step for all (a few free slots more than asked at most)
    gs = [_Slots(-(-S // G), m, s0, kin0_dev, cs0, cfg.substeps, nthread) for _ in range(G)]
    out = None  # Records of finished rows, filled as they finish
    # rows in the order slots take them; with a slot per row (traces too: slot = row) in row order
    queue = longest_first(params.task.v_max_m_s, B) if S < B else np.arange(B)
    next_row = n_done = 0  # next_row: position in the queue
    banked = np.zeros(B, bool)
    lock = threading.Lock()  # the row queue, ``out`` and ``progress``
    stop = threading.Event()  # another group failed or the caller was interrupted
    dt_phys = m.opt.timestep
    rows: list[dict] = []
    ctrl_spec = mujoco.mjtState.mjSTATE_CTRL.value
    full_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    torques = sensing_torques(meta)  # no skin: the joint torques of each tick (docs/method.md §15.3)
    limit = rollout.time_limit(cfg)

    def bank_and_refill(g: _Slots) -> None:
        nonlocal out, next_row, n_done
        finished = np.asarray(g.cs.done) & (g.row >= 0)
        with lock:
            if finished.any():  # bank finished rows, free their slots
                rec = jax.tree_util.tree_map(np.asarray, rollout.record(g.cs))
                out = _put_rows(out, rec, g.row[finished], B, finished)
                banked[g.row[finished]] = True
                n_done += int(finished.sum())
                g.row[finished] = -1
                if progress is not None:
                    progress(n_done)
            free = np.nonzero(g.row < 0)[0][:len(queue) - next_row]
            new_rows = queue[next_row:next_row + free.size]
            next_row += free.size
        if free.size:  # refill from the queue
            g.row[free] = new_rows
            for s, i in zip(free, new_rows):  # one MjModel per slot
                g.models[s].opt.disableflags = m.opt.disableflags  # the servos on again (passive_arm)
                hp = params.human
                set_human(g.models[s], meta, float(hp.mass_kg[i]), float(hp.stiffness_n_m[i]),
                          float(hp.pad_stiffness_n_m[i]), bool(hp.contact_type[i] == ContactType.QUASI_STATIC))
            g.state[free] = s0
            mask = np.zeros(g.row.size, bool)
            mask[free] = True
            g.cs, g.kin, g.p = _refill(g.cs, g.kin, cs0_dev, kin0_dev, mask, params_dev, np.maximum(g.row, 0))
        done, qd_cmd = jax.device_get((g.cs.done, g.cs.qd_cmd))
        g.active = np.nonzero(~done & (g.row >= 0))[0]
        n = g.active.size
        g.ctrl[:n] = qd_cmd[g.active][:, None, :]
        g.x0[:n] = g.state[g.active]

    def physics(g: _Slots, runner) -> None:
        """One control tick of the group's active rollouts on the MuJoCo threads."""
        n = g.active.size
        if n:
            runner.rollout([g.models[i] for i in g.active], g.datas, g.x0[:n], g.ctrl[:n], control_spec=ctrl_spec,
                           skip_checks=True, nstep=cfg.substeps, state=g.st[:n], sensordata=g.sd[:n])

    def post(g: _Slots) -> None:
        """Sensors, kinematics, controller and spawn / park after the physics tick."""
        active, n = g.active, g.active.size
        last = g.st[:n, -1, :]
        # MuJoCo C resets unstable data (time jumps back): mark as non-finite (np.isclose, inlined)
        expected_t = g.x0[:n, 0] + cfg.substeps * dt_phys
        unstable = ~(np.abs(last[:, 0] - expected_t) <= 1e-9 + 1e-5 * np.abs(expected_t)) | ~np.isfinite(
            last).all(axis=1)
        g.state[active] = last
        qfrc = last_constraint_force(g, n, full_spec) if torques else None
        red = reduce_sensors(g.sd[:n], meta, dt_phys, cfg.contact_threshold_n, qfrc_constraint=qfrc)
        sens = jax.tree_util.tree_map(lambda v: np.zeros((g.row.size,) + v.shape[1:], np.float32), red)  # idle: 0
        for full, part in zip(jax.tree_util.tree_leaves(sens), jax.tree_util.tree_leaves(red)):
            full[active] = part
        stepped, bad = np.zeros(g.row.size, bool), np.zeros(g.row.size, bool)
        stepped[active], bad[active[unstable]] = True, True
        with jax.enable_x64(True):  # kinematics of all stepped rollouts at once, jitted
            g.kin = kin_update(g.kin, g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv], stepped, bad)
        g.cs = step(g.cs, g.kin, sens, g.p, limit)
        cmd, pose = jax.device_get((g.cs.human.cmd, g.cs.human.pose))
        g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv] = apply_human(
            g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv], cmd, pose.astype(np.float64), meta)
        if cfg.passive_arm:  # servos off from the spawn on (SimConfig.passive_arm)
            for s in np.nonzero(cmd == HumanCmd.SPAWN)[0]:
                g.models[s].opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
        if trace:
            rows.append({k: np.array(v) for k, v in rollout.trace_row(g.cs, g.kin).items()})
        if on_tick is not None:
            on_tick(TickView(g.row, g.state, g.cs, g.kin, sens, g.models))

    stage_s = {"physics": 0.0, "post": 0.0, "refill": 0.0, "ticks": 0}

    def unbanked() -> np.ndarray:
        return np.flatnonzero(~banked)

    def work(g: _Slots) -> None:
        clock = time.perf_counter
        acc = dict.fromkeys(stage_s, 0.0)
        guard = ProgressGuard(cfg.n_ticks)
        with mj_rollout.Rollout(nthread=g.nthread) as runner:
            bank_and_refill(g)
            while (g.row >= 0).any() and not stop.is_set():
                guard.update(n_done, 1, unbanked)
                t0 = clock()
                physics(g, runner)
                t1 = clock()
                post(g)
                t2 = clock()
                bank_and_refill(g)
                acc["physics"] += t1 - t0
                acc["post"] += t2 - t1
                acc["refill"] += clock() - t2
                acc["ticks"] += 1
        with lock:
            for k, v in acc.items():
                stage_s[k] += v

    if G == 1:
        work(gs[0])
    else:
        with concurrent.futures.ThreadPoolExecutor(G, thread_name_prefix="skinjax-slots") as pool:
            futures = [pool.submit(work, g) for g in gs]
            try:
                for f in concurrent.futures.as_completed(futures):
                    f.result()  # the first failure, at once
            finally:
                stop.set()
    if not banked.all():  # the slots ran dry with rows the queue never handed out
        raise EngineStalled(unbanked(), stage_s["ticks"])
    traces = {k: np.stack([r[k] for r in rows], axis=1) for k in rollout.TRACE_FIELDS} if trace else None
    return Result(out, params, traces, stage_s)
