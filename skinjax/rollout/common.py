"""Small helpers shared by the stages."""
from __future__ import annotations

import jax.numpy as jnp


def unit(v, fallback):
    """v / |v|, or ``fallback`` where v is (numerically) zero."""
    n = jnp.linalg.norm(v)
    return jnp.where(n > 1e-9, v / jnp.where(n > 1e-9, n, 1.0), fallback)


def crossed(t_old_s, t_new_s, rate_hz):
    """True when a tick from ``t_old_s`` to ``t_new_s`` crosses a period boundary of ``rate_hz``."""
    return jnp.floor(t_new_s * rate_hz + 1e-4) != jnp.floor(t_old_s * rate_hz + 1e-4)
