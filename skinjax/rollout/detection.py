"""Stage: the AIRSKIN pads (docs/method.md §4): force -> pressure (saturating, pneumatic lag),
a seeded noisy 30 Hz readout, and firing against each pad's threshold.

Pressures are fractions of each pad's range (0 .. 1); the range is given as the contact force
that saturates a pad (``pressure_range_n``). Thresholds are fractions of the range, one per level.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from skinjax.rollout.types import DetectionState, SimConfig, SkinParams


def compression_fraction(pad_force_n, pressure_range_n):
    """Pad compression as a fraction of its range, saturating at 1. pad_force_n: (P,) N."""
    return jnp.clip(pad_force_n / pressure_range_n, 0.0, 1.0)


def pneumatic_lag(pressure, compression, dt_s, tau_s):
    """First-order lag of the pad's air pressure behind its compression (both fractions)."""
    alpha = 1.0 - jnp.exp(-dt_s / tau_s)
    return pressure + alpha * (compression - pressure)


def readout(pressure, key, noise_std):
    """One readout sample: pressure plus seeded Gaussian noise, clipped to the range."""
    return jnp.clip(pressure + noise_std * jax.random.normal(key, pressure.shape), 0.0, 1.0)


def pad_thresholds(levels, level_fractions):
    """Threshold (fraction of range) of each pad from its level. levels: (P,) int; fractions: (3,)."""
    return level_fractions[jnp.clip(levels, 0, level_fractions.shape[0] - 1)]


def firing(sample, levels, level_fractions):
    """(P,) bool: pads whose latest sample is above their current threshold."""
    return sample > pad_thresholds(levels, level_fractions)


class Inputs(NamedTuple):
    pad_force_n: jax.Array  # (P,) peak pad force over the tick
    levels: jax.Array  # (P,) current threshold levels
    tick: jax.Array  # () index of this tick (seeds the noise)
    t_s: jax.Array  # () end of this tick
    sample_due: jax.Array  # () bool, a readout period starts in this tick


class Events(NamedTuple):
    fire: jax.Array  # () bool, some pad is over its threshold
    rising: jax.Array  # () bool, a detection starts now


def init(n_pads: int) -> DetectionState:
    z = jnp.zeros(n_pads, jnp.float32)
    return DetectionState(pressure=z, sample=z, firing=jnp.asarray(False), n_detections=jnp.asarray(0, jnp.int32),
                          detected=jnp.asarray(False), first_t_s=jnp.asarray(jnp.nan, jnp.float32))


def update(ds: DetectionState, inp: Inputs, params: SkinParams, cfg: SimConfig) -> tuple[DetectionState, Events]:
    comp = compression_fraction(inp.pad_force_n, params.pressure_range_n)
    pressure = pneumatic_lag(ds.pressure, comp, jnp.float32(cfg.dt_s), params.pressure_tau_s)
    key = jax.random.fold_in(jax.random.PRNGKey(params.seed), inp.tick)
    sample = jnp.where(inp.sample_due, readout(pressure, key, params.noise_std), ds.sample)
    fire = jnp.any(firing(sample, inp.levels, params.level_fractions))
    rising = fire & ~ds.firing
    return DetectionState(
        pressure=pressure, sample=sample, firing=fire, n_detections=ds.n_detections + rising.astype(jnp.int32),
        detected=ds.detected | rising, first_t_s=jnp.where(rising & ~ds.detected, inp.t_s, ds.first_t_s),
    ), Events(fire=fire, rising=rising)
