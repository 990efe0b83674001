"""MJX backend: physics, kinematics and ``rollout.step`` in one jitted ``lax.scan`` over ticks
with ``vmap`` over rollouts; the body part's mass and spring are batched model fields (an
``in_axes`` tree), so a sweep over them never recompiles. The GPU default (float32)."""
from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skinjax import contacts, defaults, kinematics, rollout, system
from skinjax._mjx import mjx as _mjx
from skinjax.backends import scheduler
from skinjax.backends.common import (
    PARK_QPOS,
    ContactFreeStepError,
    apply_human,
    contact_free_model,
    options_of,
    reduce_sensors,
    sensing_torques,
)
from skinjax.backends.result import Clock, Result
from skinjax.model import ModelMeta, series_stiffness
from skinjax.rollout import RolloutParams, SimConfig


def batched_model(mx, meta: ModelMeta, params: RolloutParams):
    """Model with the per-rollout body part (mass, inertia: its own or a support's) and spring, plus its
    ``in_axes`` tree."""
    hp = params.human
    B = jnp.asarray(hp.mass_kg).shape[0]
    mass, inertia = contacts.body_fields(jnp.asarray(hp.mass_kg, jnp.float32), hp.contact_type, xp=jnp)
    body_mass = jnp.tile(jnp.asarray(mx.body_mass)[None], (B, 1)).at[:, meta.human_body_id].set(
        mass.astype(mx.body_mass.dtype))
    body_inertia = jnp.tile(jnp.asarray(mx.body_inertia)[None], (B, 1, 1)).at[:, meta.human_body_id].set(
        jnp.broadcast_to(inertia[:, None], (B, 3)).astype(mx.body_inertia.dtype))
    k = series_stiffness(jnp.asarray(hp.stiffness_n_m, jnp.float32), jnp.asarray(hp.pad_stiffness_n_m, jnp.float32))
    stiffness = jnp.tile(jnp.asarray(mx.jnt_stiffness)[None], (B, 1)).at[:, meta.spring_joint_id].set(k)
    mxb = mx.tree_replace({"body_mass": body_mass, "body_inertia": body_inertia, "jnt_stiffness": stiffness})
    in_axes = jax.tree_util.tree_map(lambda _: None, mx)
    in_axes = in_axes.tree_replace({"body_mass": 0, "body_inertia": 0, "jnt_stiffness": 0})
    return mxb, in_axes


def physics_tick(mx, d, qd_cmd, cfg: SimConfig, meta: ModelMeta, overflow_mask: int = 0, nstep: int | None = None):
    """``nstep`` (None: ``cfg.substeps``) MJX steps under one command; returns data and the reduced
    sensors. ``overflow_mask`` (MJX-Warp): overflow bits that make the tick's contact force NaN, so the
    rollout is flagged non-finite (``rollout.step``'s guard) rather than run with dropped contacts."""
    mjx = _mjx()

    def sub(d, _):
        d = mjx.step(mx, d)
        return d, (d.sensordata, (d._impl.overflow & overflow_mask) if overflow_mask else jnp.zeros((), jnp.int32))

    d, (rows, ovf) = jax.lax.scan(sub, d.replace(ctrl=qd_cmd.astype(d.ctrl.dtype)), None, length=nstep or cfg.substeps)
    # the last step's constraint force: that of the state before it, as the C backend recomputes it
    qfrc = d.qfrc_constraint if sensing_torques(meta) else None
    sens = reduce_sensors(rows, meta, mx.opt.timestep, cfg.contact_threshold_n, xp=jnp, qfrc_constraint=qfrc)
    if overflow_mask:
        sens = dataclasses.replace(sens, contact_force_max_n=jnp.where(jnp.any(ovf != 0), jnp.nan,
                                                                        sens.contact_force_max_n))
    return d, sens


