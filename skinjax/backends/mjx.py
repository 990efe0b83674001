"""MJX backend: physics, kinematics and ``rollout.step`` in one jitted ``lax.scan`` over ticks
with ``vmap`` over rollouts; the body part's mass and spring are batched model fields (an
``in_axes`` tree), so a sweep over them never recompiles. The GPU default (float32)."""
from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import skinjax.system
from skinjax import contacts, defaults, kinematics, rollout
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


class TickOut(NamedTuple):
    """One rollout's control tick (``Stages.tick``; under ``vmap`` each leaf gains the slot axis).

    Attributes:
        data: MJX ``Data`` after the tick's physics steps, the body part's command applied.
        state: the rollout's ``rollout.State`` after ``rollout.step``.
        row: the tick's ``rollout.trace_row`` (lock-step traces keep it; the slot engines drop it).
    """

    data: Any
    state: rollout.State
    row: Any


class Stages(NamedTuple):
    """What ``_stages`` gives the engines: the model and the per-rollout functions they share.

    Attributes:
        model: the MJX model (``mjx.put_model``; ``common.contact_free_model``'s with ``coarse_substeps``).
        meta: the model's ``ModelMeta``.
        tick: ``(mxi, data, state, params, limit) -> TickOut``: one control tick of one rollout.
        initial: ``(mxi, n_worlds) -> Slots``: one rollout's start (the start pose after a forward
            pass, ``rollout.init``'s state).
    """

    model: Any
    meta: ModelMeta
    tick: Callable
    initial: Callable


def _stages(cfg: SimConfig, impl: str, solver: tuple | None = None, coarse_substeps: int | None = None) -> Stages:
    """The per-rollout functions both schedules share: one control tick and the initial state.

    impl ``"warp"``: MJX-Warp steps the physics; the controller's kinematics stay MJX-JAX,
    computed from the stepped ``qpos``/``qvel`` on an unbatched model (the arm's tree holds no
    swept field), as the C backend does. ``initial(mxi, n_worlds)``: ``n_worlds`` is the batch size
    (static), which sizes Warp's contact buffer, shared by all worlds. ``solver``: (Newton
    iterations, line-search iterations) instead of the model's, either None for the model's
    (docs/method.md §12). ``coarse_substeps``: the contact-free phase's model and tick instead
    (``common.contact_free_model``, docs/method.md §12.1)."""
    mjx = _mjx()
    system = skinjax.system.build(cfg)
    m, meta = system.model, system.meta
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

    def tick_one(mxi, d, cs, p, limit) -> TickOut:
        d, sens = physics_tick(mxi, d, cs.qd_cmd, cfg, meta, drop_bits, coarse_substeps)
        kin = kin_of(mxi, d)
        cs = rollout.step(cs, kin, sens, p, system, limit)
        qpos, qvel = apply_human(d.qpos, d.qvel, cs.human.cmd, cs.human.pose, meta, xp=jnp)
        return TickOut(data=d.replace(qpos=qpos, qvel=qvel), state=cs, row=rollout.trace_row(cs, kin))

    def initial(mxi, n_worlds: int) -> Slots:
        if impl == "warp":
            d = mjx.make_data(m, impl="warp", naconmax=n_worlds * per_world, njmax=njmax)
        else:
            d = mjx.make_data(mxi)
        q0 = jnp.asarray(system.robot.start_pose_rad, jnp.float32)
        d = d.replace(qpos=d.qpos.at[jnp.asarray(meta.joint_qpos_adr)].set(q0))
        d = mjx.forward(mxi, d)
        return Slots(data=d, state=rollout.init(kin_of(mxi, d), system))

    return Stages(model=mx, meta=meta, tick=tick_one, initial=initial)


# -- the engines' carries (pytrees: jit carries them, shard_map splits their leading slot/row axis by
# device; every shape below is one device's: S its slots, n its queue's rows)


class Slots(NamedTuple):
    """Some slots' physics and controller state, stepped together.

    Attributes:
        data: MJX ``Data``, each leaf (S, ...) (MJX-Warp's contact buffers: shared by the S worlds).
        state: the slots' ``rollout.State``, each leaf (S, ...).
    """

    data: Any
    state: rollout.State


