"""Threshold policies: pad state -> per-pad threshold level (0 most .. 2 least sensitive).

Every policy is a pure function ``(PolicyInputs, PolicyParams) -> PolicyOutput`` over one
robot's P pads; ``vmap`` batches rollouts. ``POLICIES`` is the open registry: append a
function with the same signature and it is selectable by name and by integer id
(``evaluate`` dispatches with ``lax.switch``, so the policy can be a batched parameter).
Fail safe: stale or non-finite input gives level 0 in every mode; unless ``paper_compat`` (the authors'
quirks), an undefined or non-finite estimate gives level 0 too.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import defaults as D, iso
from skinjax._pytree import pytree_dataclass
from skinjax.effective_mass import chain_mass_matrix, effective_mass_kg
from skinjax.errors import InputError
from skinjax.kinematics import Kinematics
from skinjax.model import ModelMeta


@pytree_dataclass(static=("paper_compat",))
class PolicyParams:
    """Parameters of the threshold logic (scalars or per-pad arrays; batch with vmap)."""

    human_mass_kg: jax.Array
    stiffness_n_m: jax.Array
    force_limit_n: jax.Array  # scalar or (P,)
    body_part_levels: jax.Array  # (3,) int levels for upper arm, lower arm, hand (BODY_PARTS)
    paper_compat: bool = False


def policy_params(human_mass_kg=D.HUMAN_MASS_KG, stiffness_n_m=D.STIFFNESS_N_M, force_limit_n=D.FORCE_LIMIT_N,
                  body_part_levels=D.BODY_PART_LEVELS, paper_compat=False) -> PolicyParams:
    return PolicyParams(jnp.asarray(human_mass_kg, jnp.float32), jnp.asarray(stiffness_n_m, jnp.float32),
                        jnp.asarray(force_limit_n, jnp.float32), jnp.asarray(body_part_levels, jnp.int32),
                        paper_compat)


@pytree_dataclass
class PolicyInputs:
    """Per-robot quantities the policies read (built by ``make_inputs`` from ``Kinematics``)."""

    pad_vel_m_s: jax.Array  # (P, 3) pad point velocity
    pad_jacp: jax.Array  # (P, 3, 6)
    pad_mass_matrix: jax.Array  # (6, 6) the arm's M shared by all pads, or (P, 6, 6) chain-truncated
    moving_mass_kg: jax.Array  # (P,) mass of the chain from the base up to the pad
    pad_body_part: jax.Array  # (P,) int
    stale: jax.Array  # () bool: estimate older than allowed


@pytree_dataclass
class PolicyOutput:
    levels: jax.Array  # (P,) int32
    force_n: jax.Array  # (P,) transient force estimate; NaN where the policy makes none
    effective_mass_kg: jax.Array  # (P,) robot mass used in the estimate; NaN where none
    speed_m_s: jax.Array  # (P,)


def make_inputs(kin: Kinematics, meta: ModelMeta, paper_compat: bool = False, stale=False) -> PolicyInputs:
    """Pad velocities, Jacobians and inertia; ``paper_compat`` applies quirks (a), (d), (e)."""
    chain_len = jnp.asarray(meta.pad_chain_len)
    body_mass = jnp.asarray(meta.chain_body_mass_kg, jnp.result_type(kin.q))
    cum_mass = jnp.cumsum(body_mass)[chain_len - 1]
    if paper_compat:
        jacp = kin.pad_frame_jacp  # (e) the pad frame's origin
        mmat = chain_mass_matrix(kin.body_jacp, kin.body_jacr, kin.body_inertia, body_mass, chain_len)  # (a)
        moving = cum_mass + meta.base_mass_kg  # (d) KDL's chain includes the fixed base
    else:
        jacp = kin.pad_jacp
        mmat = kin.mass_matrix
        moving = cum_mass
    vel = jnp.sum(jnp.asarray(jacp) * jnp.asarray(kin.qd), axis=-1)  # elementwise: XLA CPU runs this matvec faster
    return PolicyInputs(vel, jacp, mmat, moving, jnp.asarray(meta.pad_body_part), jnp.asarray(stale))


def _nan(x):
    return jnp.full(x.shape[:1], jnp.nan, x.dtype)


def uniform(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """Every pad at the most sensitive level (the common industrial setting)."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    return PolicyOutput(jnp.zeros(speed.shape, jnp.int32), _nan(speed), _nan(speed), speed)


