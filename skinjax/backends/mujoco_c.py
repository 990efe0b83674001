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

import skinjax.system
from skinjax import defaults as D, kinematics, rollout
from skinjax.backends import scheduler
from skinjax.backends.common import (
    PARK_QPOS,
    ContactFreeStepError,
    apply_human,
    options_of,
    reduce_sensors,
    sensing_torques,
)
from skinjax.backends.result import Result
from skinjax.contacts import set_human
from skinjax.rollout import HumanCmd, Record, RolloutParams, SimConfig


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


def _step_fns(cfg: SimConfig):
    """The model and the jitted per-tick functions of ``cfg``; one set for every time limit (the
    limit is an argument of ``step``), kept for the process: the tests and a sweep's chunks run
    a few configs many times, and a config evicted would compile again. Keyed by the System's digest
    too: an edited robot or task file is another model."""
    key = cfg.without_time_limit()
    return _compiled_for(key, skinjax.system.build(key).digest)


@functools.cache
def _compiled_for(cfg: SimConfig, digest: str):
    system = skinjax.system.build(cfg)
    m, meta = system.model, system.meta
    chain = kinematics.ArmChain(m, meta)
    step = jax.jit(jax.vmap(lambda s, kin, sens, p, limit: rollout.step(s, kin, sens, p, system, limit),
                            in_axes=(0, 0, 0, 0, None)))
    init = jax.jit(jax.vmap(functools.partial(rollout.init, system=system)))

    def kin_update(kin, qpos, qvel, stepped, unstable):
        # float64 as MuJoCo C's (traced and called under enable_x64), handed on in the controller's
        # dtype; slots not stepped keep theirs; the chains' fields only where the estimation reads them
        new = chain.arrays(qpos, qvel, chains=system.estimation.chains, xp=jnp)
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


def last_constraint_force(g: _Slots, slots: np.ndarray, st: np.ndarray, x0: np.ndarray, ctrl: np.ndarray,
                          x0_spec) -> np.ndarray:
    """qfrc_constraint (n, nv) of each of ``slots``' last substep of the tick (``st``, ``x0``, ``ctrl``:
    their rollout buffers, n rows): ``mujoco.rollout`` records states and sensors only, so the forward
    of that substep (the state before it, its command) is run again on the group's first MjData (its
    threads are idle now). MJX keeps the same field of its last step."""
    n = slots.size
    d, out = g.datas[0], np.empty((n, g.datas[0].qfrc_constraint.size))
    before = st[:n, -2] if st.shape[1] > 1 else x0[:n]
    for k, s in enumerate(slots):
        mujoco.mj_setState(g.models[s], d, before[k], x0_spec)
        d.ctrl[:] = ctrl[k, -1]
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


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the OS tells it, else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def check_options(given: dict) -> None:
    """The options a sweep was given (``Backend.check_options``), against this machine: ``workers`` at
    most the cores this process may use (``usable_cores``), since each worker gets its share of the
    cores, at least one. ``InputError`` naming the option."""
    from skinjax.errors import InputError

    cores = usable_cores()
    if given.get("workers", 0) > cores:
        raise InputError("workers", f"must be at most {cores}, the cores this process may use "
                                    f"(got {given['workers']})")