class Pool(NamedTuple):
    """A fixed set of slots and the rows they run.

    Attributes:
        data: MJX ``Data``, each leaf (S, ...).
        state: the slots' ``rollout.State``, each leaf (S, ...); a done slot is frozen.
        slot_rows: (S,) int32, each slot's row (a position in the device's table), -1 an idle slot.
    """

    data: Any
    state: rollout.State
    slot_rows: jax.Array


class RefillCarry(NamedTuple):
    """What a uniform refill chunk hands the next (``_refill_fns``).

    Attributes:
        slots: the device's slots, all on one model at ``cfg.substeps`` per tick.
        queue: the device's ``scheduler.Queue`` over its rows, with the records banked so far.
    """

    slots: Pool
    queue: scheduler.Queue


class AdaptiveStats(NamedTuple):
    """The adaptive chunk's counts, slot-ticks each: (1,) int32 per device in a chunk, Python ints
    once the host has summed the devices' (``ChunkCounts.summed``) and the chunks' (``_AdaptiveTally``).

    Attributes:
        contact_slot_ticks: running slots on the contact pool (``stage_s["full_slot_ticks"]``).
        free_slot_ticks: contact-free slots stepped (not held).
        held_slot_ticks: contact-free slots held, frozen, for the contact pool.
        present_slot_ticks: running contact-pool slots with the body part present.
        unparked_slot_ticks: contact-free slots stepped with the body part not parked; must stay 0
            (``ContactFreeStepError``).
    """

    contact_slot_ticks: Any
    free_slot_ticks: Any
    held_slot_ticks: Any
    present_slot_ticks: Any
    unparked_slot_ticks: Any

    @classmethod
    def zeros(cls) -> AdaptiveStats:
        """Every count 0, one device's: (1,) int32 each."""
        return cls(**{k: jnp.zeros(1, jnp.int32) for k in cls._fields})


class AdaptiveCarry(NamedTuple):
    """What a phase-adaptive chunk hands the next (``_adaptive_fns``).

    Attributes:
        contact: the contact pool, ``n_contact`` slots on the full model at ``cfg.substeps`` per tick.
        free: the contact-free pool, ``n_free`` slots on ``common.contact_free_model`` at
            ``coarse_substeps`` per tick.
        queue: the device's ``scheduler.Queue`` over its rows, with the records banked so far.
        contact_start, free_start: a refilled slot's start on each pool, leaves (1, ...): the start
            pose at rest, the same for every row.
    """

    contact: Pool
    free: Pool
    queue: scheduler.Queue
    contact_start: Slots
    free_start: Slots


class Engine(NamedTuple):
    """A slot engine's jitted functions over ``mesh`` (one device per table slice, ``ROWS``).

    Attributes:
        mesh: the devices, axis ``"d"``.
        start: ``(table, n_rows) -> carry``: idle slots and an empty queue per device.
        chunk: ``(carry, table, limit) -> (carry, counts)``: bank, refill and ``chunk_ticks`` ticks;
            ``counts`` the chunk's ``ChunkCounts``, each leaf (n_dev,) int32. Donates the carry.
        bank: ``carry -> carry`` with the done slots' records banked. Donates the carry.
    """

    mesh: Any
    start: Callable
    chunk: Callable
    bank: Callable


class ChunkCounts(NamedTuple):
    """A chunk's counts beside its carry (not in it: the next call takes the carry over): each leaf
    (1,) int32 per device, so (n_dev,) as the host gets them; ``summed`` adds up the devices'.

    Attributes:
        finished: rollouts finished (banked, or done in a slot).
        stats: the adaptive engine's ``AdaptiveStats`` of this chunk; None for uniform refill.
    """

    finished: Any
    stats: AdaptiveStats | None = None

    def summed(self) -> ChunkCounts:
        """The counts as Python ints, each summed over the devices in int64 (a run's slot-ticks
        outgrow int32); one transfer from the devices."""
        return jax.tree_util.tree_map(lambda x: int(np.asarray(x).astype(np.int64).sum()), jax.device_get(self))


ROWS = PartitionSpec("d")  # a leading axis split over the devices: slots, table rows, queue positions
REPLICATED = PartitionSpec()


