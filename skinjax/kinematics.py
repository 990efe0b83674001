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


def from_mujoco(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, compute: bool = True) -> Kinematics:
    """Fill ``Kinematics`` from MuJoCo C. With ``compute`` it runs kinematics, comPos and CRB first."""
    if compute:
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
    dof = meta.joint_dof_adr
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))

    def site_jac(sid):
        mujoco.mj_jacSite(m, d, jp, jr, sid)
        return jp[:, dof].copy(), jr[:, dof].copy()

    tp, tr = site_jac(meta.tcp_site_id)
    pads = [site_jac(s)[0] for s in meta.pad_site_ids]
    frames = [site_jac(s)[0] for s in meta.pad_frame_site_ids]
    bjp, bjr, binert = [], [], []
    for b in meta.chain_body_ids:
        mujoco.mj_jacBodyCom(m, d, jp, jr, b)
        bjp.append(jp[:, dof].copy())
        bjr.append(jr[:, dof].copy())
        r = d.ximat[b].reshape(3, 3)
        binert.append(r @ (m.body_inertia[b][:, None] * r.T))
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    xmat = d.xmat[meta.pad_body_ids].reshape(-1, 3, 3)
    return Kinematics(
        q=d.qpos[meta.joint_qpos_adr].copy(),
        qd=d.qvel[dof].copy(),
        tcp_pos=d.site_xpos[meta.tcp_site_id].copy(),
        tcp_jac=np.concatenate([tp, tr], axis=0),
        pad_pos=d.site_xpos[meta.pad_site_ids].copy(),
        pad_jacp=np.stack(pads),
        pad_normal=np.einsum("pij,pj->pi", xmat, meta.pad_normal_local),
        pad_axis=np.einsum("pij,pj->pi", xmat, meta.pad_axis_local),
        pad_frame_pos=d.site_xpos[meta.pad_frame_site_ids].copy(),
        pad_frame_jacp=np.stack(frames),
        mass_matrix=full[np.ix_(dof, dof)],
        body_jacp=np.stack(bjp),
        body_jacr=np.stack(bjr),
        body_inertia=np.stack(binert),
    )


def refresh_mjx(m, d):
    """Position-dependent quantities for the current qpos (after a step they lag by one substep)."""
    _mjx()
    from mujoco.mjx._src import smooth

    d = smooth.kinematics(m, d)
    d = smooth.com_pos(m, d)
    return smooth.crb(m, d)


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