@dataclasses.dataclass(frozen=True)
class MujocoOptions:
    """``run``'s options, checked when made (one ``InputError`` for the first bad count).

    Attributes:
        nthread: MuJoCo threads (None: all cores).
        slots: rollouts stepped together (None: all rows); a slot whose rollout is done takes the
            next row of the queue (``scheduler``), longest first, so no batch waits for its slowest row.
        groups: the slots split into this many groups, each stepped by its own Python thread, so one
            group's physics (GIL released) overlaps the others' sensors, kinematics and controller
            (None: ``default_groups``; 1 with ``trace`` or ``on_tick``).
        progress: called with the count of finished rollouts.
        trace: per-tick traces (all rows at once, a slot per row).
        on_tick: called after every control tick with a ``TickView`` of the slots (``skinjax run``
            paces, shows and records a rollout through it: the same per-tick code path as any batch).
        workers: processes the rows are split over (every ``workers``-th row of the longest-first
            queue each), each running ``run`` with its share of the threads and slots
            (``worker_share``), so the controllers run in parallel (None: ``default_workers``; 1
            with ``trace`` or ``on_tick``).
        stepping: ``"uniform"``: every tick on the full model at its step; ``"adaptive"``: while no
            body part is present, a slot steps the contact-free model at ``coarse_substeps`` per
            tick (docs/method.md §12.1).
        coarse_substeps: physics steps per tick of the contact-free phases (None:
            ``defaults.COARSE_SUBSTEPS``).
    """

    nthread: int | None = None
    slots: int | None = None
    groups: int | None = None
    progress: Callable[[int], None] | None = None
    trace: bool = False
    on_tick: Callable[[TickView], None] | None = None
    workers: int | None = None
    stepping: str = "uniform"
    coarse_substeps: int | None = None

    def __post_init__(self):
        from skinjax.errors import InputError

        for name in ("slots", "groups", "nthread", "workers", "coarse_substeps"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InputError(name, f"must be an integer >= 1 (got {v!r})")
        if self.stepping not in D.STEPPINGS:
            raise InputError("stepping", f"unknown {self.stepping!r}; choose one of {', '.join(D.STEPPINGS)}")


class _ProgressReader:
    """The finished-rollout counts worker processes print, summed for the caller's ``progress``
    (one reader thread per worker).

    Attributes:
        counts: the last count of each worker.
        progress: the caller's callback (None: counts are only drained).
        failed: the first error ``progress`` raised, re-raised in the caller's thread.
        lock: guards ``counts``, ``failed`` and the calls of ``progress``.
    """

    def __init__(self, workers: int, progress: Callable[[int], None] | None):
        self.counts, self.progress = [0] * workers, progress
        self.failed: list[BaseException] = []
        self.lock = threading.Lock()

    def read(self, w: int, proc) -> None:
        for line in proc.stdout:  # drained to the end, so a worker never blocks on a full pipe
            with self.lock:
                try:
                    self.counts[w] = int(line)
                    if self.progress is not None and not self.failed:
                        self.progress(sum(self.counts))
                except Exception as e:  # raised in the caller's thread
                    self.failed.append(e)


def _worker_env() -> dict:
    # the package's own directory first: a worker imports the same skinjax as its caller
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return dict(os.environ, PYTHONPATH=os.pathsep.join([root] + [x for x in [os.environ.get("PYTHONPATH")] if x]),
                SKINJAX_WORKER_PARENT=str(os.getpid()))


def _start_worker(args_path: str, result_path: str, env: dict):
    import subprocess
    import sys
    import warnings

    # its own session: Ctrl-C reaches the caller only, which ends the workers (``_wait_workers``); a
    # worker whose caller was killed outright dies with it (_c_worker)
    with warnings.catch_warnings():  # JAX warns of any fork; this one execs at once
        warnings.simplefilter("ignore", RuntimeWarning)
        return subprocess.Popen([sys.executable, "-m", "skinjax._c_worker", args_path, result_path],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, start_new_session=True, env=env)


def _first_failed(procs: list) -> int | None:
    """Wait for the workers; the first that exited with an error (at once, not after the others), or None."""
    while any(p.poll() is None for p in procs):
        bad = next((w for w, p in enumerate(procs) if p.poll() not in (None, 0)), None)
        if bad is not None:
            return bad
        time.sleep(0.05)
    return next((w for w, p in enumerate(procs) if p.returncode != 0), None)


def _load(path: str):
    """A worker's pickled result, or None if it wrote none."""
    import pickle

    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError):
        return None


