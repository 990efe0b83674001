"""Threshold policies: pad state -> per-pad threshold level (0 most .. 2 least sensitive).

A policy is one registry entry, ``Policy(name, fn, live, doc)``: ``fn`` is a pure JAX function
``(PolicyInputs, PolicyParams) -> PolicyOutput`` over one robot's P pads (``vmap`` batches
rollouts); ``live`` is its optional float64 numpy twin for the real-time path (``realtime``), or
None, and the real-time path calls the jitted ``thresholds`` instead. ``register`` adds one; it is
then selectable by name and integer id (registry order) in sweeps, ``skinjax simulate`` and
``skinjax serve`` (``evaluate`` dispatches with ``lax.switch``, so the policy can be a batched
parameter). ``POLICIES`` is the registry, read-only: its names in order. Fail safe: stale or
non-finite input gives level 0 in every mode; in the default mode (not paper-compat mode's quirks, the
``Estimation`` a ``PolicyParams`` carries) an undefined or non-finite estimate gives level 0 too.
docs/method.md §5, §13.
"""
from __future__ import annotations

import dataclasses
import types
from collections.abc import Callable
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from skinjax import defaults as D, iso
from skinjax._pytree import pytree_dataclass
from skinjax.effective_mass import chain_mass_matrix, effective_mass_kg
from skinjax.errors import InputError
from skinjax.kinematics import Kinematics
from skinjax.model import ModelMeta


@pytree_dataclass
class PolicyInputs:
    """Per-robot quantities the policies read (built by ``make_inputs`` from ``Kinematics``)."""

    pad_vel_m_s: jax.Array  # (P, 3) pad point velocity
    pad_jacp: jax.Array  # (P, 3, n), n arm joints
    pad_mass_matrix: jax.Array  # (n, n) the arm's M shared by all pads, or (P, n, n) chain-truncated
    moving_mass_kg: jax.Array  # (P,) mass of the chain from the base up to the pad
    pad_body_part: jax.Array  # (P,) int
    stale: jax.Array  # () bool: estimate older than allowed


@pytree_dataclass
class PolicyOutput:
    levels: jax.Array  # (P,) int32
    force_n: jax.Array  # (P,) transient force estimate; NaN where the policy makes none
    effective_mass_kg: jax.Array  # (P,) robot mass used in the estimate; NaN where none
    speed_m_s: jax.Array  # (P,)


# ----------------------------------------------------------------------------- estimation rules
def _chain_masses(kin: Kinematics, meta: ModelMeta):
    """(chain body masses, each pad's chain length, the mass of the chain up to each pad)."""
    chain_len = jnp.asarray(meta.pad_chain_len)
    body_mass = jnp.asarray(meta.chain_body_mass_kg, jnp.result_type(kin.q))
    return body_mass, chain_len, jnp.cumsum(body_mass)[chain_len - 1]


def full_arm_inputs(kin: Kinematics, meta: ModelMeta):
    """The default mode's (pad Jacobians, M, moving mass): the pad contact points' Jacobians, the
    whole arm's M (shared by all pads) and the chain's mass from the first moving link."""
    _, _, cum_mass = _chain_masses(kin, meta)
    return kin.pad_jacp, kin.mass_matrix, cum_mass


def chain_inputs(kin: Kinematics, meta: ModelMeta):
    """Paper-compat mode's (pad Jacobians, M, moving mass), quirks (a), (d), (e) of docs/method.md §5.6."""
    body_mass, chain_len, cum_mass = _chain_masses(kin, meta)
    jacp = kin.pad_frame_jacp  # (e) the pad frame's origin
    mmat = chain_mass_matrix(kin.body_jacp, kin.body_jacr, kin.body_inertia, body_mass, chain_len)  # (a)
    return jacp, mmat, cum_mass + meta.base_mass_kg  # (d) KDL's chain includes the fixed base


def khatib_mass(m_u, inp: PolicyInputs):
    """The default mode's robot mass for the ISO estimate: the Khatib mass as computed."""
    return m_u