def _select(mask, new, old):
    """Per-slot ``where`` over two pytrees (mask: (S,) bool): ``old``'s leaves have the slot axis,
    ``new``'s too or are one slot's, broadcast."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (b.ndim - 1)), a, b), new, old)


def _select_data(mask, new, old):
    """``_select`` for MJX data. MJX-Warp keeps some fields shared by all worlds (its contact buffer
    and counts, ``mjx.warp.types.DATA_NON_VMAP``): the next step's collision rewrites them, so
    the old ones are kept; every other field is per slot."""
    if new.impl != _mjx().Impl.WARP:
        return _select(mask, new, old)
    from mujoco.mjx.warp.types import DATA_NON_VMAP

    def one(path, a, b):
        name = "__".join(str(getattr(k, "name", k)) for k in path if not str(getattr(k, "name", k)) == "_impl")
        if name in DATA_NON_VMAP:
            return b
        return jnp.where(mask.reshape(mask.shape + (1,) * (b.ndim - 1)), a, b)

    return jax.tree_util.tree_map_with_path(one, new, old)


def warp_capacity(m) -> tuple[int, int]:
    """MJX-Warp's buffer sizes for this model: contacts per world and constraint rows per world.
    Every geom pair that may collide (contype/conaffinity, other bodies) must be a frictionless
    (condim 1) sphere against a sphere or capsule, one contact at most; rows are those contacts plus
    one per limited joint. Both are then exact upper bounds, so no contact is dropped; a model
    outside these assumptions is refused (``InputError``)."""
    from skinjax.errors import InputError

    ct, ca = np.asarray(m.geom_contype), np.asarray(m.geom_conaffinity)
    body, kind, condim = np.asarray(m.geom_bodyid), np.asarray(m.geom_type), np.asarray(m.geom_condim)
    i, j = np.triu_indices(m.ngeom, 1)
    may = (((ct[i] & ca[j]) | (ct[j] & ca[i])) != 0) & (body[i] != body[j])
    i, j = i[may], j[may]
    sphere, capsule = int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    one_contact = (((kind[i] == sphere) & np.isin(kind[j], (sphere, capsule)))
                   | ((kind[j] == sphere) & np.isin(kind[i], (sphere, capsule))))
    if not (one_contact.all() and (condim[i] == 1).all() and (condim[j] == 1).all()) or m.npair or m.nflex:
        raise InputError("impl", "warp: the model has collision pairs other than frictionless sphere-sphere "
                                 "or sphere-capsule, whose contact count is not bounded here")
    if m.neq or m.ntendon or np.any(np.asarray(m.dof_frictionloss) > 0):
        raise InputError("impl", "warp: the model has equality, tendon or friction-loss constraints, "
                                 "whose rows are not counted here")
    return len(i), len(i) + int(np.asarray(m.jnt_limited).sum())


def warp_drop_bits() -> int:
    """MuJoCo-Warp's overflow bits that mean a dropped contact or constraint row (not its solver's
    iteration cap); needs warp-lang."""
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType as O

    return int(O.NEFC | O.NJMAX_NNZ | O.BROADPHASE | O.NARROWPHASE | O.CCD)


IMPLS = ("jax", "warp")


def _stages(cfg: SimConfig, impl: str, solver: tuple | None = None, coarse_substeps: int | None = None):
    """The per-rollout functions both schedules share: one control tick and the initial state.

    impl ``"warp"``: MJX-Warp steps the physics; the controller's kinematics stay MJX-JAX,
    computed from the stepped ``qpos``/``qvel`` on an unbatched model (the arm's tree holds no
    swept field), as the C backend does. ``initial(mxi, n_worlds)``: ``n_worlds`` is the batch size
    (static), which sizes Warp's contact buffer, shared by all worlds. ``solver``: (Newton
    iterations, line-search iterations) instead of the model's, either None for the model's
    (docs/method.md §12). ``coarse_substeps``: the contact-free phase's model and tick instead
    (``common.contact_free_model``, docs/method.md §12.1)."""
    mjx = _mjx()
    sys = system.build(cfg)
    m, meta = sys.model, sys.meta
    if solver:  # on a copy: the System's model is shared
        m = copy.copy(m)
        m.opt.iterations = solver[0] or m.opt.iterations
        m.opt.ls_iterations = solver[1] or m.opt.ls_iterations
    if coarse_substeps:
        m = contact_free_model(m, cfg.substeps, coarse_substeps)
    drop_bits = 0
    mx = mjx.put_model(m, impl=impl)
    if impl == "warp":
        import warp

        warp.config.quiet = True  # its start-up and kernel-load lines would go to stdout
        kin_mx = mjx.put_model(m, impl="jax")
        kin_d0 = mjx.make_data(kin_mx)
        per_world, njmax = warp_capacity(m)
        drop_bits = warp_drop_bits()

    def kin_of(mxi, d):
        if impl == "warp":
            dj = kinematics.refresh_mjx(kin_mx, kin_d0.replace(qpos=d.qpos, qvel=d.qvel))
            return kinematics.from_mjx(kin_mx, dj, meta)
        return kinematics.from_mjx(mxi, kinematics.refresh_mjx(mxi, d), meta)

    def tick_one(mxi, d, cs, p, limit):
        d, sens = physics_tick(mxi, d, cs.qd_cmd, cfg, meta, drop_bits, coarse_substeps)
        kin = kin_of(mxi, d)
        cs = rollout.step(cs, kin, sens, p, sys, limit)
        qpos, qvel = apply_human(d.qpos, d.qvel, cs.human.cmd, cs.human.pose, meta, xp=jnp)
        return d.replace(qpos=qpos, qvel=qvel), cs, rollout.trace_row(cs, kin)

    def initial(mxi, n_worlds: int):
        if impl == "warp":
            d = mjx.make_data(m, impl="warp", naconmax=n_worlds * per_world, njmax=njmax)
        else:
            d = mjx.make_data(mxi)
        q0 = jnp.asarray(sys.robot.start_pose_rad, jnp.float32)
        d = d.replace(qpos=d.qpos.at[jnp.asarray(meta.joint_qpos_adr)].set(q0))
        d = mjx.forward(mxi, d)
        return d, rollout.init(kin_of(mxi, d), sys)

    return mx, meta, tick_one, initial


@functools.lru_cache(maxsize=16)
def _lockstep_fns(cfg: SimConfig, digest: str, impl: str, chunk_ticks: int, trace: bool, solver: tuple | None = None):
    """Lock-step: the whole batch from start to the end of its slowest rollout. Without traces one
    compiled function serves every time limit (``run_batch(params, limit)``); a trace's horizon is
    its scan's length."""
    mx, meta, tick_one, initial = _stages(cfg, impl, solver)

    @jax.jit
    def run_batch(params, limit):
        mxb, axes = batched_model(mx, meta, params)
        d0, cs0 = jax.vmap(functools.partial(initial, n_worlds=params.policy_id.shape[0]), in_axes=(axes,))(mxb)
        vtick = jax.vmap(tick_one, in_axes=(axes, 0, 0, 0, None))

        def tick(c, _):
            d, cs, row = vtick(mxb, c[0], c[1], params, limit)
            return (d, cs), (row if trace else None)

        if trace:  # every tick is recorded, so the horizon is fixed (done rollouts stay frozen)
            (_, cs), rows = jax.lax.scan(tick, (d0, cs0), None, length=cfg.n_ticks)
            return cs, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rows)
        n_chunks = -(-limit[0] // chunk_ticks)

        def chunk(carry):
            d, cs, i = carry
            (d, cs), _ = jax.lax.scan(tick, (d, cs), None, length=chunk_ticks)
            return d, cs, i + 1

        def more(carry):
            return (carry[2] < n_chunks) & ~jnp.all(carry[1].done)

        _, cs, _ = jax.lax.while_loop(more, chunk, (d0, cs0, jnp.asarray(0)))
        return cs, None

    return run_batch


@functools.lru_cache(maxsize=8)
def _refill_fns(cfg: SimConfig, digest: str, impl: str, chunk_ticks: int, n_slots: int, devices: tuple,
                solver: tuple | None = None):
    """Slot refill, per device: ``n_slots`` slots run ``chunk_ticks`` ticks per call; at each call's
    start the ``scheduler`` banks the done slots' ``Record``s and refills the free slots from the
    device's queue; MJX resets the refilled slots and advances all of them. Each device owns a
    disjoint slice of the rows (its ``scheduler.Queue`` over its table), so nothing on the hot path
    is collective; shapes never change, nothing recompiles."""
    from jax.sharding import Mesh, PartitionSpec

    mx, meta, tick_one, initial = _stages(cfg, impl, solver)
    mesh = Mesh(np.asarray(devices), ("d",))
    D = PartitionSpec("d")

    def start(table, n_rows):
        p = jax.tree_util.tree_map(lambda x: x[jnp.arange(n_slots) % x.shape[0]], table)
        mxb, axes = batched_model(mx, meta, p)
        d, cs = jax.vmap(functools.partial(initial, n_worlds=n_slots), in_axes=(axes,))(mxb)
        cs = dataclasses.replace(cs, done=jnp.ones_like(cs.done))
        rows = table.policy_id.shape[0]  # the device's table is in its queue's order
        q = scheduler.new_queue(jnp.arange(rows), n_rows, rows, rollout.record(cs), xp=jnp)
        return d, cs, jnp.full(n_slots, -1, jnp.int32), q

    def bank(carry):
        d, cs, slot_row, q = carry
        q, slot_row = scheduler.bank(q, slot_row, cs.done, rollout.record(cs), xp=jnp)
        return d, cs, slot_row, q

    def chunk(carry, table, limit):
        d, cs, slot_row, q = bank(carry)
        q, slot_row, take = scheduler.refill(q, slot_row, xp=jnp)
        p = jax.tree_util.tree_map(lambda x: x[jnp.maximum(slot_row, 0)], table)
        mxb, axes = batched_model(mx, meta, p)

        def reset(dc):
            d0, cs0 = jax.vmap(functools.partial(initial, n_worlds=n_slots), in_axes=(axes,))(mxb)
            return _select_data(take, d0, dc[0]), _select(take, cs0, dc[1])

        d, cs = jax.lax.cond(jnp.any(take), reset, lambda dc: dc, (d, cs))
        cs = dataclasses.replace(cs, done=cs.done | (slot_row < 0))  # idle slots stay frozen
        vtick = jax.vmap(tick_one, in_axes=(axes, 0, 0, 0, None))
        (d, cs), _ = jax.lax.scan(lambda c, _: (vtick(mxb, c[0], c[1], p, limit)[:2], None), (d, cs), None,
                                  length=chunk_ticks)
        return (d, cs, slot_row, q), scheduler.n_finished(q, slot_row, cs.done, xp=jnp).reshape(1)

    smap = lambda f, in_specs, out_specs: jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                                                        check_vma=False)
    # the time limit is replicated: every device's slots run to the same one
    return (mesh, jax.jit(smap(start, (D, D), D)),
            jax.jit(smap(chunk, (D, D, (PartitionSpec(), PartitionSpec())), (D, D)), donate_argnums=0),
            jax.jit(smap(bank, (D,), D), donate_argnums=0))