def body_parts(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """A fixed level per body part (default: upper arm 1, lower arm and hand 0)."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    return PolicyOutput(params.body_part_levels[inp.pad_body_part].astype(jnp.int32), _nan(speed), _nan(speed), speed)


def _iso_levels(speed, robot_mass, inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    force = iso.transient_force_n(speed, robot_mass, params.human_mass_kg, params.stiffness_n_m)
    levels = iso.force_to_level(force, params.force_limit_n)
    if params.paper_compat:
        force = jnp.where(speed < D.UNDEFINED_SPEED_M_S, 0.0, force)  # (c) at rest: F = 0, level 2
        levels = iso.force_to_level(force, params.force_limit_n)
    else:
        undefined = (speed < D.UNDEFINED_SPEED_M_S) | ~jnp.isfinite(force) | ~jnp.isfinite(robot_mass) | inp.stale
        levels = jnp.where(undefined, iso.LEVEL_MOST_SENSITIVE, levels)
    return PolicyOutput(levels.astype(jnp.int32), force, robot_mass, speed)


def link_velocity(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """ISO/TS 15066 estimate with m_R = half the moving mass up to the pad."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    return _iso_levels(speed, 0.5 * inp.moving_mass_kg, inp, params)


def effective_mass(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """ISO/TS 15066 estimate with m_R the Khatib effective mass along the pad's velocity."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    safe_dir = jnp.where(speed[:, None] > 0, inp.pad_vel_m_s, 1.0)
    m_u = effective_mass_kg(inp.pad_mass_matrix, inp.pad_jacp, safe_dir)
    if params.paper_compat:
        m_u = jnp.where(m_u > inp.moving_mass_kg, 0.0, m_u)  # (b) implausible mass -> 0 -> F = 0
    return _iso_levels(speed, m_u, inp, params)


PolicyFn = Callable[[PolicyInputs, PolicyParams], PolicyOutput]
POLICIES: dict[str, PolicyFn] = {
    "uniform": uniform,
    "body_parts": body_parts,
    "link_velocity": link_velocity,
    "effective_mass": effective_mass,
}


def policy_id(name: str) -> int:
    key = name.lower().replace("-", "_").replace(" ", "_")
    if key not in POLICIES:
        raise InputError("policy", f"unknown {name!r}; choose one of {', '.join(POLICIES)}")
    return list(POLICIES).index(key)


def evaluate(pid, inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """Run policy number ``pid`` and apply the fail-safe guard. A Python int calls that policy
    alone; a traced int (a batched parameter) dispatches with ``lax.switch``."""
    if isinstance(pid, (int, np.integer)):
        out = list(POLICIES.values())[int(pid)](inp, params)
    else:
        out = jax.lax.switch(jnp.asarray(pid, jnp.int32), list(POLICIES.values()), inp, params)
    # stale or non-finite input is level 0 in every mode: the paper's quirks change estimates, not safety
    bad_input = ~jnp.all(jnp.isfinite(inp.pad_vel_m_s), axis=-1) | inp.stale
    return PolicyOutput(jnp.where(bad_input, iso.LEVEL_MOST_SENSITIVE, out.levels), out.force_n,
                        out.effective_mass_kg, out.speed_m_s)


def thresholds(pid, kin: Kinematics, meta: ModelMeta, params: PolicyParams, stale=False) -> PolicyOutput:
    """One threshold update for one robot: kinematics -> per-pad levels and estimates."""
    return evaluate(pid, make_inputs(kin, meta, params.paper_compat, stale), params)


def pad_inputs(qd, pad_jacp, mass_matrix, meta: ModelMeta, stale=False) -> PolicyInputs:
    """``PolicyInputs`` from the minimum a full-arm policy needs (the real-time path)."""
    cum_mass = np.cumsum(meta.chain_body_mass_kg)[meta.pad_chain_len - 1]
    return PolicyInputs(jnp.sum(pad_jacp * qd, axis=-1), pad_jacp, mass_matrix,
                        jnp.asarray(cum_mass, jnp.float32), jnp.asarray(meta.pad_body_part), jnp.asarray(stale))