def plausible_khatib_mass(m_u, inp: PolicyInputs):
    """Paper-compat mode's quirk (b): a Khatib mass above the moving mass is implausible -> 0 -> F = 0."""
    return jnp.where(m_u > inp.moving_mass_kg, 0.0, m_u)


def fail_safe_levels(speed, force, robot_mass, inp: PolicyInputs, params: PolicyParams):
    """The default mode's ISO-level rule: (force, levels) with an undefined estimate (a pad at rest,
    a non-finite F or m_R, stale input) at level 0 (docs/method.md §5.5)."""
    levels = iso.force_to_level(force, params.force_limit_n)
    undefined = (speed < D.UNDEFINED_SPEED_M_S) | ~jnp.isfinite(force) | ~jnp.isfinite(robot_mass) | inp.stale
    return force, jnp.where(undefined, iso.LEVEL_MOST_SENSITIVE, levels)


def at_rest_zero_levels(speed, force, robot_mass, inp: PolicyInputs, params: PolicyParams):
    """Paper-compat mode's ISO-level rule, quirk (c): at rest F = 0, so level 2."""
    force = jnp.where(speed < D.UNDEFINED_SPEED_M_S, 0.0, force)
    return force, iso.force_to_level(force, params.force_limit_n)


@dataclasses.dataclass(frozen=True)
class Estimation:
    """How the policies estimate, chosen once by the mode (``estimation_for``; docs/method.md §5.6):
    the default mode's (``DEFAULT_ESTIMATION``) or paper-compat mode's quirks (a)-(e)
    (``PAPER_COMPAT_ESTIMATION``). Hashable (a name, a flag, module-level functions): static under jit.

    name: "default" or "paper_compat".
    chains: the inputs read the pads' chains (``Kinematics``' pad frames and every chain body's
      Jacobian and inertia); a backend fills those fields only where this is True.
    inputs: (kin, meta) -> (pad Jacobians (P, 3, n), M (n, n) or (P, n, n), moving mass (P,)).
    robot_mass: (Khatib mass (P,), PolicyInputs) -> the mass EFFECTIVE_MASS's estimate uses.
    levels: (speed, force, robot mass, PolicyInputs, PolicyParams) -> (force, levels), the ISO-level rule.
    twins: the policies' float64 numpy twins (``Policy.live``) compute this estimation, so the live
      path may call them; False: it calls the jitted function (docs/method.md §13).
    """

    name: str
    chains: bool
    inputs: Callable
    robot_mass: Callable
    levels: Callable
    twins: bool = False


DEFAULT_ESTIMATION = Estimation("default", False, full_arm_inputs, khatib_mass, fail_safe_levels, twins=True)
PAPER_COMPAT_ESTIMATION = Estimation("paper_compat", True, chain_inputs, plausible_khatib_mass, at_rest_zero_levels)


def estimation_for(policy_quirks: bool) -> Estimation:
    """The ``Estimation`` of a mode: paper-compat mode's quirks if ``policy_quirks``
    (``config.Variant.policy_quirks``) is true, the default mode's if not. The one place the mode
    picks the policies' rules (``system.System.estimation``)."""
    return PAPER_COMPAT_ESTIMATION if policy_quirks else DEFAULT_ESTIMATION


def _checked(estimation) -> Estimation:
    if not isinstance(estimation, Estimation):
        raise TypeError(f"expected a policies.Estimation (DEFAULT_ESTIMATION, PAPER_COMPAT_ESTIMATION or a "
                        f"System's .estimation), got {estimation!r}"[:200])
    return estimation


@pytree_dataclass(static=("estimation",))
class PolicyParams:
    """Parameters of the threshold logic (scalars or per-pad arrays; batch with vmap). ``estimation``
    (static): the mode's rules (``Estimation``), set from the System (``rollout.thresholds.policy_for``)."""

    human_mass_kg: jax.Array
    stiffness_n_m: jax.Array
    force_limit_n: jax.Array  # scalar or (P,)
    body_part_levels: jax.Array  # (3,) int levels for upper arm, lower arm, hand (BODY_PARTS)
    estimation: Estimation = DEFAULT_ESTIMATION