def _gather(tree, idx):
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def _bank_pool(queue: scheduler.Queue, pool: Pool) -> tuple[scheduler.Queue, Pool]:
    """``scheduler.bank`` for a pool: its done slots' records into the queue, those slots freed."""
    queue, slot_rows = scheduler.bank(queue, pool.slot_rows, pool.state.done, rollout.record(pool.state), xp=jnp)
    return queue, pool._replace(slot_rows=slot_rows)


def _idle_frozen(slots: Slots, slot_rows) -> Slots:
    """``slots`` with the idle ones (row -1) done: they stay frozen."""
    return slots._replace(state=dataclasses.replace(slots.state, done=slots.state.done | (slot_rows < 0)))


def _sharded(devices: tuple, start, chunk, bank) -> Engine:
    """``start``, ``chunk`` and ``bank`` jitted over a mesh of ``devices``, each on its own rows. The
    time limit is replicated: every device's slots run to the same one."""
    mesh = Mesh(np.asarray(devices), ("d",))
    smap = lambda f, in_specs, out_specs: jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs,
                                                        check_vma=False)
    return Engine(mesh, jax.jit(smap(start, (ROWS, ROWS), ROWS)),
                  jax.jit(smap(chunk, (ROWS, ROWS, (REPLICATED, REPLICATED)), (ROWS, ROWS)), donate_argnums=0),
                  jax.jit(smap(bank, (ROWS,), ROWS), donate_argnums=0))


