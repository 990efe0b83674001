"""MJX backend: physics, kinematics and ``rollout.step`` in one jitted ``lax.scan`` over ticks
with ``vmap`` over rollouts; the body part's mass and spring are batched model fields (an
``in_axes`` tree), so a sweep over them never recompiles. The GPU default (float32)."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import kinematics, rollout
from skinjax._mjx import mjx as _mjx
from skinjax.backends.common import apply_human, reduce_sensors
from skinjax.backends.mujoco_c import Result
from skinjax.model import START_POSE_RAD, ModelMeta, load_model, series_stiffness
from skinjax.rollout import RolloutParams, SimConfig


def batched_model(mx, meta: ModelMeta, params: RolloutParams):
    """Model with per-rollout human mass and spring stiffness, plus its ``in_axes`` tree."""
    hp = params.human
    B = jnp.asarray(hp.mass_kg).shape[0]
    body_mass = jnp.tile(jnp.asarray(mx.body_mass)[None], (B, 1)).at[:, meta.human_body_id].set(
        jnp.asarray(hp.mass_kg, jnp.float32))
    k = series_stiffness(jnp.asarray(hp.stiffness_n_m, jnp.float32), jnp.asarray(hp.pad_stiffness_n_m, jnp.float32))
    stiffness = jnp.tile(jnp.asarray(mx.jnt_stiffness)[None], (B, 1)).at[:, meta.spring_joint_id].set(k)
    mxb = mx.tree_replace({"body_mass": body_mass, "jnt_stiffness": stiffness})
    in_axes = jax.tree_util.tree_map(lambda _: None, mx)
    in_axes = in_axes.tree_replace({"body_mass": 0, "jnt_stiffness": 0})
    return mxb, in_axes


def physics_tick(mx, d, qd_cmd, cfg: SimConfig, meta: ModelMeta):
    """``cfg.substeps`` MJX steps under one command; returns data and the reduced sensors."""
    mjx = _mjx()

    def sub(d, _):
        d = mjx.step(mx, d)
        return d, d.sensordata

    d, rows = jax.lax.scan(sub, d.replace(ctrl=qd_cmd.astype(d.ctrl.dtype)), None, length=cfg.substeps)
    return d, reduce_sensors(rows, meta, mx.opt.timestep, cfg.contact_threshold_n, xp=jnp)


@functools.lru_cache(maxsize=8)
def _compiled(cfg: SimConfig, impl: str, chunk_ticks: int, trace: bool):
    mjx = _mjx()
    m, meta = load_model(cfg.mass_set)
    mx = mjx.put_model(m, impl=impl)

    def tick_one(mxi, d, cs, p):
        d, sens = physics_tick(mxi, d, cs.qd_cmd, cfg, meta)
        d = kinematics.refresh_mjx(mxi, d)
        kin = kinematics.from_mjx(mxi, d, meta)
        cs = rollout.step(cs, kin, sens, p, cfg, meta)
        qpos, qvel = apply_human(d.qpos, d.qvel, cs.human.cmd, cs.human.pose, meta, xp=jnp)
        return d.replace(qpos=qpos, qvel=qvel), cs, rollout.trace_row(cs, kin)

    def initial(mxi):
        d = mjx.make_data(mxi)
        d = d.replace(qpos=d.qpos.at[jnp.asarray(meta.joint_qpos_adr)].set(jnp.asarray(START_POSE_RAD, jnp.float32)))
        d = mjx.forward(mxi, d)
        kin = kinematics.from_mjx(mxi, kinematics.refresh_mjx(mxi, d), meta)
        return d, rollout.init(kin, meta.n_pads)

    @jax.jit
    def run_batch(params):
        mxb, axes = batched_model(mx, meta, params)
        d0, cs0 = jax.vmap(initial, in_axes=(axes,))(mxb)
        vtick = jax.vmap(tick_one, in_axes=(axes, 0, 0, 0))

        def tick(c, _):
            d, cs, row = vtick(mxb, c[0], c[1], params)
            return (d, cs), (row if trace else None)

        if trace:  # every tick is recorded, so the horizon is fixed (done rollouts stay frozen)
            (_, cs), rows = jax.lax.scan(tick, (d0, cs0), None, length=cfg.n_ticks)
            return cs, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rows)
        n_chunks = -(-cfg.n_ticks // chunk_ticks)

        def chunk(carry):
            d, cs, i = carry
            (d, cs), _ = jax.lax.scan(tick, (d, cs), None, length=chunk_ticks)
            return d, cs, i + 1

        def more(carry):
            return (carry[2] < n_chunks) & ~jnp.all(carry[1].done)

        _, cs, _ = jax.lax.while_loop(more, chunk, (d0, cs0, jnp.asarray(0)))
        return cs, None

    return run_batch


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), *, impl: str = "jax", chunk_ticks: int = 50,
        trace: bool = False) -> Result:
    """Run a batch end to end on MJX (one compile per batch size and config).

    impl: ``mjx.put_model`` implementation; chunk_ticks: ticks between checks for all-done;
    trace: also return per-tick traces (then every rollout runs the full ``cfg.n_ticks``).
    """
    cs, traces = _compiled(cfg, impl, chunk_ticks, trace)(jax.tree_util.tree_map(jnp.asarray, params))
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)
    return Result(to_np(cs), params, to_np(traces) if trace else None)
