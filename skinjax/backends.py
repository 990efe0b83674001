"""Physics backends. Both run the same ``rollout.update`` (controller, skin, policies) in JAX.

* ``mujoco``: MuJoCo C physics on all CPU cores through ``mujoco.rollout`` (one MjModel per
  rollout, so masses and springs can differ), kinematics from MuJoCo C, one jitted
  ``vmap(update)`` per control tick. The CPU default.
* ``mjx``: everything in one jitted ``lax.scan`` over ticks with ``vmap`` over rollouts; swept
  model fields (human mass, spring) are batched through an ``in_axes`` tree. The GPU default.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import os
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skinjax import kinematics, rollout
from skinjax._mjx import mjx as _mjx
from skinjax.model import ModelMeta, load_model, series_stiffness
from skinjax.rollout import CtrlState, RolloutParams, SimConfig, TickSensors

BACKENDS = ("mujoco", "mjx")


def default_backend() -> str:
    return "mjx" if any(d.platform == "gpu" for d in jax.devices()) else "mujoco"


def _apply_human_numpy(qpos, qvel, cmd, pose, meta: ModelMeta):
    """Spawn or park the body part in numpy state arrays (rows = rollouts)."""
    park = np.array(list(rollout_park()) + [1.0, 0.0, 0.0, 0.0])
    for i in np.nonzero(cmd != rollout.HUMAN_NONE)[0]:
        a, v = meta.human_qpos_adr, meta.human_dof_adr
        qpos[i, a:a + 7] = pose[i] if cmd[i] == rollout.HUMAN_SPAWN else park
        qvel[i, v:v + 6] = 0.0
        qpos[i, meta.spring_qpos_adr] = 0.0
        qvel[i, meta.spring_dof_adr] = 0.0


def rollout_park():
    from skinjax.model.build import HUMAN_PARK_POS

    return HUMAN_PARK_POS


def _reduce_sensors_numpy(sd: np.ndarray, meta: ModelMeta, dt_phys: float) -> dict:
    """(B, nstep, nsensor) -> TickSensors fields as numpy (B, ...)."""
    pads = sd[:, :, meta.pad_touch_sensor_adr]
    human = sd[:, :, meta.human_touch_sensor_adr]
    spring = sd[:, :, meta.spring_sensor_adr]
    onset_idx = np.where(np.any(human > 1.0, axis=1), np.argmax(human > 1.0, axis=1) + 1, sd.shape[1])
    return dict(
        pad_force_max_n=pads.max(axis=1), contact_force_max_n=human.max(axis=1),
        contact_impulse_ns=human.sum(axis=1) * dt_phys, spring_deflection_max_m=np.maximum(spring.max(axis=1), 0.0),
        contact_onset_s=onset_idx * dt_phys,
    )


@dataclasses.dataclass
class Result:
    """Final controller states (batched) plus optional per-tick traces."""

    state: CtrlState
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None


def _vmapped_update(cfg: SimConfig, meta: ModelMeta) -> Callable:
    return jax.jit(jax.vmap(functools.partial(rollout.update, cfg=cfg, meta=meta)))


@functools.lru_cache(maxsize=8)
def _mujoco_fns(cfg: SimConfig):
    m, meta = load_model(cfg.mass_set)
    upd = _vmapped_update(cfg, meta)
    init = jax.jit(jax.vmap(functools.partial(rollout.init, n_pads=meta.n_pads)))
    return m, meta, upd, init


def run_mujoco(params: RolloutParams, cfg: SimConfig = SimConfig(), nthread: int | None = None,
               progress: Callable[[int], None] | None = None, trace: bool = False) -> Result:
    """Run a batch on MuJoCo C. ``params`` fields are numpy arrays with a leading batch axis."""
    from mujoco import rollout as mj_rollout

    m, meta, upd, init_fn = _mujoco_fns(cfg)
    B = int(np.asarray(params.policy).shape[0])
    from skinjax.model import START_POSE_RAD

    models = []
    for i in range(B):
        mi = copy.copy(m)
        mi.body_mass[meta.human_body_id] = float(params.human_mass_kg[i])
        mi.jnt_stiffness[meta.spring_joint_id] = float(series_stiffness(params.stiffness_n_m[i], params.pad_stiffness_n_m[i]))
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
    cs = init_fn(kin_b)
    dt_phys = m.opt.timestep
    nthread = nthread or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    traces = {"t_s": [], "levels": [], "firing": [], "mode": []} if trace else None
    with mj_rollout.Rollout(nthread=nthread) as runner:
        for tick in range(cfg.n_ticks):
            done = np.asarray(cs.done)
            active = np.nonzero(~done)[0]
            if active.size == 0:
                break
            ctrl = np.asarray(cs.qd_cmd, np.float64)[active][:, None, :]
            st, sd = runner.rollout([models[i] for i in active], datas, state[active], ctrl, nstep=cfg.substeps)
            new_state = state.copy()
            new_state[active] = st[:, -1, :]
            sens = {k: np.zeros((B,) + np.shape(v)[1:]) for k, v in _reduce_sensors_numpy(sd[:1], meta, dt_phys).items()}
            red = _reduce_sensors_numpy(sd, meta, dt_phys)
            for k, v in red.items():
                sens[k][active] = v
            # MuJoCo C resets unstable data (time jumps back): mark as non-finite
            expected_t = state[active, 0] + cfg.substeps * dt_phys
            unstable = ~np.isclose(st[:, -1, 0], expected_t, atol=1e-9) | ~np.all(np.isfinite(st[:, -1, :]), axis=1)
            kin_list = {}
            for j, i in enumerate(active):
                d.qpos[:] = new_state[i, qa:qa + m.nq]
                d.qvel[:] = new_state[i, va:va + m.nv]
                kin_list[i] = kinematics.from_mujoco(m, d, meta)
            kin_np = jax.tree_util.tree_map(lambda x: np.array(x), kin_b)
            for i, k in kin_list.items():
                for f in dataclasses.fields(k):
                    getattr(kin_np, f.name)[i] = getattr(k, f.name)
            for j, i in enumerate(active):
                if unstable[j]:
                    kin_np.q[i] = np.nan
            kin_b = kin_np
            cs = upd(cs, kin_b, TickSensors(**{k: np.asarray(v, np.float32) for k, v in sens.items()}), params)
            cmd, pose = np.asarray(cs.human_cmd), np.asarray(cs.human_pose, np.float64)
            qpos = new_state[:, qa:qa + m.nq]
            qvel = new_state[:, va:va + m.nv]
            _apply_human_numpy(qpos, qvel, cmd, pose, meta)
            new_state[:, qa:qa + m.nq] = qpos
            new_state[:, va:va + m.nv] = qvel
            state = new_state
            if traces is not None:
                traces["t_s"].append(np.asarray(cs.t_s))
                traces["levels"].append(np.asarray(cs.levels))
                traces["firing"].append(np.asarray(cs.firing))
                traces["mode"].append(np.asarray(cs.mode))
            if progress is not None:
                progress(tick)
    if traces is not None:
        traces = {k: np.stack(v, axis=1) for k, v in traces.items()}
    return Result(cs, params, traces)
