"""Stage: the human body part (docs/method.md §3): where and when it appears, when it withdraws.

It appears, at rest, just ahead of the chosen pad of the scenario's robot part (the paper's rule, or
the row's ``spawn_pad``; head-on or at the row's approach angle), once the task has covered
``trigger_progress`` of the scenario's phase; it withdraws ``release_delay_s`` after
its first contact ends, or when its lifetime is over.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import defaults as D
from skinjax.kinematics import Kinematics
from skinjax.model import ModelMeta
from skinjax.rollout.common import unit
from skinjax.rollout.detection import pad_distance_m
from skinjax.rollout.types import HumanCmd, HumanParams, HumanState, Mode

if TYPE_CHECKING:
    from skinjax.system import System


def quat_x_to(n):
    """Unit quaternion (w, x, y, z) rotating the x axis onto the unit vector n."""
    q = jnp.stack([1.0 + n[0], jnp.zeros_like(n[0]), -n[2], n[1]])
    nq = jnp.linalg.norm(q)
    return jnp.where(nq > 1e-6, q / jnp.where(nq > 1e-6, nq, 1.0), jnp.array([0.0, 0.0, 0.0, 1.0], n.dtype))


def ahead_distance_m(u, axis, half_length_m, clearance_m):
    """Distance s along unit u from a capsule's centre to where a sphere just clears it.

    The capsule's segment has unit ``axis`` and ``half_length_m``; ``clearance_m`` is the sum of
    radii plus a gap. The side of the capsule is met if |u.a| s <= h, else its end cap.
    """
    ua = jnp.abs(jnp.dot(u, axis))
    perp = jnp.sqrt(jnp.maximum(1.0 - ua**2, 0.0))
    s_side = clearance_m / jnp.maximum(perp, 1e-9)
    h = half_length_m
    s_cap = h * ua + jnp.sqrt(jnp.maximum((h * ua) ** 2 - h**2 + clearance_m**2, 0.0))
    return jnp.where(ua * s_side <= h, s_side, s_cap)


PAD_TIE_COS = 1e-3  # cosines this close count as equal: the faster pad is hit


def target_pad(kin: Kinematics, meta: ModelMeta, body_part, pad_vel_m_s, direction):
    """The pad of ``body_part`` the body part meets, as the paper chooses it: the one whose velocity
    direction is most similar to the TCP's (cosine of the two velocities), a near-tie going to the
    faster pad (docs/method.md §3). Pads at rest have no direction and are skipped; with the whole
    part at rest, the pad whose outward normal best faces the task's ``direction``."""
    in_part = jnp.asarray(meta.pad_body_part) == body_part
    tcp_vel = kin.tcp_jac[:3] @ kin.qd
    speed = jnp.linalg.norm(pad_vel_m_s, axis=-1)
    moving = in_part & (speed > D.UNDEFINED_SPEED_M_S)
    cos = (pad_vel_m_s @ unit(tcp_vel, direction)) / jnp.maximum(speed, D.UNDEFINED_SPEED_M_S)
    best = jnp.max(jnp.where(moving, cos, -jnp.inf))
    by_velocity = jnp.argmax(jnp.where(moving & (cos >= best - PAD_TIE_COS), speed, -jnp.inf))
    by_normal = jnp.argmax(jnp.where(in_part, kin.pad_normal @ direction, -jnp.inf))
    return jnp.where(jnp.any(moving), by_velocity, by_normal).astype(jnp.int32)


def approach_dir(u, axis, normal, approach_rad):
    """The unit direction from a pad to where the body part appears: the pad's motion ``u`` tilted by
    ``approach_rad`` about the pad's ``axis``, towards its outward ``normal`` (docs/method.md §3). The
    tilt stays in the plane across the capsule, so the pad meets the body part on its side at about
    that angle; a pad moving along its own axis tilts towards its normal instead."""
    w = jnp.cross(axis, u)
    w = jnp.where(jnp.dot(w, normal) < 0, -w, w)
    across = normal - jnp.dot(normal, u) * u
    w = unit(w, unit(across, jnp.cross(u, jnp.array([0.0, 0.0, 1.0], u.dtype))))
    return jnp.cos(approach_rad) * u + jnp.sin(approach_rad) * w