def _run_refill(params: RolloutParams, cfg: SimConfig, opts: MjxOptions) -> Result:
    from jax.sharding import NamedSharding, PartitionSpec

    local = jax.local_devices()
    n_dev = opts.devices or len(local)
    clock = Clock()
    B = int(np.asarray(params.policy_id).shape[0])
    order, n_rows, rows = device_queues(params.task.v_max_m_s, B, n_dev, opts.table_rows)
    n_slots = int(min(opts.slots or DEFAULT_SLOTS, rows))
    chunk_ticks = opts.chunk_ticks
    key = cfg.without_time_limit()  # and the System's digest: an edited robot or task file is another model
    mesh, start, chunk, bank = _refill_fns(key, system.build(key).digest, opts.impl, chunk_ticks, n_slots,
                                           tuple(local[:n_dev]), opts.solver)
    limit = rollout.time_limit(cfg)
    put = lambda x: jax.device_put(x, NamedSharding(mesh, PartitionSpec("d")))
    table = put(jax.tree_util.tree_map(lambda x: np.asarray(x)[np.minimum(order, B - 1)], params))
    guard = scheduler.ProgressGuard(cfg.n_ticks, slack_ticks=2 * chunk_ticks)
    unfinished = lambda carry: scheduler.unfinished(bank(carry)[3].banked, B, order)
    clock.started()
    pending = chunk(start(table, put(n_rows)), table, limit)
    while True:  # one call queued behind the one we wait for: the devices never idle between chunks
        queued = chunk(pending[0], table, limit)
        done = int(np.asarray(pending[1]).sum())
        if opts.progress is not None:
            opts.progress(done)
        if done >= B:
            break
        guard.update(done, chunk_ticks, lambda q=queued: unfinished(q[0]))
        pending = queued
    final = jax.block_until_ready(bank(queued[0]))
    clock.stepped()
    out = scheduler.in_row_order(final[3].out, B, order)
    return Result(out, params, None, timing=clock.split())