@functools.lru_cache(maxsize=16)
def _lockstep_fns(cfg: SimConfig, digest: str, impl: str, chunk_ticks: int, trace: bool, solver: tuple | None = None):
    """Lock-step: the whole batch from start to the end of its slowest rollout. Without traces one
    compiled function serves every time limit (``run_batch(params, limit)``); a trace's horizon is
    its scan's length."""
    stages = _stages(cfg, impl, solver)

    @jax.jit
    def run_batch(params, limit):
        mxb, axes = batched_model(stages.model, stages.meta, params)
        slots0 = jax.vmap(functools.partial(stages.initial, n_worlds=params.policy_id.shape[0]), in_axes=(axes,))(mxb)
        vtick = jax.vmap(stages.tick, in_axes=(axes, 0, 0, 0, None))

        def tick(slots: Slots, _):
            out = vtick(mxb, slots.data, slots.state, params, limit)
            return Slots(out.data, out.state), (out.row if trace else None)

        if trace:  # every tick is recorded, so the horizon is fixed (done rollouts stay frozen)
            end, rows = jax.lax.scan(tick, slots0, None, length=cfg.n_ticks)
            return end.state, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), rows)
        n_chunks = -(-limit[0] // chunk_ticks)

        def chunk(carry):
            slots, i = carry
            slots, _ = jax.lax.scan(tick, slots, None, length=chunk_ticks)
            return slots, i + 1

        def more(carry):
            slots, i = carry
            return (i < n_chunks) & ~jnp.all(slots.state.done)

        end, _ = jax.lax.while_loop(more, chunk, (slots0, jnp.asarray(0)))
        return end.state, None

    return run_batch


@functools.lru_cache(maxsize=8)
def _refill_fns(cfg: SimConfig, digest: str, impl: str, chunk_ticks: int, n_slots: int, devices: tuple,
                solver: tuple | None = None) -> Engine:
    """Slot refill, per device: ``n_slots`` slots run ``chunk_ticks`` ticks per call; at each call's
    start the ``scheduler`` banks the done slots' ``Record``s and refills the free slots from the
    device's queue; MJX resets the refilled slots and advances all of them. Each device owns a
    disjoint slice of the rows (its ``scheduler.Queue`` over its table), so nothing on the hot path
    is collective; shapes never change, nothing recompiles. The carry: ``RefillCarry``."""
    stages = _stages(cfg, impl, solver)
    fresh = lambda mxb, axes: jax.vmap(functools.partial(stages.initial, n_worlds=n_slots), in_axes=(axes,))(mxb)

    def start(table, n_rows) -> RefillCarry:
        p = jax.tree_util.tree_map(lambda x: x[jnp.arange(n_slots) % x.shape[0]], table)
        mxb, axes = batched_model(stages.model, stages.meta, p)
        slots = fresh(mxb, axes)
        cs = dataclasses.replace(slots.state, done=jnp.ones_like(slots.state.done))
        rows = table.policy_id.shape[0]  # the device's table is in its queue's order
        queue = scheduler.new_queue(jnp.arange(rows), n_rows, rows, rollout.record(cs), xp=jnp)
        return RefillCarry(Pool(slots.data, cs, jnp.full(n_slots, -1, jnp.int32)), queue)

    def bank(carry: RefillCarry) -> RefillCarry:
        queue, slots = _bank_pool(carry.queue, carry.slots)
        return RefillCarry(slots, queue)

    def chunk(carry: RefillCarry, table, limit):
        carry = bank(carry)
        queue, slot_rows, take = scheduler.refill(carry.queue, carry.slots.slot_rows, xp=jnp)
        p = jax.tree_util.tree_map(lambda x: x[jnp.maximum(slot_rows, 0)], table)
        mxb, axes = batched_model(stages.model, stages.meta, p)

        def reset(slots: Slots) -> Slots:
            new = fresh(mxb, axes)
            return Slots(_select_data(take, new.data, slots.data), _select(take, new.state, slots.state))

        slots = jax.lax.cond(jnp.any(take), reset, lambda slots: slots, Slots(carry.slots.data, carry.slots.state))
        slots = _idle_frozen(slots, slot_rows)
        vtick = jax.vmap(stages.tick, in_axes=(axes, 0, 0, 0, None))

        def tick(slots: Slots, _):
            out = vtick(mxb, slots.data, slots.state, p, limit)
            return Slots(out.data, out.state), None

        slots, _ = jax.lax.scan(tick, slots, None, length=chunk_ticks)
        finished = scheduler.n_finished(queue, slot_rows, slots.state.done, xp=jnp)
        return (RefillCarry(Pool(slots.data, slots.state, slot_rows), queue), ChunkCounts(finished.reshape(1)))

    return _sharded(devices, start, chunk, bank)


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


def migration_order(contact_rows, contact_done, contact_present, free_rows, free_done, free_present):
    """Where each slot of the two pools goes at a chunk boundary (docs/method.md §12.1): indices into
    the contact pool's slots followed by the contact-free pool's, the first ``len(contact_rows)`` of
    the result the new contact pool, the rest the new contact-free pool. The contact pool keeps its
    rollouts whose body part is present, then takes the held ones (present in the contact-free
    pool), then keeps its other running rollouts, then empty slots; running rollouts without a body
    part fill the contact-free pool. A present rollout never lands in the contact-free pool unless
    the contact pool is full of present ones (it then stays held there)."""
    run_contact, run_free = (contact_rows >= 0) & ~contact_done, (free_rows >= 0) & ~free_done
    key = jnp.concatenate([jnp.where(run_contact & contact_present, 0, jnp.where(run_contact, 2, 3)),
                           jnp.where(run_free & free_present, 1, jnp.where(run_free, 4, 3))])
    return jnp.argsort(key, stable=True)


class _PoolModel(NamedTuple):
    """A pool's rows' parameters and their batched model (``batched_model``)."""

    params: RolloutParams
    model: Any
    axes: Any


class _Ticking(NamedTuple):
    """The adaptive chunk's scan carry: both pools' slots and this chunk's ``AdaptiveStats`` so far."""

    contact: Slots
    free: Slots
    stats: AdaptiveStats


@functools.lru_cache(maxsize=8)
def _adaptive_fns(cfg: SimConfig, digest: str, chunk_ticks: int, n_contact: int, n_free: int, coarse_substeps: int,
                  devices: tuple) -> Engine:
    """Phase-adaptive slot refill (docs/method.md §12.1), per device: a contact pool of ``n_contact``
    slots on the full model at ``cfg.substeps`` and a contact-free pool of ``n_free`` on
    ``common.contact_free_model`` at ``coarse_substeps``, each a fixed shape in one compiled chunk.
    A contact-free slot whose controller spawns the body part holds, frozen, until the chunk ends;
    at each chunk's start both pools bank, the slots migrate (``migration_order``; qpos, qvel,
    warm start, ... and the controller state carried, the destination's own contact buffers kept)
    and the free slots refill, contact-free pool first. The carry: ``AdaptiveCarry``."""
    contact_stages = _stages(cfg, "jax")
    free_stages = _stages(cfg, "jax", coarse_substeps=coarse_substeps)
    meta = contact_stages.meta
    human = slice(meta.human_qpos_adr, meta.human_qpos_adr + 3)
    park = jnp.asarray(PARK_QPOS[:3], jnp.float32)

    def pool_model(mx, table, slot_rows) -> _PoolModel:
        p = _gather(table, jnp.maximum(slot_rows, 0))
        model, axes = batched_model(mx, meta, p)
        return _PoolModel(params=p, model=model, axes=axes)

    def models(table, contact_rows, free_rows) -> tuple[_PoolModel, _PoolModel]:
        return pool_model(contact_stages.model, table, contact_rows), pool_model(free_stages.model, table, free_rows)

    def fresh(init, pm: _PoolModel, n) -> Slots:
        return jax.vmap(functools.partial(init, n_worlds=n), in_axes=(pm.axes,))(pm.model)

    def start(table, n_rows) -> AdaptiveCarry:
        rows = table.policy_id.shape[0]
        contact_pm, free_pm = models(table, jnp.arange(n_contact) % rows, jnp.arange(n_free) % rows)
        contact = fresh(contact_stages.initial, contact_pm, n_contact)
        free = fresh(free_stages.initial, free_pm, n_free)
        # a refilled slot starts from its pool's first slot's start: the start pose, at rest, the
        # same for every row (the body part's mass and spring enter at the first step, which
        # recomputes all but the state), so the chunk needs no forward pass of its own
        first = lambda t: _gather(t, jnp.zeros(1, jnp.int32))
        contact_start = Slots(first(contact.data), first(contact.state))
        free_start = Slots(first(free.data), first(free.state))
        idle = lambda s: dataclasses.replace(s.state, done=jnp.ones_like(s.state.done))
        contact, free = contact._replace(state=idle(contact)), free._replace(state=idle(free))
        queue = scheduler.new_queue(jnp.arange(rows), n_rows, rows, rollout.record(free.state), xp=jnp)
        return AdaptiveCarry(contact=Pool(contact.data, contact.state, jnp.full(n_contact, -1, jnp.int32)),
                             free=Pool(free.data, free.state, jnp.full(n_free, -1, jnp.int32)), queue=queue,
                             contact_start=contact_start, free_start=free_start)

    def bank(carry: AdaptiveCarry) -> AdaptiveCarry:
        queue, contact = _bank_pool(carry.queue, carry.contact)
        queue, free = _bank_pool(queue, carry.free)
        return carry._replace(contact=contact, free=free, queue=queue)

    def migrate(contact: Pool, free: Pool) -> tuple[Pool, Pool]:
        order = migration_order(contact.slot_rows, contact.state.done, _present(contact.state),
                                free.slot_rows, free.state.done, _present(free.state))
        to_contact, to_free = order[:n_contact], order[n_contact:]
        cs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), contact.state, free.state)
        rows = jnp.concatenate([contact.slot_rows, free.slot_rows])
        # only the rollouts' state moves: each slot keeps its own data (its pool's buffers), and the
        # next step's forward pass recomputes everything else from the state
        state = {k: jnp.concatenate([getattr(contact.data, k), getattr(free.data, k)]) for k in _CARRIED}
        contact_data = contact.data.replace(**{k: v[to_contact] for k, v in state.items()})
        free_data = free.data.replace(**{k: v[to_free] for k, v in state.items()})
        return (Pool(contact_data, _gather(cs, to_contact), rows[to_contact]),
                Pool(free_data, _gather(cs, to_free), rows[to_free]))

    def chunk(carry: AdaptiveCarry, table, limit):
        carry = bank(carry)
        contact, free = migrate(carry.contact, carry.free)
        queue, free_rows, free_take = scheduler.refill(carry.queue, free.slot_rows, xp=jnp)
        queue, contact_rows, contact_take = scheduler.refill(queue, contact.slot_rows, xp=jnp)
        contact_pm, free_pm = models(table, contact_rows, free_rows)
        first = lambda t: jax.tree_util.tree_map(lambda x: x[0], t)
        contact_start, free_start = first(carry.contact_start), first(carry.free_start)
        # the refilled slots' start; idle slots stay frozen
        contact = Slots(_select_state(contact_take, contact_start.data, contact.data),
                        _select(contact_take, contact_start.state, contact.state))
        free = Slots(_select_state(free_take, free_start.data, free.data),
                     _select(free_take, free_start.state, free.state))
        contact, free = _idle_frozen(contact, contact_rows), _idle_frozen(free, free_rows)
        contact_vtick = jax.vmap(contact_stages.tick, in_axes=(contact_pm.axes, 0, 0, 0, None))
        free_vtick = jax.vmap(free_stages.tick, in_axes=(free_pm.axes, 0, 0, 0, None))

        def tick(c: _Ticking, _):
            contact, free = c.contact, c.free
            run_contact = ~contact.state.done
            out = contact_vtick(contact_pm.model, contact.data, contact.state, contact_pm.params, limit)
            stepped_contact = Slots(out.data, out.state)
            hold = _present(free.state) & ~free.state.done  # spawned in this chunk: waits for the contact pool
            stepping = ~free.state.done & ~hold
            unparked = stepping & ~jnp.all(free.data.qpos[:, human] == park, axis=-1)
            out = free_vtick(free_pm.model, free.data, free.state, free_pm.params, limit)
            free = Slots(_select_state(~hold, out.data, free.data), _select(~hold, out.state, free.state))
            n = lambda x: x.sum(dtype=jnp.int32)
            stats = jax.tree_util.tree_map(jnp.add, c.stats, AdaptiveStats(
                contact_slot_ticks=n(run_contact), free_slot_ticks=n(stepping), held_slot_ticks=n(hold),
                present_slot_ticks=n(run_contact & _present(contact.state)), unparked_slot_ticks=n(unparked)))
            return _Ticking(stepped_contact, free, stats), None

        # this chunk's counts only (the host sums them in int64: a run's slot-ticks outgrow int32)
        end, _ = jax.lax.scan(tick, _Ticking(contact, free, AdaptiveStats.zeros()), None, length=chunk_ticks)
        contact = Pool(end.contact.data, end.contact.state, contact_rows)
        free = Pool(end.free.data, end.free.state, free_rows)
        finished = scheduler.n_finished(queue, contact_rows, contact.state.done, xp=jnp) + scheduler.finished(
            free_rows, free.state.done).sum(dtype=jnp.int32)
        # the finished count and the stats apart from the carry, which the next call takes over
        return (AdaptiveCarry(contact, free, queue, carry.contact_start, carry.free_start),
                ChunkCounts(finished.reshape(1), end.stats))

    return _sharded(devices, start, chunk, bank)