def spawn_pose(kin: Kinematics, meta: ModelMeta, pad_vel_m_s, pad, approach_rad=0.0):
    """Free-joint pose (7,) of the body part just clear of ``pad``, along the pad's motion (tilted by
    ``approach_rad``, ``approach_dir``); its spring's axis points along that line."""
    u = unit(pad_vel_m_s[pad], kin.pad_normal[pad])
    u = jnp.where(approach_rad != 0, approach_dir(u, kin.pad_axis[pad], kin.pad_normal[pad], approach_rad), u)
    clearance = meta.pad_radius_m + meta.human_radius_m + D.SPAWN_GAP_M
    link_capsules = np.ndim(clearance) > 0  # a radius per pad: the pads are the links' capsules (the iiwa's)
    if link_capsules:
        clearance = jnp.asarray(clearance, jnp.float32)[pad]
    half = jnp.asarray(meta.pad_half_length_m, jnp.float32)
    s = ahead_distance_m(u, kin.pad_axis[pad], half[pad], clearance)
    if link_capsules:
        s = clear_of_all_pads(kin, meta, kin.pad_pos[pad], u, s)
    return jnp.concatenate([kin.pad_pos[pad] + u * s, quat_x_to(u)])


CLEAR_STEP_M = 0.001  # search step along the spawn direction
CLEAR_STEPS = 200  # up to 0.2 m further out


def clear_of_all_pads(kin: Kinematics, meta: ModelMeta, origin_m, u, s_m):
    """The first distance >= ``s_m`` along u from ``origin_m`` at which the body part's sphere is
    ``SPAWN_GAP_M`` clear of every pad: the iiwa's pads are link capsules that meet at the joints,
    so one just clear of the target pad can sit inside its neighbour (a spawn inside a capsule is
    an impulse, not a contact). ``s_m`` if no step within 0.2 m is clear."""
    cand = s_m + CLEAR_STEP_M * jnp.arange(CLEAR_STEPS, dtype=jnp.float32)
    half = jnp.asarray(meta.pad_half_length_m, jnp.float32)
    radius = jnp.asarray(meta.pad_radius_m, jnp.float32)
    gap = jax.vmap(lambda c: pad_distance_m(kin.pad_pos, kin.pad_axis, half, radius, origin_m + u * c,
                                            meta.human_radius_m))(cand)
    ok = jnp.all(gap >= D.SPAWN_GAP_M - 1e-6, axis=-1)
    return jnp.where(jnp.any(ok), cand[jnp.argmax(ok)], s_m)


class Inputs(NamedTuple):
    t_s: jax.Array  # () end of this tick
    kin: Kinematics
    pad_vel_m_s: jax.Array  # (P, 3) pad point velocities
    phase: jax.Array  # () task phase after this tick
    progress: jax.Array  # () fraction of that phase covered
    direction: jax.Array  # (3,) its axis
    mode: jax.Array  # () Mode after this tick
    task_done: jax.Array  # () bool
    contact_ended: jax.Array  # () bool, the first contact is over
    contact_end_t_s: jax.Array  # () when it ended
    phase_time_s: jax.Array  # () time since that phase began


def init() -> HumanState:
    no = jnp.asarray(False)
    return HumanState(spawned=no, removed=no, spawn_t_s=jnp.asarray(jnp.nan, jnp.float32),
                      target_pad=jnp.asarray(-1, jnp.int32), cmd=jnp.asarray(HumanCmd.NONE, jnp.int32),
                      pose=jnp.zeros(7, jnp.float32))


def update(hs: HumanState, inp: Inputs, params: HumanParams, system: System) -> tuple[HumanState, None]:
    cfg, meta = system.cfg, system.meta
    # paper-compat: a fixed time after the phase began, as the authors' tester.py (docs/method.md §3)
    due = (inp.phase_time_s >= params.trigger_delay_s - 1e-6) if system.variant.trigger_by_delay else (
        inp.progress >= params.trigger_progress)
    want = ((params.phase >= 0) & (inp.phase == params.phase) & due
            & ~hs.spawned & (inp.mode == Mode.TASK) & ~inp.task_done)
    rule = target_pad(inp.kin, meta, params.body_part, inp.pad_vel_m_s, inp.direction)
    pad = jnp.where(params.spawn_pad >= 0, params.spawn_pad, rule).astype(jnp.int32)  # a coverage axis (§16.1)
    spawned = hs.spawned | want
    spawn_t = jnp.where(want, inp.t_s, hs.spawn_t_s)
    withdraw = (spawned & ~hs.removed & ~want
                & (((inp.t_s - spawn_t) > params.lifetime_s)
                   | (inp.contact_ended & ((inp.t_s - inp.contact_end_t_s) >= cfg.release_delay_s - 1e-6))))
    return HumanState(
        spawned=spawned, removed=hs.removed | withdraw, spawn_t_s=spawn_t,
        target_pad=jnp.where(want, pad, hs.target_pad),
        cmd=jnp.where(want, HumanCmd.SPAWN, jnp.where(withdraw, HumanCmd.PARK, HumanCmd.NONE)).astype(jnp.int32),
        pose=spawn_pose(inp.kin, meta, inp.pad_vel_m_s, pad, params.approach_rad),
    ), None