def policy_params(human_mass_kg=D.HUMAN_MASS_KG, stiffness_n_m=D.STIFFNESS_N_M, force_limit_n=D.FORCE_LIMIT_N,
                  body_part_levels=D.BODY_PART_LEVELS, estimation: Estimation = DEFAULT_ESTIMATION) -> PolicyParams:
    """``PolicyParams`` as float32 / int32 arrays. ``estimation``: the mode's ``Estimation`` (a System's
    ``.estimation``; ``PAPER_COMPAT_ESTIMATION``: paper-compat mode's quirks)."""
    est = _checked(estimation)
    return PolicyParams(jnp.asarray(human_mass_kg, jnp.float32), jnp.asarray(stiffness_n_m, jnp.float32),
                        jnp.asarray(force_limit_n, jnp.float32), jnp.asarray(body_part_levels, jnp.int32), est)


def make_inputs(kin: Kinematics, meta: ModelMeta, estimation: Estimation = DEFAULT_ESTIMATION,
                stale=False) -> PolicyInputs:
    """Pad velocities, Jacobians and inertia by the ``Estimation``'s ``inputs`` (``PAPER_COMPAT_ESTIMATION``:
    quirks (a), (d), (e))."""
    est = _checked(estimation)
    jacp, mmat, moving = est.inputs(kin, meta)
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
    force, levels = params.estimation.levels(speed, force, robot_mass, inp, params)
    return PolicyOutput(levels.astype(jnp.int32), force, robot_mass, speed)


