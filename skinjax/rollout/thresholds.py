"""Stage: the threshold policy at its own rate (docs/method.md §5); held between updates."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from skinjax import policies
from skinjax.rollout.types import RolloutParams, SimConfig, ThresholdState


class Inputs(NamedTuple):
    pads: policies.PolicyInputs
    due: jax.Array  # () bool, a policy period starts in this tick


def policy_params(params: RolloutParams, cfg: SimConfig) -> policies.PolicyParams:
    return dataclasses.replace(params.policy, paper_compat=cfg.paper_compat)


def init(n_pads: int) -> ThresholdState:
    nan = jnp.full(n_pads, jnp.nan, jnp.float32)
    return ThresholdState(levels=jnp.zeros(n_pads, jnp.int32), force_n=nan, mass_kg=nan)


def update(ts: ThresholdState, inp: Inputs, params: RolloutParams, cfg: SimConfig) -> tuple[ThresholdState, None]:
    out = policies.evaluate(params.policy_id, inp.pads, policy_params(params, cfg))
    pick = lambda new, old: jnp.where(inp.due, new, old)
    return ThresholdState(levels=pick(out.levels, ts.levels), force_n=pick(out.force_n, ts.force_n),
                          mass_kg=pick(out.effective_mass_kg, ts.mass_kg)), None