# what a slot carries from one pool to the other (the rest of MJX's data is recomputed by the
# next step's forward pass): the state, the command and the solver's warm start
_CARRIED = ("time", "qpos", "qvel", "act", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied", "mocap_pos",
            "mocap_quat", "userdata")


def _select_state(mask, new, old):
    """``new``'s data where ``mask`` with ``old``'s state (``_CARRIED``) elsewhere: the state is what a
    step reads, so this keeps a slot as it was at a fraction of a whole-data select's memory traffic."""
    pick = lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (b.ndim - 1)), a, b)
    return old.replace(**{k: pick(getattr(new, k), getattr(old, k)) for k in _CARRIED})


def _present(cs):
    """(S,) the slot's body part is in the scene (spawned, not withdrawn): it needs the contact model."""
    return cs.human.spawned & ~cs.human.removed


def _gather(tree, idx):
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def migration_order(row_f, done_f, present_f, row_c, done_c, present_c):
    """Where each slot of the two pools goes at a chunk boundary (docs/method.md §12.1): indices into
    the contact pool's slots followed by the contact-free pool's, the first ``len(row_f)`` of the
    result the new contact pool, the rest the new contact-free pool. The contact pool keeps its
    rollouts whose body part is present, then takes the held ones (present in the contact-free
    pool), then keeps its other running rollouts, then empty slots; running rollouts without a body
    part fill the contact-free pool. A present rollout never lands in the contact-free pool unless
    the contact pool is full of present ones (it then stays held there)."""
    run_f, run_c = (row_f >= 0) & ~done_f, (row_c >= 0) & ~done_c
    key = jnp.concatenate([jnp.where(run_f & present_f, 0, jnp.where(run_f, 2, 3)),
                           jnp.where(run_c & present_c, 1, jnp.where(run_c, 4, 3))])
    return jnp.argsort(key, stable=True)