def pool_sizes(slots: int, contact_slots: int | None) -> tuple[int, int]:
    """(contact pool, contact-free pool) per device from the slots per device: the contact pool
    ``contact_slots`` or ``slots * defaults.CONTACT_POOL_SHARE`` (at least 1), the rest contact-free
    (at least 1)."""
    n_contact = contact_slots or max(1, int(np.ceil(slots * defaults.CONTACT_POOL_SHARE)))
    n_contact = min(n_contact, max(slots - 1, 1))
    return n_contact, max(slots - n_contact, 1)


# -- the host side: one loop drives either engine


@dataclasses.dataclass
class _AdaptiveTally:
    """The adaptive engine's counts on the host: summed over the chunks, checked after each."""

    n_contact: int
    n_free: int
    total: AdaptiveStats = dataclasses.field(
        default_factory=lambda: AdaptiveStats(**dict.fromkeys(AdaptiveStats._fields, 0)))

    def add(self, stats: AdaptiveStats) -> None:
        """One chunk's ``AdaptiveStats`` (``ChunkCounts.summed``'s ints) into the total."""
        self.total = jax.tree_util.tree_map(lambda a, b: a + b, self.total, stats)
        if stats.unparked_slot_ticks:  # checked inside the chunk on every tick
            raise ContactFreeStepError(f"{stats.unparked_slot_ticks} contact-free slot-ticks stepped with the body "
                                       f"part not parked")

    def stage_s(self) -> dict[str, int]:
        s = self.total
        return {"full_slot_ticks": s.contact_slot_ticks, "free_slot_ticks": s.free_slot_ticks,
                "held_slot_ticks": s.held_slot_ticks, "present_slot_ticks": s.present_slot_ticks,
                "contact_slots": self.n_contact, "free_slots": self.n_free}


