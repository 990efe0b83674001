"""What the controller, skin and policies need from physics, from either backend.

``Kinematics`` holds robot quantities only (the 6 arm joints); the human's dofs are
dynamically decoupled from the arm, so the arm's inertia is the 6x6 block of M.
Two providers fill it: ``from_mujoco`` (MuJoCo C, float64, numpy) and ``from_mjx``
(MJX, jit-able). Tests hold them equal.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from skinjax._mjx import mjx as _mjx
from skinjax._pytree import pytree_dataclass
from skinjax.model import ModelMeta


@pytree_dataclass
class Kinematics:
    """Arm state and kinematics at one instant. Shapes for one robot; vmap adds a batch axis."""

    q: jax.Array  # (6,) rad
    qd: jax.Array  # (6,) rad/s
    tcp_pos: jax.Array  # (3,) m, world (= ur_description base_link)
    tcp_jac: jax.Array  # (6, 6): rows 0-2 linear, 3-5 angular
    pad_pos: jax.Array  # (P, 3) pad contact points, m
    pad_jacp: jax.Array  # (P, 3, 6)
    pad_normal: jax.Array  # (P, 3) outward unit normals
    pad_axis: jax.Array  # (P, 3) long axis of the pad's capsule
    pad_frame_pos: jax.Array  # (P, 3) URDF pad-frame origins (paper quirk e)
    pad_frame_jacp: jax.Array  # (P, 3, 6)
    mass_matrix: jax.Array  # (6, 6) kg m^2
    body_jacp: jax.Array  # (B, 3, 6) COM Jacobians of the chain bodies
    body_jacr: jax.Array  # (B, 3, 6)
    body_inertia: jax.Array  # (B, 3, 3) world-frame inertia about the COM


def empty_batch(meta: ModelMeta, batch: int) -> Kinematics:
    """Zeroed numpy ``Kinematics`` with a leading batch axis, for ``fill_from_mujoco``."""
    P, B, nb = meta.n_pads, batch, len(meta.chain_body_ids)
    z = lambda *shape: np.zeros((B,) + shape)
    return Kinematics(q=z(6), qd=z(6), tcp_pos=z(3), tcp_jac=z(6, 6), pad_pos=z(P, 3), pad_jacp=z(P, 3, 6),
                      pad_normal=z(P, 3), pad_axis=z(P, 3), pad_frame_pos=z(P, 3), pad_frame_jacp=z(P, 3, 6),
                      mass_matrix=z(6, 6), body_jacp=z(nb, 3, 6), body_jacr=z(nb, 3, 6), body_inertia=z(nb, 3, 3))


def pad_jacobians_and_mass(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, jac_out: np.ndarray,
                           mass_out: np.ndarray, scratch: dict) -> None:
    """Pad-point Jacobians (P, 3, 6) and the arm's M (6, 6) into the given arrays (any float dtype),
    from data whose kinematics, comPos and CRB are current: what a full-arm policy needs, no more."""
    jp = scratch.setdefault("jp", np.zeros((3, m.nv)))
    full = scratch.setdefault("full", np.zeros((m.nv, m.nv)))
    dof = meta.joint_dof_adr
    for k, sid in enumerate(meta.pad_site_ids):
        mujoco.mj_jacSite(m, d, jp, None, sid)
        jac_out[k] = jp[:, dof]
    mujoco.mj_fullM(m, d, full)
    mass_out[:] = full[np.ix_(dof, dof)]


def fill_from_mujoco(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, out: Kinematics, i: int,
                     chains: bool = True, compute: bool = True, scratch: dict | None = None) -> None:
    """Write row ``i`` of a batched numpy ``Kinematics`` from MuJoCo C (float64).

    ``compute`` runs kinematics, comPos and CRB first. ``chains`` also fills the URDF pad frames
    and the per-body Jacobians and inertias that only the paper-compatible policies read; without
    it those rows are left as they are, which saves 18 of 30 Jacobians on the hot path.
    """
    if compute:
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
    if scratch is None:
        scratch = {}
    pad_jacobians_and_mass(m, d, meta, out.pad_jacp[i], out.mass_matrix[i], scratch)
    jp = scratch["jp"]
    jr = scratch.setdefault("jr", np.zeros((3, m.nv)))
    dof = meta.joint_dof_adr
    mujoco.mj_jacSite(m, d, jp, jr, meta.tcp_site_id)
    out.tcp_jac[i, :3] = jp[:, dof]
    out.tcp_jac[i, 3:] = jr[:, dof]
    out.q[i] = d.qpos[meta.joint_qpos_adr]
    out.qd[i] = d.qvel[dof]
    out.tcp_pos[i] = d.site_xpos[meta.tcp_site_id]
    out.pad_pos[i] = d.site_xpos[meta.pad_site_ids]
    xmat = d.xmat[meta.pad_body_ids].reshape(-1, 3, 3)
    out.pad_normal[i] = np.einsum("pij,pj->pi", xmat, meta.pad_normal_local)
    out.pad_axis[i] = np.einsum("pij,pj->pi", xmat, meta.pad_axis_local)
    if not chains:
        return
    out.pad_frame_pos[i] = d.site_xpos[meta.pad_frame_site_ids]
    for k, sid in enumerate(meta.pad_frame_site_ids):
        mujoco.mj_jacSite(m, d, jp, None, sid)
        out.pad_frame_jacp[i, k] = jp[:, dof]
    for k, b in enumerate(meta.chain_body_ids):
        mujoco.mj_jacBodyCom(m, d, jp, jr, b)
        out.body_jacp[i, k] = jp[:, dof]
        out.body_jacr[i, k] = jr[:, dof]
        r = d.ximat[b].reshape(3, 3)
        out.body_inertia[i, k] = r @ (m.body_inertia[b][:, None] * r.T)


def from_mujoco(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, compute: bool = True) -> Kinematics:
    """All of ``Kinematics`` for one robot from MuJoCo C (numpy, float64)."""
    out = empty_batch(meta, 1)
    fill_from_mujoco(m, d, meta, out, 0, chains=True, compute=compute)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def refresh_mjx(m, d):
    """Position-dependent quantities for the current qpos (after a step they lag by one substep)."""
    mjx = _mjx()
    return mjx.crb(m, mjx.com_pos(m, mjx.kinematics(m, d)))


def from_mjx(m, d, meta: ModelMeta) -> Kinematics:
    """Fill ``Kinematics`` from MJX data whose kinematics, com_pos and crb are current."""
    mjx = _mjx()
    dof = jnp.asarray(meta.joint_dof_adr)

    def jac_at(point, body):
        jp, jr = mjx.jac(m, d, point, body)  # (nv, 3) each
        return jp[dof].T, jr[dof].T

    site_body = jnp.asarray(m.site_bodyid)
    tp, tr = jac_at(d.site_xpos[meta.tcp_site_id], site_body[meta.tcp_site_id])
    pad_sites = jnp.asarray(meta.pad_site_ids)
    frame_sites = jnp.asarray(meta.pad_frame_site_ids)
    pads = jax.vmap(lambda s: jac_at(d.site_xpos[s], site_body[s])[0])(pad_sites)
    frames = jax.vmap(lambda s: jac_at(d.site_xpos[s], site_body[s])[0])(frame_sites)
    bodies = jnp.asarray(meta.chain_body_ids)
    bjp, bjr = jax.vmap(lambda b: jac_at(d.xipos[b], b))(bodies)
    ximat = d.ximat[bodies]
    binert = ximat @ (jnp.asarray(m.body_inertia)[bodies][:, :, None] * jnp.swapaxes(ximat, -1, -2))
    full = mjx.full_m(m, d)
    xmat = d.xmat[jnp.asarray(meta.pad_body_ids)]
    return Kinematics(
        q=d.qpos[jnp.asarray(meta.joint_qpos_adr)],
        qd=d.qvel[dof],
        tcp_pos=d.site_xpos[meta.tcp_site_id],
        tcp_jac=jnp.concatenate([tp, tr], axis=0),
        pad_pos=d.site_xpos[pad_sites],
        pad_jacp=pads,
        pad_normal=jnp.einsum("pij,pj->pi", xmat, jnp.asarray(meta.pad_normal_local, dtype=xmat.dtype)),
        pad_axis=jnp.einsum("pij,pj->pi", xmat, jnp.asarray(meta.pad_axis_local, dtype=xmat.dtype)),
        pad_frame_pos=d.site_xpos[frame_sites],
        pad_frame_jacp=frames,
        mass_matrix=full[dof][:, dof],
        body_jacp=bjp,
        body_jacr=bjr,
        body_inertia=binert,
    )