def _run_workers(params: RolloutParams, cfg: SimConfig, opts: MujocoOptions, workers: int, nthread: int) -> Result:
    """``run`` over ``workers`` processes (``_c_worker``), each with its own controller (its own GIL
    and XLA runtime) and ``nthread // workers`` MuJoCo threads, on every ``workers``-th row of the
    longest-first queue."""
    import pickle
    import shutil

    from skinjax._reaper import start_reaper
    from skinjax.errors import InputError
    from skinjax.files import scratch_dir

    B = int(np.asarray(params.policy_id).shape[0])
    order = scheduler.longest_first(params.task.v_max_m_s, B)
    shards = [np.sort(order[w::workers]) for w in range(workers)]
    per_slots, each = worker_share(opts.slots, nthread, workers)
    share = MujocoOptions(nthread=each, slots=per_slots, groups=opts.groups, workers=1, stepping=opts.stepping,
                          coarse_substeps=opts.coarse_substeps)
    reader, env = _ProgressReader(workers, opts.progress), _worker_env()
    # named by its owner (``files.scratch_dir``): removed here on every exit, by its reaper when this
    # process is killed outright (``_reaper.start_reaper``), and, as a last resort, by the next
    # call's sweep of those whose owner is gone
    tmp = scratch_dir("skinjax-workers")
    reaper = start_reaper(tmp)
    try:
        procs, readers = [], []
        try:
            for w, idx in enumerate(shards):
                with open(f"{tmp}/{w}.in.pkl", "wb") as f:  # a file, not stdin: no write waits for a worker
                    pickle.dump(dict(params=jax.tree_util.tree_map(lambda x, i=idx: np.asarray(x)[i], params),
                                     cfg=cfg, options=share), f)
                procs.append(_start_worker(f"{tmp}/{w}.in.pkl", f"{tmp}/{w}.pkl", env))
                readers.append(threading.Thread(target=reader.read, args=(w, procs[-1]), daemon=True))
                readers[-1].start()
            first_bad = _first_failed(procs)  # a failure ends the call at once
        finally:
            for proc in procs:  # interrupted or failed: no worker outlives the call
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for t in readers:  # every pipe ends once its worker has exited
                t.join()
        if reader.failed:
            raise reader.failed[0]
        if first_bad is not None:
            part = _load(f"{tmp}/{first_bad}.pkl")
            if isinstance(part, InputError):
                raise part
            raise RuntimeError(f"MuJoCo C worker {first_bad} exited with status {procs[first_bad].returncode} "
                               "(its error is above)")
        parts = [_load(f"{tmp}/{w}.pkl") for w in range(len(procs))]
        if any(p is None for p in parts):
            raise RuntimeError("a MuJoCo C worker wrote no result (its error is above)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        reaper.kill()
        reaper.wait()
    out = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *(state for state, _ in parts))
    stage_s = {k: sum(st[k] for _, st in parts) for k in parts[0][1]}
    return Result(scheduler.in_row_order(out, B, np.concatenate(shards)), params, None, stage_s)


class _Slots:
    """One group of slots stepped together: per slot a MjModel, the physics state, the controller
    state and the kinematics, plus the preallocated ``mujoco.rollout`` inputs and outputs of one
    tick, the group's own MjData per thread and its ``Rollout`` thread pool.

    Attributes:
        kin, cs: the slots' ``Kinematics`` and controller ``State`` (JAX arrays once stepped).
        state: (S, nstate) mjSTATE_FULLPHYSICS of each slot.
        models: one MjModel per slot (its row's body part and spring).
        row: (S,) the row each slot runs, -1 free (the scheduler's slot table).
        p: the params of the slots' rows (on the device).
        active: the slots stepped this tick (running, not done).
        st, sd, ctrl, x0: ``mujoco.rollout``'s states, sensor data, controls and initial states.
        n_full: the first ``n_full`` of ``active`` step the full model; the others (adaptive
            stepping) the contact-free one, with their own buffers ``st_c, sd_c, ctrl_c``.
        coarse: (S,) bool, the slot's MjModel is set to the contact-free phase.
        datas: the group's MjData, one per MuJoCo thread.
        nthread: the group's MuJoCo threads.
    """

    def __init__(self, n: int, m, s0, kin0, cs0, nstep: int, nthread: int, nstep_c: int = 0):
        self.kin = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape[1:]), kin0)
        cs = jax.tree_util.tree_map(lambda x: np.repeat(x, n, axis=0), cs0)
        self.cs = dataclasses.replace(cs, done=np.ones(n, bool))  # every slot starts free
        self.state = np.tile(s0, (n, 1))
        self.models = [copy.copy(m) for _ in range(n)]
        self.row = np.full(n, -1)
        self.p = None
        self.active = np.zeros(0, int)
        self.st = np.empty((n, nstep, s0.size))
        self.sd = np.empty((n, nstep, m.nsensordata))
        self.ctrl = np.empty((n, nstep, m.nu))
        self.x0 = np.empty((n, s0.size))
        self.n_full = 0
        self.coarse = np.zeros(n, bool)
        if nstep_c:
            self.st_c = np.empty((n, nstep_c, s0.size))
            self.sd_c = np.empty((n, nstep_c, m.nsensordata))
            self.ctrl_c = np.empty((n, nstep_c, m.nu))
        self.datas = [mujoco.MjData(m) for _ in range(nthread)]
        self.nthread = nthread


