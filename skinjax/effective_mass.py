"""Khatib effective mass at pad points, batched over pads (and, by vmap, rollouts).

m_u = 1 / (u^T A u),  A = J_p M^-1 J_p^T  (the linear 3x3 block of Lambda^-1 = J M^-1 J^T).
"""
from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl


def effective_mass_kg(mass_matrix, jacp, direction):
    """Effective mass (kg) along ``direction`` (..., 3), normalised here; NaN for a zero direction.

    Computed as 1 / |L^-1 J_p^T u|^2 with M = L L^T (same value as 1 / (u^T A u), fewer flops).
    mass_matrix: (nv, nv) shared, or (..., nv, nv) one per point; jacp: (..., 3, nv).
    """
    n = jnp.linalg.norm(direction, axis=-1, keepdims=True)
    u = direction / n
    w = jnp.sum(u[..., :, None] * jacp, axis=-2)  # (..., nv) = J_p^T u
    chol = jnp.linalg.cholesky(mass_matrix)
    if mass_matrix.ndim == 2:
        lead = w.shape[:-1]
        y = jsl.solve_triangular(chol, jnp.reshape(w, (-1, w.shape[-1])).T, lower=True)  # (nv, points)
        return jnp.reshape(1.0 / jnp.sum(y * y, axis=0), lead)
    y = jsl.solve_triangular(chol, w[..., None], lower=True)[..., 0]
    return 1.0 / jnp.sum(y * y, axis=-1)


def effective_mass_small_kg(mass_matrix, jacp, direction):
    """``effective_mass_kg`` for one small (nv, nv) M shared by the points, with the Cholesky
    factor and the triangular solve unrolled into elementwise ops (nv is static and small).

    Used where it runs on every tick of a large CPU batch: there the LAPACK calls of
    ``jnp.linalg.cholesky``/``solve_triangular`` left XLA CPU hung in about half the runs of a
    720-rollout batch (a per-tick metric on the MuJoCo C backend); this form has no custom calls.
    """
    n_dof = mass_matrix.shape[-1]
    u = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    w = jnp.sum(u[..., :, None] * jacp, axis=-2)  # (..., nv) = J_p^T u
    L = [[None] * n_dof for _ in range(n_dof)]
    for j in range(n_dof):
        L[j][j] = jnp.sqrt(mass_matrix[j, j] - sum((L[j][k] ** 2 for k in range(j)), jnp.zeros(())))
        for i in range(j + 1, n_dof):
            L[i][j] = (mass_matrix[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros(()))) / L[j][j]
    y = []
    for i in range(n_dof):  # forward substitution L y = w
        y.append((w[..., i] - sum((L[i][k] * y[k] for k in range(i)), jnp.zeros(()))) / L[i][i])
    return 1.0 / sum(yi * yi for yi in y)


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