def _run_slots(params: RolloutParams, cfg: SimConfig, opts: MjxOptions,
               engine_of: Callable[[SimConfig, int, tuple], tuple[Engine, _AdaptiveTally | None]]) -> Result:
    """The host loop of a slot engine: the devices' queues and table, one chunk queued behind the one
    waited for (the devices never idle between chunks) until every row is banked, then the records in
    row order. ``engine_of(key, slots, devices)``: the engine for the config without its time limit,
    ``slots`` per device, and its tally of the chunks' stats (None: it has none)."""
    local = jax.local_devices()
    n_dev = opts.devices or len(local)
    clock = Clock()
    B = int(np.asarray(params.policy_id).shape[0])
    order, n_rows, rows = device_queues(params.task.v_max_m_s, B, n_dev, opts.table_rows)
    key = cfg.without_time_limit()  # and the System's digest: an edited robot or task file is another model
    engine, tally = engine_of(key, int(min(opts.slots or DEFAULT_SLOTS, rows)), tuple(local[:n_dev]))
    limit = rollout.time_limit(cfg)
    put = lambda x: jax.device_put(x, NamedSharding(engine.mesh, ROWS))
    table = put(jax.tree_util.tree_map(lambda x: np.asarray(x)[np.minimum(order, B - 1)], params))
    guard = scheduler.ProgressGuard(cfg.n_ticks, slack_ticks=2 * opts.chunk_ticks)
    unfinished = lambda carry: scheduler.unfinished(engine.bank(carry).queue.banked, B, order)
    clock.started()
    carry, counts = engine.chunk(engine.start(table, put(n_rows)), table, limit)
    while True:  # one call queued behind the one we wait for: the devices never idle between chunks
        queued, queued_counts = engine.chunk(carry, table, limit)
        read = counts.summed()
        if tally is not None:
            tally.add(read.stats)
        if opts.progress is not None:
            opts.progress(read.finished)
        if read.finished >= B:
            break
        guard.update(read.finished, opts.chunk_ticks, lambda q=queued: unfinished(q))
        carry, counts = queued, queued_counts
    final = jax.block_until_ready(engine.bank(queued))  # the queued chunk ran on done slots only: no ticks
    clock.stepped()
    out = scheduler.in_row_order(final.queue.out, B, order)
    return Result(out, params, None, tally.stage_s() if tally is not None else None, timing=clock.split())