@functools.lru_cache(maxsize=8)
def _adaptive_fns(cfg: SimConfig, digest: str, chunk_ticks: int, n_full: int, n_free: int, coarse_substeps: int,
                  devices: tuple):
    """Phase-adaptive slot refill (docs/method.md §12.1), per device: a contact pool of ``n_full``
    slots on the full model at ``cfg.substeps`` and a contact-free pool of ``n_free`` on
    ``common.contact_free_model`` at ``coarse_substeps``, each a fixed shape in one compiled chunk.
    A contact-free slot whose controller spawns the body part holds, frozen, until the chunk ends;
    at each chunk's start both pools bank, the slots migrate (``migration_order``; qpos, qvel,
    warm start, ... and the controller state carried, the destination's own contact buffers kept)
    and the free slots refill, contact-free pool first. Returns (mesh, start, chunk, bank)."""
    from jax.sharding import Mesh, PartitionSpec

    mx, meta, tick_f, initial_f = _stages(cfg, "jax")
    mxc, _, tick_c, initial_c = _stages(cfg, "jax", coarse_substeps=coarse_substeps)
    mesh = Mesh(np.asarray(devices), ("d",))
    D = PartitionSpec("d")
    human = slice(meta.human_qpos_adr, meta.human_qpos_adr + 3)
    park = jnp.asarray(PARK_QPOS[:3], jnp.float32)

    def models(table, row_f, row_c):
        p_f = _gather(table, jnp.maximum(row_f, 0))
        p_c = _gather(table, jnp.maximum(row_c, 0))
        return (p_f, *batched_model(mx, meta, p_f)), (p_c, *batched_model(mxc, meta, p_c))

    def fresh(init, mxb, axes, n):
        return jax.vmap(functools.partial(init, n_worlds=n), in_axes=(axes,))(mxb)

    def start(table, n_rows):
        rows = table.policy_id.shape[0]
        (_, mf, af), (_, mc, ac) = models(table, jnp.arange(n_full) % rows, jnp.arange(n_free) % rows)
        d_f, cs_f = fresh(initial_f, mf, af, n_full)
        d_c, cs_c = fresh(initial_c, mc, ac, n_free)
        # a refilled slot starts from its pool's first slot's start: the start pose, at rest, the
        # same for every row (the body part's mass and spring enter at the first step, which
        # recomputes all but the state), so the chunk needs no forward pass of its own
        first = lambda t: _gather(t, jnp.zeros(1, jnp.int32))
        start0 = (first(d_f), first(cs_f), first(d_c), first(cs_c))
        cs_f = dataclasses.replace(cs_f, done=jnp.ones_like(cs_f.done))
        cs_c = dataclasses.replace(cs_c, done=jnp.ones_like(cs_c.done))
        q = scheduler.new_queue(jnp.arange(rows), n_rows, rows, rollout.record(cs_c), xp=jnp)
        # stats: slot-ticks on the contact pool, stepped contact-free, held, with the body part
        # present; and contact-free ticks stepped with the body part not parked (must stay 0)
        return (d_f, cs_f, jnp.full(n_full, -1, jnp.int32), d_c, cs_c, jnp.full(n_free, -1, jnp.int32), q,
                jnp.zeros(5, jnp.int32), start0)

    def bank(carry):
        d_f, cs_f, row_f, d_c, cs_c, row_c, q, st, start0 = carry
        q, row_f = scheduler.bank(q, row_f, cs_f.done, rollout.record(cs_f), xp=jnp)
        q, row_c = scheduler.bank(q, row_c, cs_c.done, rollout.record(cs_c), xp=jnp)
        return d_f, cs_f, row_f, d_c, cs_c, row_c, q, st, start0

    def migrate(d_f, cs_f, row_f, d_c, cs_c, row_c):
        order = migration_order(row_f, cs_f.done, _present(cs_f), row_c, cs_c.done, _present(cs_c))
        to_f, to_c = order[:n_full], order[n_full:]
        cs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), cs_f, cs_c)
        rows = jnp.concatenate([row_f, row_c])
        # only the rollouts' state moves: each slot keeps its own data (its pool's buffers), and the
        # next step's forward pass recomputes everything else from the state
        state = {k: jnp.concatenate([getattr(d_f, k), getattr(d_c, k)]) for k in _CARRIED}
        nd_f = d_f.replace(**{k: v[to_f] for k, v in state.items()})
        nd_c = d_c.replace(**{k: v[to_c] for k, v in state.items()})
        return nd_f, _gather(cs, to_f), rows[to_f], nd_c, _gather(cs, to_c), rows[to_c]

    def chunk(carry, table, limit):
        d_f, cs_f, row_f, d_c, cs_c, row_c, q, st, start0 = bank(carry)
        d_f, cs_f, row_f, d_c, cs_c, row_c = migrate(d_f, cs_f, row_f, d_c, cs_c, row_c)
        q, row_c, take_c = scheduler.refill(q, row_c, xp=jnp)
        q, row_f, take_f = scheduler.refill(q, row_f, xp=jnp)
        (p_f, mf, af), (p_c, mc, ac) = models(table, row_f, row_c)
        d0_f, cs0_f, d0_c, cs0_c = (jax.tree_util.tree_map(lambda x: x[0], t) for t in start0)
        d_f, cs_f = _select_state(take_f, d0_f, d_f), _select(take_f, cs0_f, cs_f)  # the refilled slots' start
        d_c, cs_c = _select_state(take_c, d0_c, d_c), _select(take_c, cs0_c, cs_c)
        cs_f = dataclasses.replace(cs_f, done=cs_f.done | (row_f < 0))  # idle slots stay frozen
        cs_c = dataclasses.replace(cs_c, done=cs_c.done | (row_c < 0))
        vtick_f = jax.vmap(tick_f, in_axes=(af, 0, 0, 0, None))
        vtick_c = jax.vmap(tick_c, in_axes=(ac, 0, 0, 0, None))

        def tick(c, _):
            d_f, cs_f, d_c, cs_c, st = c
            run_f = ~cs_f.done
            nd_f, ncs_f, _ = vtick_f(mf, d_f, cs_f, p_f, limit)
            hold = _present(cs_c) & ~cs_c.done  # spawned in this chunk: waits for the contact pool
            stepping = ~cs_c.done & ~hold
            unparked = stepping & ~jnp.all(d_c.qpos[:, human] == park, axis=-1)
            nd_c, ncs_c, _ = vtick_c(mc, d_c, cs_c, p_c, limit)
            d_c, cs_c = _select_state(~hold, nd_c, d_c), _select(~hold, ncs_c, cs_c)
            n = lambda x: x.sum(dtype=jnp.int32)
            st = st + jnp.stack([n(run_f), n(stepping), n(hold), n(run_f & _present(cs_f)), n(unparked)])
            return (nd_f, ncs_f, d_c, cs_c, st), None

        # this chunk's counts only (the host sums them in int64: a run's slot-ticks outgrow int32)
        st = jnp.zeros_like(st)
        (d_f, cs_f, d_c, cs_c, st), _ = jax.lax.scan(tick, (d_f, cs_f, d_c, cs_c, st), None, length=chunk_ticks)
        done = scheduler.n_finished(q, row_f, cs_f.done, xp=jnp) + scheduler.finished(row_c, cs_c.done).sum(
            dtype=jnp.int32)
        # the finished count and the stats apart from the carry, which the next call takes over
        return (d_f, cs_f, row_f, d_c, cs_c, row_c, q, st, start0), jnp.concatenate([done.reshape(1), st])

    smap = lambda f, in_specs, out_specs: jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                                                        check_vma=False)
    return (mesh, jax.jit(smap(start, (D, D), D)),
            jax.jit(smap(chunk, (D, D, (PartitionSpec(), PartitionSpec())), (D, D)), donate_argnums=0),
            jax.jit(smap(bank, (D,), D), donate_argnums=0))


