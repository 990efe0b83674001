"""Khatib effective mass at pad points, batched over pads (and, by vmap, rollouts).

m_u = 1 / (u^T A u),  A = J_p M^-1 J_p^T  (the linear 3x3 block of Lambda^-1 = J M^-1 J^T).
"""
from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl


def inverse_inertia_linear(mass_matrix, jacp):
    """A = J_p M^-1 J_p^T.

    mass_matrix: (..., nv, nv) joint-space inertia (SPD), broadcast against jacp's leading dims.
    jacp: (..., 3, nv) linear Jacobian of the point. Returns (..., 3, 3) in 1/kg.
    """
    chol = jnp.linalg.cholesky(mass_matrix)
    x = jsl.cho_solve((chol, True), jnp.swapaxes(jacp, -1, -2))  # (..., nv, 3)
    return jacp @ x


def effective_mass_kg(mass_matrix, jacp, direction):
    """Effective mass (kg) along ``direction`` (..., 3), normalised here; NaN for a zero direction."""
    n = jnp.linalg.norm(direction, axis=-1, keepdims=True)
    u = direction / n
    a = inverse_inertia_linear(mass_matrix, jacp)
    return 1.0 / jnp.einsum("...i,...ij,...j->...", u, a, u)


def chain_mass_matrix(body_jacp, body_jacr, body_inertia, body_mass, chain_len):
    """Joint-space inertia of the chain truncated after ``chain_len`` moving bodies (paper quirk a).

    body_jacp/body_jacr: (B, 3, nv) COM-linear and angular Jacobians of the chain bodies;
    body_inertia: (B, 3, 3) world-frame inertia about the COM (kg m^2); body_mass: (B,) kg;
    chain_len: (P,) int. Returns (P, nv, nv). Joints beyond the chain get a unit diagonal so the
    matrix stays invertible; the truncated pad Jacobian has zero columns there, so A is unchanged.
    """
    per_body = (body_mass[:, None, None] * jnp.swapaxes(body_jacp, -1, -2) @ body_jacp
                + jnp.swapaxes(body_jacr, -1, -2) @ body_inertia @ body_jacr)  # (B, nv, nv)
    nb = body_mass.shape[0]
    include = jnp.arange(nb)[None, :] < chain_len[:, None]  # (P, B)
    m = jnp.einsum("pb,bij->pij", include.astype(per_body.dtype), per_body)
    nv = m.shape[-1]
    # joint j moves body j (one joint per link for the first 6 bodies)
    joint_in_chain = jnp.arange(nv)[None, :] < jnp.minimum(chain_len, nv)[:, None]
    eye = jnp.eye(nv, dtype=m.dtype)
    return m + eye * (~joint_in_chain)[:, None, :]