def _run_refill(params: RolloutParams, cfg: SimConfig, opts: MjxOptions) -> Result:
    def engine_of(key, slots, devices):
        return _refill_fns(key, skinjax.system.build(key).digest, opts.impl, opts.chunk_ticks, slots, devices,
                           opts.solver), None

    return _run_slots(params, cfg, opts, engine_of)


def _run_adaptive(params: RolloutParams, cfg: SimConfig, opts: MjxOptions) -> Result:
    def engine_of(key, slots, devices):
        n_contact, n_free = pool_sizes(slots, opts.contact_slots)
        engine = _adaptive_fns(key, skinjax.system.build(key).digest, opts.chunk_ticks, n_contact, n_free,
                               opts.coarse_substeps or defaults.COARSE_SUBSTEPS, devices)
        return engine, _AdaptiveTally(n_contact, n_free)

    return _run_slots(params, cfg, opts, engine_of)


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
    run_batch = _lockstep_fns(key, skinjax.system.build(key).digest, opts.impl, opts.chunk_ticks, opts.trace,
                              opts.solver)
    cs, traces = run_batch(jax.tree_util.tree_map(jnp.asarray, params), rollout.time_limit(cfg))
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)
    return Result(to_np(cs), params, to_np(traces) if opts.trace else None)
