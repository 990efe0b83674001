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
from skinjax.rollout import RolloutParams, SimConfig, State


@dataclasses.dataclass
class Result:
    """Final states (batched, numpy) plus optional per-tick traces (``rollout.TRACE_FIELDS``,
    each (B, ticks, ...))."""

    state: State
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None


@functools.lru_cache(maxsize=8)
def _compiled(cfg: SimConfig):
    m, meta = load_model(cfg.mass_set)
    step = jax.jit(jax.vmap(functools.partial(rollout.step, cfg=cfg, meta=meta)))
    init = jax.jit(jax.vmap(functools.partial(rollout.init, n_pads=meta.n_pads)))
    return m, meta, step, init


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), *, nthread: int | None = None,
        progress: Callable[[int], None] | None = None, trace: bool = False) -> Result:
    """Run a batch on MuJoCo C. ``params`` fields are numpy arrays with a leading batch axis.

    nthread: MuJoCo threads (default: all cores); progress: called with the tick index;
    trace: also return per-tick traces.
    """
    from mujoco import rollout as mj_rollout

    m, meta, step, init = _compiled(cfg)
    B = int(np.asarray(params.policy_id).shape[0])
    models = []
    for i in range(B):
        mi = copy.copy(m)
        set_human(mi, meta, float(params.human.mass_kg[i]), float(params.human.stiffness_n_m[i]),
                  float(params.human.pad_stiffness_n_m[i]))
        models.append(mi)
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = START_POSE_RAD
    mujoco.mj_forward(m, d)
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    s0 = np.zeros(nstate)
    mujoco.mj_getState(m, d, s0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.tile(s0, (B, 1))
    qa, va = 1, 1 + m.nq  # FULLPHYSICS layout: time, qpos, qvel, ...
    kin0 = kinematics.from_mujoco(m, d, meta)
    kin_b = jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (B,) + np.shape(x)).copy(), kin0)
    cs = init(kin_b)
    scratch: dict = {}
    dt_phys = m.opt.timestep
    nthread = nthread or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    rows: list[dict] = []
    with mj_rollout.Rollout(nthread=nthread) as runner:
        for tick in range(cfg.n_ticks):
            done = np.asarray(cs.done)
            active = np.nonzero(~done)[0]
            if active.size == 0:
                break
            ctrl = np.asarray(cs.qd_cmd, np.float64)[active][:, None, :]
            st, sd = runner.rollout([models[i] for i in active], datas, state[active], ctrl, nstep=cfg.substeps)
            # MuJoCo C resets unstable data (time jumps back): mark as non-finite
            expected_t = state[active, 0] + cfg.substeps * dt_phys
            unstable = ~np.isclose(st[:, -1, 0], expected_t, atol=1e-9) | ~np.all(np.isfinite(st[:, -1, :]), axis=1)
            state[active] = st[:, -1, :]
            red = reduce_sensors(sd, meta, dt_phys, cfg.contact_threshold_n)
            sens = jax.tree_util.tree_map(lambda v: np.zeros((B,) + v.shape[1:], np.float32), red)  # done rows: 0
            for full, part in zip(jax.tree_util.tree_leaves(sens), jax.tree_util.tree_leaves(red)):
                full[active] = part
            for j, i in enumerate(active):
                d.qpos[:] = state[i, qa:qa + m.nq]
                d.qvel[:] = state[i, va:va + m.nv]
                kinematics.fill_from_mujoco(m, d, meta, kin_b, i, chains=cfg.paper_compat, scratch=scratch)
                if unstable[j]:
                    kin_b.q[i] = np.nan
            cs = step(cs, kin_b, sens, params)
            state[:, qa:qa + m.nq], state[:, va:va + m.nv] = apply_human(
                state[:, qa:qa + m.nq], state[:, va:va + m.nv], np.asarray(cs.human.cmd),
                np.asarray(cs.human.pose, np.float64), meta)
            if trace:
                rows.append({k: np.array(v) for k, v in rollout.trace_row(cs, kin_b).items()})
            if progress is not None:
                progress(tick)
    traces = {k: np.stack([r[k] for r in rows], axis=1) for k in rollout.TRACE_FIELDS} if trace else None
    return Result(jax.tree_util.tree_map(np.asarray, cs), params, traces)


__all__ = ["Result", "run"]
