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
from skinjax.model import START_POSE_RAD, ModelMeta, load_model, series_stiffness
from skinjax.model.build import HUMAN_PARK_POS
from skinjax.rollout import CtrlState, RolloutParams, SimConfig, TickSensors

BACKENDS = ("mujoco", "mjx")


def default_backend() -> str:
    return "mjx" if any(d.platform == "gpu" for d in jax.devices()) else "mujoco"


def _apply_human_numpy(qpos, qvel, cmd, pose, meta: ModelMeta):
    """Spawn or park the body part in numpy state arrays (rows = rollouts)."""
    park = np.array(list(HUMAN_PARK_POS) + [1.0, 0.0, 0.0, 0.0])
    for i in np.nonzero(cmd != rollout.HUMAN_NONE)[0]:
        a, v = meta.human_qpos_adr, meta.human_dof_adr
        qpos[i, a:a + 7] = pose[i] if cmd[i] == rollout.HUMAN_SPAWN else park
        qvel[i, v:v + 6] = 0.0
        qpos[i, meta.spring_qpos_adr] = 0.0
        qvel[i, meta.spring_dof_adr] = 0.0


def _reduce_sensors_numpy(sd: np.ndarray, meta: ModelMeta, dt_phys: float, contact_n: float) -> dict:
    """(B, nstep, nsensor) -> TickSensors fields as numpy (B, ...)."""
    pads = sd[:, :, meta.pad_touch_sensor_adr]
    human = sd[:, :, meta.human_touch_sensor_adr]
    spring = sd[:, :, meta.spring_sensor_adr]
    touching = human > contact_n
    onset_idx = np.where(np.any(touching, axis=1), np.argmax(touching, axis=1) + 1, sd.shape[1])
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
    scratch: dict = {}
    dt_phys = m.opt.timestep
    nthread = nthread or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    traces = {"t_s": [], "levels": [], "firing": [], "mode": [], "tcp_pos": [], "phase": [], "pressure": []} if trace else None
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
            red = _reduce_sensors_numpy(sd, meta, dt_phys, cfg.contact_threshold_n)
            sens = {k: np.zeros((B,) + v.shape[1:], np.float32) for k, v in red.items()}  # done rows stay 0
            for k, v in red.items():
                sens[k][active] = v
            for j, i in enumerate(active):
                d.qpos[:] = state[i, qa:qa + m.nq]
                d.qvel[:] = state[i, va:va + m.nv]
                kinematics.fill_from_mujoco(m, d, meta, kin_b, i, chains=cfg.paper_compat, scratch=scratch)
                if unstable[j]:
                    kin_b.q[i] = np.nan
            cs = upd(cs, kin_b, TickSensors(**sens), params)
            cmd, pose = np.asarray(cs.human_cmd), np.asarray(cs.human_pose, np.float64)
            _apply_human_numpy(state[:, qa:qa + m.nq], state[:, va:va + m.nv], cmd, pose, meta)  # views
            if traces is not None:
                traces["t_s"].append(np.asarray(cs.t_s))
                traces["levels"].append(np.asarray(cs.levels))
                traces["firing"].append(np.asarray(cs.firing))
                traces["mode"].append(np.asarray(cs.mode))
                traces["tcp_pos"].append(kin_b.tcp_pos.copy())  # kin_b is refilled in place
                traces["phase"].append(np.asarray(cs.phase))
                traces["pressure"].append(np.asarray(cs.sample))
            if progress is not None:
                progress(tick)
    if traces is not None:
        traces = {k: np.stack(v, axis=1) for k, v in traces.items()}
    return Result(cs, params, traces)


# ----------------------------------------------------------------------------- MJX backend
def batched_model(mx, meta: ModelMeta, params: RolloutParams):
    """Model with per-rollout human mass and spring stiffness, plus its ``in_axes`` tree."""
    B = jnp.asarray(params.human_mass_kg).shape[0]
    body_mass = jnp.tile(jnp.asarray(mx.body_mass)[None], (B, 1)).at[:, meta.human_body_id].set(
        jnp.asarray(params.human_mass_kg, jnp.float32))
    k = series_stiffness(jnp.asarray(params.stiffness_n_m, jnp.float32), jnp.asarray(params.pad_stiffness_n_m, jnp.float32))
    stiffness = jnp.tile(jnp.asarray(mx.jnt_stiffness)[None], (B, 1)).at[:, meta.spring_joint_id].set(k)
    mxb = mx.tree_replace({"body_mass": body_mass, "jnt_stiffness": stiffness})
    in_axes = jax.tree_util.tree_map(lambda _: None, mx)
    in_axes = in_axes.tree_replace({"body_mass": 0, "jnt_stiffness": 0})
    return mxb, in_axes