STAGES = ("physics", "post", "refill")


class _Engine:
    """One run's physics and controller on MuJoCo C: what its slot groups share (the model, the
    jitted per-tick functions, the start state, the rows' params on the device) and one group's
    control tick: physics, then ``post`` (sensors, kinematics, controller, spawn / park), then the
    scheduler's cycle and the reset of the slots it refilled.

    Attributes:
        params, cfg: the rows and the config run.
        m, meta: the model and its description.
        step, init, kin_update: the jitted controller step, its initial state, the kinematics.
        s0: the start state (mjSTATE_FULLPHYSICS); cs0: the initial controller state (one row, numpy).
        cs0_dev, kin0_dev, params_dev: the initial state and kinematics and the rows' params on the device.
        limit: the time limit (``rollout.time_limit``).
        torques: the robot is sensed by its joint torques (their constraint force is recomputed).
        qa, va: qpos and qvel in the FULLPHYSICS layout (time, qpos, qvel, ...).
    """

    def __init__(self, params: RolloutParams, cfg: SimConfig, stepping: str = "uniform",
                 coarse_substeps: int | None = None):
        self.params, self.cfg = params, cfg
        self.adaptive = stepping == "adaptive"
        self.nstep_c = (coarse_substeps or D.COARSE_SUBSTEPS) if self.adaptive else 0
        self.m, self.meta, _, self.step, self.init, self.kin_update = _step_fns(cfg)
        m, meta = self.m, self.meta
        d, self.s0 = start_state(m, meta)
        self.qa, self.va = 1, 1 + m.nq
        kin0 = kinematics.from_mujoco(m, d, meta)
        self.cs0 = jax.tree_util.tree_map(
            np.asarray, self.init(jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (1,) + np.shape(x)), kin0)))
        # kinematics on the device in the controller's dtype (float64 numpy into a float32 jit is
        # converted leaf by leaf in Python on every call)
        self.kin0_dev = jax.device_put(jax.tree_util.tree_map(lambda x: np.asarray(x)[None], kin0))
        self.cs0_dev, self.params_dev = jax.device_put((self.cs0, params))
        self.torques = sensing_torques(meta)  # no skin: the joint torques of each tick (docs/method.md §15.3)
        self.limit = rollout.time_limit(cfg)
        # the contact-free phase: the same model with contacts off (only pad-body-part contacts
        # exist, docs/method.md §1; joint limits stay) at the coarse step, the tick's length kept
        self.dt_full = float(m.opt.timestep)
        self.dt_c = self.dt_full * cfg.substeps / self.nstep_c if self.adaptive else self.dt_full
        self.park = np.asarray(PARK_QPOS[:3])
        self.human_pos = slice(self.qa + meta.human_qpos_adr, self.qa + meta.human_qpos_adr + 3)
        self.phase_ticks = np.zeros(2, np.int64)  # slot-ticks stepped on the (full, contact-free) model
        self.phase_lock = threading.Lock()  # the groups' threads count into it

    def slots(self, n: int, nthread: int) -> _Slots:
        return _Slots(n, self.m, self.s0, self.kin0_dev, self.cs0, self.cfg.substeps, nthread, self.nstep_c)

    def record(self) -> Record:
        """A slot table's ``Record`` layout (one row): what the scheduler banks."""
        return rollout.record(self.cs0)

    def cycle(self, g: _Slots, queue: scheduler.HostQueue) -> None:
        """The scheduler banks the group's done slots and refills the free ones; the refilled slots
        reset; the next tick's inputs of the active slots."""
        g.row, take = queue.cycle(g.row, np.asarray(g.cs.done),
                                  lambda: jax.tree_util.tree_map(np.asarray, rollout.record(g.cs)))
        if take.any():
            self.reset(g, take)
        if not self.adaptive:
            done, qd_cmd = jax.device_get((g.cs.done, g.cs.qd_cmd))
            g.active = np.nonzero(~done & (g.row >= 0))[0]
            n = g.n_full = g.active.size
            g.ctrl[:n] = qd_cmd[g.active][:, None, :]
            g.x0[:n] = g.state[g.active]
            return
        done, qd_cmd, spawned, removed = jax.device_get((g.cs.done, g.cs.qd_cmd, g.cs.human.spawned,
                                                         g.cs.human.removed))
        run = ~done & (g.row >= 0)
        # present from the tick after the spawn (the body part is placed before it) until the tick
        # after its withdrawal (parked before it): exact events of the rollout, no guess
        present = spawned & ~removed
        full, free = np.nonzero(run & present)[0], np.nonzero(run & ~present)[0]
        bad = free[(g.state[free, self.human_pos] != self.park).any(axis=1)]
        if bad.size:
            raise ContactFreeStepError(f"rows {g.row[bad].tolist()}: the body part is not parked but the slot "
                                       "would step the contact-free model")
        self.set_phase(g, full, False)
        self.set_phase(g, free, True)
        g.active, g.n_full = np.concatenate([full, free]), full.size
        nf, n = full.size, g.active.size
        g.ctrl[:nf] = qd_cmd[full][:, None, :]
        g.ctrl_c[:n - nf] = qd_cmd[free][:, None, :]
        g.x0[:n] = g.state[g.active]
        with self.phase_lock:
            self.phase_ticks += (nf, n - nf)

    def set_phase(self, g: _Slots, slots: np.ndarray, coarse: bool) -> None:
        """The slots' MjModels to the contact-free phase (contacts off, the coarse step) or back."""
        off = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        for s in slots[g.coarse[slots] != coarse]:  # only the slots that change phase
            o = g.models[s].opt
            o.disableflags = (o.disableflags | off) if coarse else (o.disableflags & ~off)
            o.timestep = self.dt_c if coarse else self.dt_full
            g.coarse[s] = coarse

    def reset(self, g: _Slots, take: np.ndarray) -> None:
        """The refilled slots at the start: their rows' MjModels, the start state, the initial
        controller state and kinematics; every slot's params gathered by row."""
        hp = self.params.human
        for s in np.flatnonzero(take):  # one MjModel per slot
            i = g.row[s]
            g.models[s].opt.disableflags = self.m.opt.disableflags  # the servos on again (passive_arm), contacts on
            g.models[s].opt.timestep = self.dt_full
            g.coarse[s] = False
            set_human(g.models[s], self.meta, float(hp.mass_kg[i]), float(hp.stiffness_n_m[i]),
                      float(hp.pad_stiffness_n_m[i]), int(hp.contact_type[i]))
        g.state[take] = self.s0
        g.cs, g.kin, g.p = _refill(g.cs, g.kin, self.cs0_dev, self.kin0_dev, take, self.params_dev,
                                   np.maximum(g.row, 0))

    def physics(self, g: _Slots, runner) -> None:
        """One control tick of the group's active rollouts on the MuJoCo threads."""
        n, nf = g.active.size, g.n_full
        if nf:
            runner.rollout([g.models[i] for i in g.active[:nf]], g.datas, g.x0[:nf], g.ctrl[:nf],
                           control_spec=mujoco.mjtState.mjSTATE_CTRL.value, skip_checks=True,
                           nstep=self.cfg.substeps, state=g.st[:nf], sensordata=g.sd[:nf])
        if n > nf:  # adaptive stepping: the contact-free slots at the coarse step
            runner.rollout([g.models[i] for i in g.active[nf:]], g.datas, g.x0[nf:n], g.ctrl_c[:n - nf],
                           control_spec=mujoco.mjtState.mjSTATE_CTRL.value, skip_checks=True,
                           nstep=self.nstep_c, state=g.st_c[:n - nf], sensordata=g.sd_c[:n - nf])

    def post(self, g: _Slots) -> TickView:
        """Sensors, kinematics, controller and spawn / park after the physics tick."""
        cfg, meta, m, qa, va = self.cfg, self.meta, self.m, self.qa, self.va
        active, n, nf = g.active, g.active.size, g.n_full
        dt_phys = self.dt_full
        last = g.st[:nf, -1, :] if n == nf else np.concatenate([g.st[:nf, -1, :], g.st_c[:n - nf, -1, :]])
        # MuJoCo C resets unstable data (time jumps back): mark as non-finite (np.isclose, inlined);
        # both phases advance one tick
        expected_t = g.x0[:n, 0] + cfg.substeps * dt_phys
        unstable = ~(np.abs(last[:, 0] - expected_t) <= 1e-9 + 1e-5 * np.abs(expected_t)) | ~np.isfinite(
            last).all(axis=1)
        g.state[active] = last
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        qfrc = last_constraint_force(g, active[:nf], g.st, g.x0, g.ctrl, spec) if self.torques else None
        red = reduce_sensors(g.sd[:nf], meta, dt_phys, cfg.contact_threshold_n, qfrc_constraint=qfrc)
        if n > nf:  # the contact-free slots' sensors, reduced over their coarse substeps
            qfrc_c = (last_constraint_force(g, active[nf:], g.st_c, g.x0[nf:], g.ctrl_c, spec)
                      if self.torques else None)
            red_c = reduce_sensors(g.sd_c[:n - nf], meta, self.dt_c, cfg.contact_threshold_n, qfrc_constraint=qfrc_c)
            red = jax.tree_util.tree_map(lambda a, b: np.concatenate([a, b]), red, red_c)
        sens = jax.tree_util.tree_map(lambda v: np.zeros((g.row.size,) + v.shape[1:], np.float32), red)  # idle: 0
        for full, part in zip(jax.tree_util.tree_leaves(sens), jax.tree_util.tree_leaves(red)):
            full[active] = part
        stepped, bad = np.zeros(g.row.size, bool), np.zeros(g.row.size, bool)
        stepped[active], bad[active[unstable]] = True, True
        with jax.enable_x64(True):  # kinematics of all stepped rollouts at once, jitted
            g.kin = self.kin_update(g.kin, g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv], stepped, bad)
        g.cs = self.step(g.cs, g.kin, sens, g.p, self.limit)
        cmd, pose = jax.device_get((g.cs.human.cmd, g.cs.human.pose))
        g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv] = apply_human(
            g.state[:, qa:qa + m.nq], g.state[:, va:va + m.nv], cmd, pose.astype(np.float64), meta)
        if cfg.passive_arm:  # servos off from the spawn on (SimConfig.passive_arm)
            for s in np.nonzero(cmd == HumanCmd.SPAWN)[0]:
                g.models[s].opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
        return TickView(g.row, g.state, g.cs, g.kin, sens, g.models)

    def serve(self, g: _Slots, queue: scheduler.HostQueue, observers: list, stop: threading.Event) -> dict:
        """Step group ``g`` until the queue and its slots are empty (or ``stop``); ``observers`` see
        every tick's ``TickView``. Returns the group's seconds per stage and its ticks."""
        from mujoco import rollout as mj_rollout

        clock = time.perf_counter
        acc = dict.fromkeys(STAGES, 0.0) | {"ticks": 0}
        guard = scheduler.ProgressGuard(self.cfg.n_ticks)
        with mj_rollout.Rollout(nthread=g.nthread) as runner:
            self.cycle(g, queue)
            while (g.row >= 0).any() and not stop.is_set():
                guard.update(queue.n_done, 1, queue.unfinished)
                t0 = clock()
                self.physics(g, runner)
                t1 = clock()
                view = self.post(g)
                for see in observers:
                    see(view)
                t2 = clock()
                self.cycle(g, queue)
                acc["physics"] += t1 - t0
                acc["post"] += t2 - t1
                acc["refill"] += clock() - t2
                acc["ticks"] += 1
        return acc


