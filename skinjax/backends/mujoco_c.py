"""MuJoCo C backend: physics on all CPU cores through ``mujoco.rollout`` (one MjModel per rollout,
so masses and springs can differ), kinematics from MuJoCo C, one jitted ``vmap(rollout.step)``
per control tick. The CPU default."""
from __future__ import annotations

import copy
import dataclasses
import functools
import os
from collections.abc import Callable

import jax
import mujoco
import numpy as np

from skinjax import kinematics, rollout
from skinjax.backends.common import apply_human, reduce_sensors
from skinjax.model import START_POSE_RAD, load_model, set_human
from skinjax.rollout import HumanCmd, Record, RolloutParams, SimConfig


@dataclasses.dataclass
class Result:
    """Per-rollout ``rollout.Record``s in row order (numpy) plus optional per-tick traces
    (``rollout.TRACE_FIELDS``, each (B, ticks, ...))."""

    state: Record
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None


@functools.lru_cache(maxsize=8)
def _compiled(cfg: SimConfig):
    m, meta = load_model(cfg.mass_set)
    step = jax.jit(jax.vmap(functools.partial(rollout.step, cfg=cfg, meta=meta)))
    init = jax.jit(jax.vmap(functools.partial(rollout.init, n_pads=meta.n_pads)))
    return m, meta, step, init


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), *, nthread: int | None = None,
        slots: int | None = None, progress: Callable[[int], None] | None = None, trace: bool = False) -> Result:
    """Run a batch on MuJoCo C. ``params`` fields are numpy arrays with a leading batch axis.

    nthread: MuJoCo threads (default: all cores). slots: rollouts stepped together (default: all
    rows); a slot whose rollout is done takes the next row, so no batch waits for its slowest row.
    progress: called with the count of finished rollouts. trace: per-tick traces (all rows at once).
    Results (``Record``s) come back in row order.
    """
    from mujoco import rollout as mj_rollout

    from skinjax.errors import InputError

    m, meta, step, init = _compiled(cfg)
    B = int(np.asarray(params.policy_id).shape[0])
    if slots is not None and not (isinstance(slots, int) and slots >= 1):
        raise InputError("slots", f"must be an integer >= 1 (got {slots!r})")
    S = B if (slots is None or trace) else min(slots, B)
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = START_POSE_RAD
    mujoco.mj_forward(m, d)
    s0 = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    qa, va = 1, 1 + m.nq  # FULLPHYSICS layout: time, qpos, qvel, ...
    kin0 = kinematics.from_mujoco(m, d, meta)
    tile = lambda x, n: np.broadcast_to(x, (n,) + np.shape(x)).copy()
    kin_b = jax.tree_util.tree_map(lambda x: tile(x, S), kin0)
    cs0 = jax.tree_util.tree_map(np.asarray, init(jax.tree_util.tree_map(lambda x: tile(x, 1), kin0)))
    cs = jax.tree_util.tree_map(lambda x: np.repeat(x, S, axis=0), cs0)
    cs = dataclasses.replace(cs, done=np.ones(S, bool))  # every slot starts free
    state = np.tile(s0, (S, 1))
    models = [copy.copy(m) for _ in range(S)]
    slot_row = np.full(S, -1)
    out = None  # Records of finished rows, filled as they finish
    next_row = n_done = 0
    scratch: dict = {}
    dt_phys = m.opt.timestep
    nthread = nthread or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    rows: list[dict] = []
    p_slots = None
    with mj_rollout.Rollout(nthread=nthread) as runner:
        while True:
            done = np.asarray(cs.done)
            finished = done & (slot_row >= 0)
            if finished.any():  # bank finished rows, free their slots
                rec = jax.tree_util.tree_map(np.asarray, rollout.record(cs))
                if out is None:
                    out = jax.tree_util.tree_map(lambda x: np.zeros((B,) + x.shape[1:], x.dtype), rec)
                for o, r in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(rec)):
                    o[slot_row[finished]] = r[finished]
                n_done += int(finished.sum())
                slot_row[finished] = -1
                if progress is not None:
                    progress(n_done)
            free = np.nonzero(slot_row < 0)[0][:B - next_row]
            if free.size:  # refill from the queue
                cs = jax.tree_util.tree_map(np.array, cs)
                for s in free:
                    i = next_row
                    next_row += 1
                    slot_row[s] = i
                    models[s].opt.disableflags = m.opt.disableflags  # the servos on again
                    set_human(models[s], meta, float(params.human.mass_kg[i]), float(params.human.stiffness_n_m[i]),
                              float(params.human.pad_stiffness_n_m[i]))
                    state[s] = s0
                    for leaf, leaf0 in zip(jax.tree_util.tree_leaves(kin_b), jax.tree_util.tree_leaves(kin0)):
                        leaf[s] = leaf0
                    for leaf, leaf0 in zip(jax.tree_util.tree_leaves(cs), jax.tree_util.tree_leaves(cs0)):
                        leaf[s] = leaf0[0]
                p_slots = jax.tree_util.tree_map(lambda x: np.asarray(x)[np.maximum(slot_row, 0)], params)
            if n_done == B:
                break
            active = np.nonzero(~np.asarray(cs.done) & (slot_row >= 0))[0]
            ctrl = np.asarray(cs.qd_cmd, np.float64)[active][:, None, :]
            st, sd = runner.rollout([models[i] for i in active], datas, state[active], ctrl, nstep=cfg.substeps)
            # MuJoCo C resets unstable data (time jumps back): mark as non-finite
            expected_t = state[active, 0] + cfg.substeps * dt_phys
            unstable = ~np.isclose(st[:, -1, 0], expected_t, atol=1e-9) | ~np.all(np.isfinite(st[:, -1, :]), axis=1)
            state[active] = st[:, -1, :]
            red = reduce_sensors(sd, meta, dt_phys, cfg.contact_threshold_n)
            sens = jax.tree_util.tree_map(lambda v: np.zeros((S,) + v.shape[1:], np.float32), red)  # idle: 0
            for full, part in zip(jax.tree_util.tree_leaves(sens), jax.tree_util.tree_leaves(red)):
                full[active] = part
            for j, i in enumerate(active):
                d.qpos[:] = state[i, qa:qa + m.nq]
                d.qvel[:] = state[i, va:va + m.nv]
                kinematics.fill_from_mujoco(m, d, meta, kin_b, i, chains=cfg.paper_compat, scratch=scratch)
                if unstable[j]:
                    kin_b.q[i] = np.nan
            cs = step(cs, kin_b, sens, p_slots)
            state[:, qa:qa + m.nq], state[:, va:va + m.nv] = apply_human(
                state[:, qa:qa + m.nq], state[:, va:va + m.nv], np.asarray(cs.human.cmd),
                np.asarray(cs.human.pose, np.float64), meta)
            if cfg.passive_arm:  # servos off from the spawn on (SimConfig.passive_arm)
                for s in np.nonzero(np.asarray(cs.human.cmd) == HumanCmd.SPAWN)[0]:
                    models[s].opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
            if trace:
                rows.append({k: np.array(v) for k, v in rollout.trace_row(cs, kin_b).items()})
    traces = {k: np.stack([r[k] for r in rows], axis=1) for k in rollout.TRACE_FIELDS} if trace else None
    return Result(out, params, traces)