def pool_sizes(slots: int, contact_slots: int | None) -> tuple[int, int]:
    """(contact pool, contact-free pool) per device from the slots per device: the contact pool
    ``contact_slots`` or ``slots * defaults.CONTACT_POOL_SHARE`` (at least 1), the rest contact-free
    (at least 1)."""
    n_full = contact_slots or max(1, int(np.ceil(slots * defaults.CONTACT_POOL_SHARE)))
    n_full = min(n_full, max(slots - 1, 1))
    return n_full, max(slots - n_full, 1)


def _run_adaptive(params: RolloutParams, cfg: SimConfig, opts: MjxOptions) -> Result:
    from jax.sharding import NamedSharding, PartitionSpec

    local = jax.local_devices()
    n_dev = opts.devices or len(local)
    clock = Clock()
    B = int(np.asarray(params.policy_id).shape[0])
    order, n_rows, rows = device_queues(params.task.v_max_m_s, B, n_dev, opts.table_rows)
    n_full, n_free = pool_sizes(int(min(opts.slots or DEFAULT_SLOTS, rows)), opts.contact_slots)
    key = cfg.without_time_limit()
    mesh, start, chunk, bank = _adaptive_fns(key, system.build(key).digest, opts.chunk_ticks, n_full, n_free,
                                             opts.coarse_substeps or defaults.COARSE_SUBSTEPS, tuple(local[:n_dev]))
    limit = rollout.time_limit(cfg)
    put = lambda x: jax.device_put(x, NamedSharding(mesh, PartitionSpec("d")))
    table = put(jax.tree_util.tree_map(lambda x: np.asarray(x)[np.minimum(order, B - 1)], params))
    guard = scheduler.ProgressGuard(cfg.n_ticks, slack_ticks=2 * opts.chunk_ticks)
    unfinished = lambda carry: scheduler.unfinished(bank(carry)[6].banked, B, order)
    clock.started()
    pending = chunk(start(table, put(n_rows)), table, limit)
    st = np.zeros(5, np.int64)
    while True:  # one call queued behind the one we wait for, as ``_run_refill``
        queued = chunk(pending[0], table, limit)
        out = np.asarray(pending[1]).astype(np.int64).reshape(n_dev, -1).sum(axis=0)
        done = int(out[0])
        st += out[1:]
        if out[5]:  # checked inside the chunk on every tick
            raise ContactFreeStepError(f"{int(out[5])} contact-free slot-ticks stepped with the body part not parked")
        if opts.progress is not None:
            opts.progress(done)
        if done >= B:
            break
        guard.update(done, opts.chunk_ticks, lambda q=queued: unfinished(q[0]))
        pending = queued
    final = jax.block_until_ready(bank(queued[0]))  # the queued chunk ran on done slots only: no ticks
    clock.stepped()
    stage_s = {"full_slot_ticks": int(st[0]), "free_slot_ticks": int(st[1]), "held_slot_ticks": int(st[2]),
               "present_slot_ticks": int(st[3]), "contact_slots": n_full, "free_slots": n_free}
    out = scheduler.in_row_order(final[6].out, B, order)
    return Result(out, params, None, stage_s, timing=clock.split())


