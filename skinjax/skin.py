"""AIRSKIN pad model: compression -> pressure (saturating, pneumatic lag), 30 Hz readout, detection.

Pressures are fractions of each pad's range (0 .. 1). A pad's compression is its contact
force over its stiffness, so the range is given as the force that saturates the pad
(``pressure_range_n``). Thresholds are fractions of the range, one per level.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

DEFAULT_LEVEL_FRACTIONS = (0.05, 0.75, 0.95)  # level 0 sits 5 sigma above the default noise
DEFAULT_NOISE_STD = 0.01
DEFAULT_PRESSURE_RANGE_N = 80.0
DEFAULT_PRESSURE_TAU_S = 0.01
SKIN_RATE_HZ = 30.0


def compression_fraction(pad_force_n, pressure_range_n):
    """Pad compression as a fraction of its range, saturating at 1. pad_force_n: (P,) N."""
    return jnp.clip(pad_force_n / pressure_range_n, 0.0, 1.0)


def pneumatic_lag(pressure, compression, dt_s, tau_s):
    """First-order lag of the pad's air pressure behind its compression (both fractions)."""
    alpha = 1.0 - jnp.exp(-dt_s / tau_s)
    return pressure + alpha * (compression - pressure)


def readout(pressure, key, noise_std):
    """One 30 Hz sample: pressure plus seeded Gaussian noise, clipped to the range."""
    return jnp.clip(pressure + noise_std * jax.random.normal(key, pressure.shape), 0.0, 1.0)


def pad_thresholds(levels, level_fractions):
    """Threshold (fraction of range) of each pad from its level. levels: (P,) int; fractions: (3,)."""
    return level_fractions[jnp.clip(levels, 0, level_fractions.shape[0] - 1)]


def firing(sample, levels, level_fractions):
    """(P,) bool: pads whose latest sample is above their current threshold."""
    return sample > pad_thresholds(levels, level_fractions)