def link_velocity(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """ISO/TS 15066 estimate with m_R = half the moving mass up to the pad."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    return _iso_levels(speed, 0.5 * inp.moving_mass_kg, inp, params)


def effective_mass(inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """ISO/TS 15066 estimate with m_R the Khatib effective mass along the pad's velocity (by the
    ``Estimation``'s ``robot_mass`` rule)."""
    speed = jnp.linalg.norm(inp.pad_vel_m_s, axis=-1)
    safe_dir = jnp.where(speed[:, None] > 0, inp.pad_vel_m_s, 1.0)
    m_u = params.estimation.robot_mass(effective_mass_kg(inp.pad_mass_matrix, inp.pad_jacp, safe_dir), inp)
    return _iso_levels(speed, m_u, inp, params)


PolicyFn = Callable[[PolicyInputs, PolicyParams], PolicyOutput]


class LiveInputs(Protocol):
    """What a live twin reads for one message (``realtime.PadKinematics``; numpy float64)."""

    pad_vel_m_s: np.ndarray  # (P, 3)
    speed_m_s: np.ndarray  # (P,)
    moving_mass_kg: np.ndarray  # (P,) as ``PolicyInputs.moving_mass_kg``
    pad_body_part: np.ndarray  # (P,) int

    def effective_mass_kg(self) -> np.ndarray:
        """(P,) Khatib mass along each pad's velocity (along (1, 1, 1) at rest), computed on demand:
        the M solve is the costly part of a message, and only some policies need it."""


@dataclasses.dataclass(frozen=True)
class LiveParams:
    """``PolicyParams`` of the default mode as Python floats and numpy (the live twins' params)."""

    human_mass_kg: float
    stiffness_n_m: float
    force_limit_n: float | np.ndarray  # or (P,): each pad its part's F_lim
    body_part_levels: np.ndarray  # (3,) int32


LiveFn = Callable[[LiveInputs, LiveParams], PolicyOutput]


@dataclasses.dataclass(frozen=True)
class Policy:
    """One threshold policy: what the batch path and the live path both run.

    name: registry key (lower case, ``_`` between words). fn: the JAX function. live: a float64
    numpy twin giving the same levels as ``fn`` in the default mode (held equal by
    tests/test_policy_registry.py), or None: the live path then calls the jitted ``thresholds`` (slower,
    same answer). doc: one line for people. The fail-safe guard of ``evaluate`` (stale or
    non-finite input -> level 0) is applied after either; a policy need not repeat it."""

    name: str
    fn: PolicyFn
    live: LiveFn | None = None
    doc: str = ""


def levels_from_force(force_n, speed_m_s, force_limit_n) -> np.ndarray:
    """``iso.force_to_level`` with the default mode's at-rest rule of ``_iso_levels``, in numpy:
    F >= F_lim -> 0, >= F_lim/2 -> 1, else 2; a non-finite F (every comparison false) or a pad
    slower than ``UNDEFINED_SPEED_M_S`` -> 0 (docs/method.md §5.5). Few ufunc calls: this is per message."""
    levels = np.add(force_n < force_limit_n, force_n < 0.5 * force_limit_n, dtype=np.int32)
    return levels * (speed_m_s >= D.UNDEFINED_SPEED_M_S)


def _nan_np(inp: LiveInputs) -> np.ndarray:
    return np.full(inp.speed_m_s.shape, np.nan)


def _uniform_live(inp: LiveInputs, lp: LiveParams) -> PolicyOutput:
    return PolicyOutput(np.zeros(inp.speed_m_s.shape, np.int32), _nan_np(inp), _nan_np(inp), inp.speed_m_s)


def _body_parts_live(inp: LiveInputs, lp: LiveParams) -> PolicyOutput:
    return PolicyOutput(lp.body_part_levels[inp.pad_body_part], _nan_np(inp), _nan_np(inp), inp.speed_m_s)


def iso_live(mass_kg: np.ndarray, inp: LiveInputs, lp: LiveParams) -> PolicyOutput:
    """``_iso_levels`` of the default mode in numpy: the ISO force for robot mass ``mass_kg`` (P,)
    and its levels (``levels_from_force``); a non-finite mass gives a non-finite F, so level 0."""
    speed, hm = inp.speed_m_s, lp.human_mass_kg
    force = speed * np.sqrt(lp.stiffness_n_m * (mass_kg * hm / (mass_kg + hm)))  # iso.transient_force_n
    return PolicyOutput(levels_from_force(force, speed, lp.force_limit_n), force, mass_kg, speed)


def _link_velocity_live(inp: LiveInputs, lp: LiveParams) -> PolicyOutput:
    return iso_live(0.5 * inp.moving_mass_kg, inp, lp)


def _effective_mass_live(inp: LiveInputs, lp: LiveParams) -> PolicyOutput:
    return iso_live(inp.effective_mass_kg(), inp, lp)


_REGISTRY: dict[str, Policy] = {}
POLICIES = types.MappingProxyType(_REGISTRY)  # name -> Policy in registry order; ``register`` adds


def _key(name) -> str:
    return str(name).strip().lower().replace("-", "_").replace(" ", "_")


def register(policy: Policy) -> Policy:
    """Add a policy at the end of the registry (its id is the next integer). Refuses a name that
    is taken or malformed, or an entry that is not a ``Policy`` with callables."""
    if not isinstance(policy, Policy):
        raise InputError("policy", f"register takes a policies.Policy, got {type(policy).__name__}")
    if not (isinstance(policy.name, str) and policy.name == _key(policy.name) and policy.name.isidentifier()):
        raise InputError("policy", f"name {policy.name!r} must be lower case with _ between words")
    if policy.name in _REGISTRY:
        raise InputError("policy", f"{policy.name!r} is already registered")
    if not callable(policy.fn) or not (policy.live is None or callable(policy.live)):
        raise InputError("policy", f"{policy.name!r}: fn (and live, if given) must be functions")
    _REGISTRY[policy.name] = policy
    return policy


def unregister(name: str) -> None:
    """Remove a registered policy (for tests). The built-ins stay: their ids are part of every
    sweep's results. The ids of policies registered after it shift down by one."""
    key = _key(name)
    if key in BUILTIN:
        raise InputError("policy", f"{key!r} is built in and stays registered")
    if key not in _REGISTRY:
        raise InputError("policy", f"{name!r} is not registered")
    del _REGISTRY[key]


def get(name) -> Policy:
    """The registry entry of a policy name (case, ``-`` and spaces as ``policy_id``)."""
    key = _key(name)
    if key not in _REGISTRY:
        raise InputError("policy", f"unknown {name!r}; choose one of {', '.join(_REGISTRY)}")
    return _REGISTRY[key]


for _p in (
    Policy("uniform", uniform, _uniform_live, "every pad at the most sensitive level (§5.1)"),
    Policy("body_parts", body_parts, _body_parts_live, "a fixed level per body part (§5.2)"),
    Policy("link_velocity", link_velocity, _link_velocity_live, "ISO estimate, half the moving mass (§5.3)"),
    Policy("effective_mass", effective_mass, _effective_mass_live, "ISO estimate, Khatib's mass (§5.4)"),
):
    register(_p)
BUILTIN = tuple(_REGISTRY)  # ids 0..3, fixed


def policy_id(name: str) -> int:
    return list(_REGISTRY).index(get(name).name)


def evaluate(pid, inp: PolicyInputs, params: PolicyParams) -> PolicyOutput:
    """Run policy number ``pid`` (or the ``Policy`` entry ``pid``) and apply the fail-safe guard. A
    Python int or an entry calls that policy alone; a traced int (a batched parameter) dispatches
    with ``lax.switch`` over the registry as it is when traced."""
    fns = [p.fn for p in _REGISTRY.values()]
    unknown = False
    if isinstance(pid, Policy):
        out = pid.fn(inp, params)
    elif isinstance(pid, (int, np.integer)):
        if not 0 <= int(pid) < len(fns):
            raise InputError("policy", f"id {int(pid)} is not registered (0..{len(fns) - 1})")
        out = fns[int(pid)](inp, params)
    else:
        pid = jnp.asarray(pid, jnp.int32)
        out = jax.lax.switch(pid, fns, inp, params)
        # lax.switch clamps an id out of range to a registered policy: an id from a process whose
        # registry is larger (a policy module not imported here) gets level 0 and no estimate instead
        unknown = (pid < 0) | (pid >= len(fns))
        none = lambda x: jnp.where(unknown, jnp.nan, x)
        out = PolicyOutput(out.levels, none(out.force_n), none(out.effective_mass_kg), out.speed_m_s)
    # stale or non-finite input is level 0 in every mode: the paper's quirks change estimates, not safety
    bad_input = ~jnp.all(jnp.isfinite(inp.pad_vel_m_s), axis=-1) | inp.stale | unknown
    return PolicyOutput(jnp.where(bad_input, iso.LEVEL_MOST_SENSITIVE, out.levels), out.force_n,
                        out.effective_mass_kg, out.speed_m_s)


def thresholds(pid, kin: Kinematics, meta: ModelMeta, params: PolicyParams, stale=False) -> PolicyOutput:
    """One threshold update for one robot: kinematics -> per-pad levels and estimates. ``pid``: a
    policy id (int, or traced), or a ``Policy`` entry (the live path's jitted fallback)."""
    return evaluate(pid, make_inputs(kin, meta, params.estimation, stale), params)


def pad_inputs(qd, pad_jacp, mass_matrix, meta: ModelMeta, stale=False) -> PolicyInputs:
    """``PolicyInputs`` of the default mode from the minimum a full-arm policy needs (pad-point
    Jacobians and the arm's M; ``bench/thresholds.py`` times the jitted policy on it)."""
    cum_mass = np.cumsum(meta.chain_body_mass_kg)[meta.pad_chain_len - 1]
    return PolicyInputs(jnp.sum(pad_jacp * qd, axis=-1), pad_jacp, mass_matrix,
                        jnp.asarray(cum_mass, jnp.float32), jnp.asarray(meta.pad_body_part), jnp.asarray(stale))