def device_queues(v_max_m_s, B: int, n_dev: int, table_rows: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Each device's queue of rows: longest first (``scheduler.longest_first``), the j-th longest row
    to device j mod n_dev, so every device gets a like mix. Returns ``order`` (n_dev * rows,) the
    device-major table's row ids (ids >= B pad a short queue at its end), ``n_rows`` (n_dev,) the
    real rows of each queue (``_device_rows``) and ``rows`` the queue length: that of
    ``max(B, table_rows)`` rows (``MjxOptions.table_rows``; the padding ids never run)."""
    rows = -(-max(B, table_rows or 0) // n_dev)
    ids = np.concatenate([scheduler.longest_first(v_max_m_s, B), np.arange(B, rows * n_dev)])
    return ids.reshape(rows, n_dev).T.reshape(-1), _device_rows(B, n_dev), rows


def _device_rows(B: int, n_dev: int) -> np.ndarray:
    """(n_dev,) real rows in each device's queue: the k-th device takes rows k, k + n_dev, ... of the order."""
    return np.array([len(range(k, B, n_dev)) for k in range(n_dev)], np.int32)


DEFAULT_SLOTS = 65_536


@dataclasses.dataclass(frozen=True)
class MjxOptions:
    """``run``'s options, checked when made (one ``InputError`` for the first bad one).

    Attributes:
        impl: ``"jax"`` (MJX-JAX) or ``"warp"`` (MJX-Warp physics; needs warp-lang, one device).
        chunk_ticks: ticks per jitted call between refills (or between lock-step's done checks).
        refill: a fixed set of slots per device refilled from the row queue; False: lock-step.
        slots: slots per device (None: min(rows per device, ``DEFAULT_SLOTS``)).
        devices: the first ``devices`` local devices (None: all).
        progress: called with the count of finished rollouts (refill only).
        trace: per-tick traces, lock-step over the full ``cfg.n_ticks``.
        solver_iterations: MJX's Newton iteration cap instead of the model's (None: the model's).
        ls_iterations: MJX's line-search iteration cap instead of the model's (None: the model's).
        stepping: ``"uniform"``; ``"adaptive"``: two slot pools per device, a contact pool on the
            full model and a contact-free pool at ``coarse_substeps`` per tick (``_adaptive_fns``,
            docs/method.md §12.1; refill, impl jax and the model's solver only).
        coarse_substeps: physics steps per tick of the contact-free pool (None: ``defaults.COARSE_SUBSTEPS``).
        contact_slots: the contact pool's slots per device, part of ``slots`` (None: ``pool_sizes``).
        table_rows: the row table's length, the rows padded to it (None: the rows'): a sweep's last,
            shorter chunk runs the compiled shapes of its others (one compile per process; the
            padding rows are never queued, so no row changes; docs/method.md §12.1).
    """

    impl: str = "jax"
    chunk_ticks: int = 25
    refill: bool = True
    slots: int | None = None
    devices: int | None = None
    progress: Callable[[int], None] | None = None
    trace: bool = False
    solver_iterations: int | None = None
    ls_iterations: int | None = None
    stepping: str = "uniform"
    coarse_substeps: int | None = None
    contact_slots: int | None = None
    table_rows: int | None = None

    def __post_init__(self):
        from skinjax.errors import InputError

        for name in ("coarse_substeps", "contact_slots", "table_rows"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise InputError(name, f"must be an integer >= 1 (got {v!r})")
        if self.stepping not in defaults.STEPPINGS:
            raise InputError("stepping", f"unknown {self.stepping!r}; choose one of {', '.join(defaults.STEPPINGS)}")
        if self.stepping == "adaptive":
            why = ("impl warp" if self.impl != "jax" else "a solver cap" if self.solver_iterations or self.ls_iterations
                   else "lock-step or a trace" if not self.refill or self.trace else None)
            if why:
                raise InputError("stepping", f"adaptive runs on the refill engine with impl jax and the model's "
                                             f"solver, not with {why}")

        for name in ("solver_iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 100):
                raise InputError(name, f"must be an integer in 1..100 (got {v!r})")
        if self.impl not in IMPLS:
            raise InputError("impl", f"unknown {self.impl!r}; choose one of {', '.join(IMPLS)}")
        if self.impl == "warp":
            try:
                import warp  # noqa: F401
            except ImportError:
                raise InputError("impl", "warp needs warp-lang (pip install 'skinjax[warp]')") from None
            if (self.devices or len(jax.local_devices())) > 1:  # MJX-Warp under shard_map is not checked here
                raise InputError("devices", "impl warp runs on one device; pass devices=1")
        if not (isinstance(self.chunk_ticks, int) and self.chunk_ticks >= 1):
            raise InputError("chunk_ticks", f"must be an integer >= 1 (got {self.chunk_ticks!r})")
        if self.slots is not None and not (isinstance(self.slots, int) and self.slots >= 1):
            raise InputError("slots", f"must be an integer >= 1 (got {self.slots!r})")
        n = len(jax.local_devices())
        if self.devices is not None and not (isinstance(self.devices, int) and 1 <= self.devices <= n):
            raise InputError("devices", f"must be between 1 and the {n} local device(s) (got {self.devices!r})")

    @property
    def solver(self) -> tuple | None:
        """(Newton, line-search) iteration caps for ``_stages`` (either None: the model's), or None."""
        if self.solver_iterations is None and self.ls_iterations is None:
            return None
        return self.solver_iterations, self.ls_iterations


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), opts: MjxOptions | None = None, **kw) -> Result:
    """Run a batch on MJX with ``opts`` (``MjxOptions``; or its fields as keywords).

    impl ``"warp"``: MJX-Warp physics on an NVIDIA GPU, or the CPU (docs/method.md §12). refill
    (default): a fixed set of slots per device, each refilled from the row queue when its rollout
    is done (``scheduler``), every ``chunk_ticks`` ticks. ``refill=False`` runs the batch in
    lock-step (all rows at once, until the slowest is done; ``chunk_ticks`` between checks).
    solver_iterations / ls_iterations 1 / 4 (the model's: 4 / 8) ran the GPU sweep workload 1.5x
    faster with the same outcomes (docs/method.md §12). Results come back in row order either way.
    """
    opts = options_of(MjxOptions, opts, kw)
    if cfg.passive_arm:
        from skinjax.errors import InputError

        raise InputError("passive_arm", "the passive-arm validation runs on the mujoco backend only")
    if opts.stepping == "adaptive":
        return _run_adaptive(params, cfg, opts)
    if opts.refill and not opts.trace:
        return _run_refill(params, cfg, opts)
    key = cfg if opts.trace else cfg.without_time_limit()
    cs, traces = _lockstep_fns(key, system.build(key).digest, opts.impl, opts.chunk_ticks, opts.trace, opts.solver)(
        jax.tree_util.tree_map(jnp.asarray, params), rollout.time_limit(cfg))
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)
    return Result(to_np(cs), params, to_np(traces) if opts.trace else None)