def _apply_human_jax(d, cmd, pose, meta: ModelMeta):
    park = jnp.asarray(list(HUMAN_PARK_POS) + [1.0, 0.0, 0.0, 0.0], d.qpos.dtype)
    a, v = meta.human_qpos_adr, meta.human_dof_adr
    new_pose = jnp.where(cmd == rollout.HUMAN_SPAWN, pose, park)
    change = cmd != rollout.HUMAN_NONE
    qpos = d.qpos.at[a:a + 7].set(jnp.where(change, new_pose, d.qpos[a:a + 7]))
    qpos = qpos.at[meta.spring_qpos_adr].set(jnp.where(change, 0.0, qpos[meta.spring_qpos_adr]))
    qvel = d.qvel.at[v:v + 6].set(jnp.where(change, 0.0, d.qvel[v:v + 6]))
    qvel = qvel.at[meta.spring_dof_adr].set(jnp.where(change, 0.0, qvel[meta.spring_dof_adr]))
    return d.replace(qpos=qpos, qvel=qvel)


def _physics_tick(mx, d, qd_cmd, cfg: SimConfig, meta: ModelMeta):
    """``cfg.substeps`` MJX steps under one command; returns data and the reduced sensors."""
    mjx = _mjx()
    dt = mx.opt.timestep
    pad_adr = jnp.asarray(meta.pad_touch_sensor_adr)
    d = d.replace(ctrl=qd_cmd.astype(d.ctrl.dtype))

    def sub(carry, i):
        d, pad_max, f_max, impulse, defl, onset = carry
        d = mjx.step(mx, d)
        sd = d.sensordata
        f = sd[meta.human_touch_sensor_adr]
        onset = jnp.where((onset < 0) & (f > cfg.contact_threshold_n), (i + 1) * dt, onset)
        return (d, jnp.maximum(pad_max, sd[pad_adr]), jnp.maximum(f_max, f), impulse + f * dt,
                jnp.maximum(defl, sd[meta.spring_sensor_adr]), onset), None

    z = jnp.zeros((), jnp.float32)
    init = (d, jnp.zeros(meta.n_pads, jnp.float32), z, z, z, jnp.asarray(-1.0, jnp.float32))
    (d, pad_max, f_max, impulse, defl, onset), _ = jax.lax.scan(sub, init, jnp.arange(cfg.substeps))
    onset = jnp.where(onset < 0, cfg.substeps * dt, onset)
    return d, TickSensors(pad_max, f_max, impulse, defl, onset)


@functools.lru_cache(maxsize=8)
def _mjx_fns(cfg: SimConfig, impl: str, chunk_ticks: int):
    mjx = _mjx()
    m, meta = load_model(cfg.mass_set)
    mx = mjx.put_model(m, impl=impl)

    def tick_one(mxi, d, cs, p):
        d, sens = _physics_tick(mxi, d, cs.qd_cmd, cfg, meta)
        d = kinematics.refresh_mjx(mxi, d)
        kin = kinematics.from_mjx(mxi, d, meta)
        cs = rollout.update(cs, kin, sens, p, cfg, meta)
        return _apply_human_jax(d, cs.human_cmd, cs.human_pose, meta), cs

    def initial(mxi):
        d = mjx.make_data(mxi)
        d = d.replace(qpos=d.qpos.at[jnp.asarray(meta.joint_qpos_adr)].set(jnp.asarray(START_POSE_RAD, jnp.float32)))
        d = mjx.forward(mxi, d)
        kin = kinematics.from_mjx(mxi, kinematics.refresh_mjx(mxi, d), meta)
        return d, rollout.init(kin, meta.n_pads)

    @jax.jit
    def run(params):
        mxb, axes = batched_model(mx, meta, params)
        d0, cs0 = jax.vmap(initial, in_axes=(axes,))(mxb)
        vtick = jax.vmap(tick_one, in_axes=(axes, 0, 0, 0))
        n_chunks = -(-cfg.n_ticks // chunk_ticks)

        def chunk(carry):
            d, cs, i = carry
            (d, cs), _ = jax.lax.scan(lambda c, _: (vtick(mxb, c[0], c[1], params), None), (d, cs), None,
                                      length=chunk_ticks)
            return d, cs, i + 1

        def more(carry):
            return (carry[2] < n_chunks) & ~jnp.all(carry[1].done)

        _, cs, _ = jax.lax.while_loop(more, chunk, (d0, cs0, jnp.asarray(0)))
        return cs

    return run, meta


def run_mjx(params: RolloutParams, cfg: SimConfig = SimConfig(), impl: str = "jax", chunk_ticks: int = 50) -> Result:
    """Run a batch end to end on MJX (one compile per batch size and config)."""
    run, _ = _mjx_fns(cfg, impl, chunk_ticks)
    p = jax.tree_util.tree_map(jnp.asarray, params)
    cs = run(p)
    return Result(jax.tree_util.tree_map(np.asarray, cs), params)


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), backend: str | None = None, **kw) -> Result:
    backend = backend or default_backend()
    if backend == "mujoco":
        return run_mujoco(params, cfg, **kw)
    if backend == "mjx":
        return run_mjx(params, cfg, **{k: v for k, v in kw.items() if k in ("impl", "chunk_ticks")})
    from skinjax.errors import InputError

    raise InputError("backend", f"unknown {backend!r}; choose one of {', '.join(BACKENDS)}")
