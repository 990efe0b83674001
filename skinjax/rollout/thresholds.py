"""Stage: the threshold policy at its own rate (docs/method.md §5); held between updates."""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from skinjax import policies
from skinjax.rollout.types import Reaction, RolloutParams, ThresholdState

if TYPE_CHECKING:
    from skinjax.system import System


class Inputs(NamedTuple):
    pads: policies.PolicyInputs
    due: jax.Array  # () bool, a policy period starts in this tick


def policy_for(params: RolloutParams, system: System) -> policies.PolicyParams:
    """The row's policy parameters with the System's estimation rules (``System.estimation``: the
    default mode's, or paper-compat mode's quirks)."""
    return dataclasses.replace(params.policy, estimation=system.estimation)


def init(n_pads: int) -> ThresholdState:
    nan = jnp.full(n_pads, jnp.nan, jnp.float32)
    return ThresholdState(levels=jnp.zeros(n_pads, jnp.int32), force_n=nan, mass_kg=nan)


def update(ts: ThresholdState, inp: Inputs, params: RolloutParams,
           system: System) -> tuple[ThresholdState, policies.PolicyOutput]:
    """The held levels and estimates, and this tick's fresh estimates (what DECIDE judges by).
    DECIDE replaces the thresholds by its decision (docs/method.md §15.4): every pad at level 0."""
    out = policies.evaluate(params.policy_id, inp.pads, policy_for(params, system))
    pick = lambda new, old: jnp.where(inp.due, new, old)
    levels = jnp.where(params.reaction.kind == Reaction.DECIDE, 0, pick(out.levels, ts.levels)).astype(jnp.int32)
    return ThresholdState(levels=levels, force_n=pick(out.force_n, ts.force_n),
                          mass_kg=pick(out.effective_mass_kg, ts.mass_kg)), out