def _run_groups(groups: list[_Slots], serve: Callable[[_Slots, threading.Event], dict]) -> dict:
    """``serve`` each slot group, one Python thread each (with one group: in this thread), the
    first failure raised at once and the other groups stopped. Returns the stage seconds summed."""
    stop = threading.Event()  # another group failed or the caller was interrupted
    if len(groups) == 1:
        parts = [serve(groups[0], stop)]
    else:
        with concurrent.futures.ThreadPoolExecutor(len(groups), thread_name_prefix="skinjax-slots") as pool:
            futures = [pool.submit(serve, g, stop) for g in groups]
            try:
                for f in concurrent.futures.as_completed(futures):
                    f.result()  # the first failure, at once
            finally:
                stop.set()
        parts = [f.result() for f in futures]
    return {k: sum(p[k] for p in parts) for k in (*STAGES, "ticks")}


class _Trace:
    """Per-tick traces (``rollout.trace_row``) of a run with a slot per row (slot = row).

    Attributes:
        rows: one dict of the slots' trace fields per tick.
    """

    def __init__(self):
        self.rows: list[dict] = []

    def add(self, v: TickView) -> None:
        self.rows.append({k: np.array(x) for k, x in rollout.trace_row(v.cs, v.kin).items()})

    def stacked(self) -> dict[str, np.ndarray]:
        """Each field (B, ticks, ...)."""
        return {k: np.stack([r[k] for r in self.rows], axis=1) for k in rollout.TRACE_FIELDS}


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), opts: MujocoOptions | None = None,
        **kw) -> Result:
    """Run a batch on MuJoCo C with ``opts`` (``MujocoOptions``; or its fields as keywords).
    ``params`` fields are numpy arrays with a leading batch axis.

    Results (``Record``s) come back in row order; slots, groups and workers change no integer outcome,
    and a float metric at most in its last float32 bits (XLA:CPU vectorises the controller by batch
    size, and the rounding of a batch of 64 can differ from one of 216).

    Per tick and group (``_Engine``): the active slots' physics on the MuJoCo threads, then for all
    of them at once the sensor reduction, the kinematics (``kinematics.ArmChain``, jitted in
    float64), one jitted ``vmap(rollout.step)`` and spawn / park, then the shared slot scheduler
    (``scheduler.HostQueue``); Python loops only over rows that finish or start.
    """
    opts = options_of(MujocoOptions, opts, kw)
    B = int(np.asarray(params.policy_id).shape[0])
    nthread = opts.nthread or os.cpu_count() or 1
    watched = opts.trace or opts.on_tick is not None  # every tick seen in order: one process, one group
    W = 1 if watched else min(opts.workers or default_workers(B, nthread), B)
    if W > 1:
        return _run_workers(params, cfg, opts, W, nthread)
    S = B if (opts.slots is None or opts.trace) else min(opts.slots, B)
    G = 1 if watched else min(opts.groups or default_groups(S, nthread), S)
    eng = _Engine(params, cfg, opts.stepping, opts.coarse_substeps)
    # rows in the order slots take them; with a slot per row (traces too: slot = row) in row order
    queue = scheduler.HostQueue(scheduler.longest_first(params.task.v_max_m_s, B) if S < B else np.arange(B), B,
                                eng.record(), opts.progress)
    trace = _Trace() if opts.trace else None
    observers = [f for f in (trace and trace.add, opts.on_tick) if f is not None]
    # equal groups: one compiled step for all (a few free slots more than asked at most)
    groups = [eng.slots(-(-S // G), nthread) for _ in range(G)]
    stage_s = _run_groups(groups, lambda g, stop: eng.serve(g, queue, observers, stop))
    if eng.adaptive:
        stage_s["full_slot_ticks"], stage_s["free_slot_ticks"] = (int(x) for x in eng.phase_ticks)
    return Result(queue.result(stage_s["ticks"]), params, trace.stacked() if trace else None, stage_s)
