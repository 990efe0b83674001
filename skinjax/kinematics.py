"""What the controller, skin and policies need from physics, from either backend.

``Kinematics`` holds robot quantities only (the n arm joints: 6 on the UR10e, 7 on the iiwa); the
human's dofs are dynamically decoupled from the arm, so the arm's inertia is the n x n block of M.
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

    q: jax.Array  # (n,) rad
    qd: jax.Array  # (n,) rad/s
    tcp_pos: jax.Array  # (3,) m, world (= ur_description base_link)
    tcp_jac: jax.Array  # (6, n): rows 0-2 linear, 3-5 angular
    pad_pos: jax.Array  # (P, 3) pad contact points, m
    pad_jacp: jax.Array  # (P, 3, n)
    pad_normal: jax.Array  # (P, 3) outward unit normals
    pad_axis: jax.Array  # (P, 3) long axis of the pad's capsule
    pad_frame_pos: jax.Array  # (P, 3) URDF pad-frame origins (paper-compat mode's quirk e)
    pad_frame_jacp: jax.Array  # (P, 3, n)
    mass_matrix: jax.Array  # (n, n) kg m^2
    body_jacp: jax.Array  # (B, 3, n) Jacobians of the chain bodies' ``meta.chain_com_local_m`` points
    body_jacr: jax.Array  # (B, 3, n)
    body_inertia: jax.Array  # (B, 3, 3) world-frame inertia about the COM


def empty_batch(meta: ModelMeta, batch: int) -> Kinematics:
    """Zeroed numpy ``Kinematics`` with a leading batch axis, for ``fill_from_mujoco``."""
    P, B, nb, n = meta.n_pads, batch, len(meta.chain_body_ids), meta.n_joints
    z = lambda *shape: np.zeros((B,) + shape)
    return Kinematics(q=z(n), qd=z(n), tcp_pos=z(3), tcp_jac=z(6, n), pad_pos=z(P, 3), pad_jacp=z(P, 3, n),
                      pad_normal=z(P, 3), pad_axis=z(P, 3), pad_frame_pos=z(P, 3), pad_frame_jacp=z(P, 3, n),
                      mass_matrix=z(n, n), body_jacp=z(nb, 3, n), body_jacr=z(nb, 3, n), body_inertia=z(nb, 3, 3))


def mujoco_inertia(m: mujoco.MjModel, d: mujoco.MjData, factor: bool = False) -> None:
    """MuJoCo C's position stage for ``d.qpos``, as far as Jacobians and M need it: kinematics,
    COM positions, composite-rigid-body inertia (M in ``d.qM``); ``factor`` also M's sparse factor
    (``mj_factorM``) for ``mj_solveM``. The one place this sequence is written."""
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_crb(m, d)
    if factor:
        mujoco.mj_factorM(m, d)


def pad_jacobians_and_mass(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, jac_out: np.ndarray,
                           mass_out: np.ndarray, scratch: dict) -> None:
    """Pad-point Jacobians (P, 3, n) and the arm's M (n, n) into the given arrays (any float dtype),
    from data whose ``mujoco_inertia`` is current: what a full-arm policy needs, no more."""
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

    ``compute`` runs ``mujoco_inertia`` first. ``chains`` also fills the URDF pad frames
    and the per-body Jacobians and inertias that only paper-compat mode's estimation reads
    (``policies.Estimation.chains``); without
    it those rows are left as they are, which saves 18 of 30 Jacobians on the hot path.
    """
    if compute:
        mujoco_inertia(m, d)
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
        mujoco.mj_jac(m, d, jp, jr, d.xpos[b] + d.xmat[b].reshape(3, 3) @ meta.chain_com_local_m[k], b)
        out.body_jacp[i, k] = jp[:, dof]
        out.body_jacr[i, k] = jr[:, dof]
        r = d.ximat[b].reshape(3, 3)
        out.body_inertia[i, k] = r @ (m.body_inertia[b][:, None] * r.T)


def from_mujoco(m: mujoco.MjModel, d: mujoco.MjData, meta: ModelMeta, compute: bool = True) -> Kinematics:
    """All of ``Kinematics`` for one robot from MuJoCo C (numpy, float64)."""
    out = empty_batch(meta, 1)
    fill_from_mujoco(m, d, meta, out, 0, chains=True, compute=compute)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def from_mujoco_states(m: mujoco.MjModel, meta: ModelMeta, q, qd) -> Kinematics:
    """``Kinematics`` of a batch of joint states (rows of ``q``, ``qd``) from MuJoCo C (numpy, float64,
    leading batch axis): what a test or a bench feeds the batch path."""
    q, qd = np.atleast_2d(np.asarray(q, np.float64)), np.atleast_2d(np.asarray(qd, np.float64))
    out = empty_batch(meta, len(q))
    d = mujoco.MjData(m)
    for i, (qi, qdi) in enumerate(zip(q, qd)):
        d.qpos[meta.joint_qpos_adr], d.qvel[meta.joint_dof_adr] = qi, qdi
        fill_from_mujoco(m, d, meta, out, i, chains=True)
    return out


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
    com = d.xpos[bodies] + jnp.einsum("bij,bj->bi", d.xmat[bodies], jnp.asarray(meta.chain_com_local_m, d.xpos.dtype))
    bjp, bjr = jax.vmap(jac_at)(com, bodies)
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


class ArmChain:
    """The arm's kinematic tree from an ``MjModel``, for ``Kinematics`` of many rollouts at once
    (numpy, float64): forward kinematics, point Jacobians and the arm's M for a batch of qpos in
    one pass over the few arm bodies, no per-rollout Python. The same algebra as MuJoCo C's
    mj_kinematics / mj_jac / mj_crb (rotation matrices instead of quaternions); the two agree to
    ~1e-14 (``tests/test_backends_agree.py``). Only fixed and hinge joints on the arm's path; the
    body part (free and slide joints, its own tree) is not part of it and decoupled from the arm.
    """

    def __init__(self, m: mujoco.MjModel, meta: ModelMeta):
        arm_dofs = [int(v) for v in meta.joint_dof_adr]
        self.meta = meta
        self.qpos_adr = np.asarray(meta.joint_qpos_adr)
        self.dof_adr = np.asarray(meta.joint_dof_adr)
        mat = lambda q: _quat2mat(np.asarray(q, float))
        self.bodies: list[tuple] = []  # (body, parent, pos, R, [(jnt_pos, axis, K, aa, qpos_adr, qpos0, k)])
        arm: dict[int, np.ndarray] = {0: np.zeros(len(arm_dofs), bool)}  # body -> mask of the arm dofs above it
        for b in range(1, m.nbody):
            p = int(m.body_parentid[b])
            if p not in arm:
                continue
            mask, joints = arm[p].copy(), []
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                dof = int(m.jnt_dofadr[j])
                if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or dof not in arm_dofs:
                    break
                k = arm_dofs.index(dof)
                a = np.asarray(m.jnt_axis[j], float)
                skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                joints.append((np.asarray(m.jnt_pos[j], float), a, skew, np.outer(a, a), int(m.jnt_qposadr[j]),
                               float(m.qpos0[m.jnt_qposadr[j]]), k))
                mask[k] = True
            else:
                arm[b] = mask
                self.bodies.append((b, p, np.asarray(m.body_pos[b], float), mat(m.body_quat[b]), joints))
        mass_bodies = [b for b, *_ in self.bodies if m.body_mass[b] > 0]
        self.mass_bodies = np.array(mass_bodies, int)
        self.body_mass = np.asarray(m.body_mass[mass_bodies], float)
        self.body_inertia = np.asarray(m.body_inertia[mass_bodies], float)
        self.body_ipos = {b: np.asarray(m.body_ipos[b], float) for b in mass_bodies}
        self.body_iR = {b: mat(m.body_iquat[b]) for b in mass_bodies}
        self.armature = np.asarray(m.dof_armature[self.dof_adr], float)
        chain = [int(b) for b in meta.chain_body_ids]
        assert all(b in mass_bodies for b in chain), "every chain body must have mass"
        self.chain_idx = np.array([mass_bodies.index(b) for b in chain])
        self.site_body = np.asarray(m.site_bodyid)
        self.site_pos = np.asarray(m.site_pos, float)
        for s in [meta.tcp_site_id, *meta.pad_site_ids, *meta.pad_frame_site_ids]:
            assert int(self.site_body[s]) in arm, f"site {s} is not on the arm"
        for b in [*meta.pad_body_ids]:
            assert int(b) in arm, f"pad body {b} is not on the arm"
        # points whose Jacobians ``fill`` takes: the COMs of the mass bodies, then the sites
        # (TCP, pads, and with chains the pad frames)
        base = [meta.tcp_site_id, *meta.pad_site_ids]
        self.site_ids = {False: np.array(base), True: np.array(base + list(meta.pad_frame_site_ids))}
        self.point_mask = {c: np.stack([arm[b] for b in [*mass_bodies, *self.site_body[ids]]]).astype(float)
                           for c, ids in self.site_ids.items()}
        self.body_ipos = np.stack([self.body_ipos[b] for b in mass_bodies])
        self.body_iR = np.stack([self.body_iR[b] for b in mass_bodies])
        self.chain_com_local = np.asarray(meta.chain_com_local_m, float)[..., None]
        self.chain_mask = np.stack([arm[int(b)] for b in chain]).astype(float)
        self.pad_normal_local = np.asarray(meta.pad_normal_local, float)[..., None]
        self.pad_axis_local = np.asarray(meta.pad_axis_local, float)[..., None]

    def forward(self, qpos, xp=np):
        """Body frames (xpos (S, 3), xmat (S, 3, 3) per body) and joint axes / anchors (S, n, 3)."""
        S = qpos.shape[0]
        xpos = {0: xp.zeros((S, 3), qpos.dtype)}
        xmat = {0: xp.broadcast_to(xp.eye(3, dtype=qpos.dtype), (S, 3, 3))}
        axes, anchors = {}, {}
        for b, p, pos, R0, joints in self.bodies:
            pos = xpos[p] + xmat[p] @ pos
            R = xmat[p] @ R0
            for jpos, a, skew, aa, adr, q0, k in joints:
                anchor = R @ jpos + pos
                axes[k] = R @ a
                anchors[k] = anchor
                th = qpos[:, adr] - q0
                c, s = xp.cos(th)[:, None, None], xp.sin(th)[:, None, None]
                R = R @ (c * np.eye(3) + s * skew + (1.0 - c) * aa)
                pos = anchor - R @ jpos
            xpos[b], xmat[b] = pos, R
        z = xp.zeros((S, 3), qpos.dtype)
        per_dof = lambda d: xp.stack([d.get(k, z) for k in range(len(self.dof_adr))], axis=1)
        return xpos, xmat, per_dof(axes), per_dof(anchors)

    def jac(self, points, mask, axes, anchors, xp=np):
        """Point Jacobians: points (S, K, 3) on bodies whose arm-dof masks are ``mask`` (K, n)
        -> jacp (S, K, 3, n), jacr (S, K, 3, n)."""
        a = xp.swapaxes(axes, -1, -2)[:, None]  # (S, 1, 3, n)
        r = points[..., None] - xp.swapaxes(anchors, -1, -2)[:, None]  # (S, K, 3, n)
        jacp = xp.stack([a[:, :, 1] * r[:, :, 2] - a[:, :, 2] * r[:, :, 1],
                         a[:, :, 2] * r[:, :, 0] - a[:, :, 0] * r[:, :, 2],
                         a[:, :, 0] * r[:, :, 1] - a[:, :, 1] * r[:, :, 0]], axis=2)
        mask = mask[None, :, None, :]
        return jacp * mask, a * mask

    def arrays(self, qpos, qvel, chains: bool = True, xp=np) -> dict:
        """``Kinematics`` fields (by name) for qpos (S, nq), qvel (S, nv); numpy or, with ``xp=jnp``,
        traced (``mujoco_c`` jits it in float64). With ``chains`` False the chain fields are absent."""
        meta, P, nb = self.meta, self.meta.n_pads, len(self.mass_bodies)
        xpos, xmat, axes, anchors = self.forward(qpos, xp)
        S = qpos.shape[0]  # a robot without pads has K = 0 pad points
        bx = lambda ids: (xp.stack([xpos[int(b)] for b in ids], axis=1) if len(ids)
                          else xp.zeros((S, 0, 3), qpos.dtype))  # (S, K, 3)
        bR = lambda ids: (xp.stack([xmat[int(b)] for b in ids], axis=1) if len(ids)
                          else xp.zeros((S, 0, 3, 3), qpos.dtype))  # (S, K, 3, 3)
        site_ids = self.site_ids[chains]
        sb = self.site_body[site_ids]
        sites = bx(sb) + (bR(sb) @ self.site_pos[site_ids][..., None])[..., 0]
        R = bR(self.mass_bodies)
        xipos = bx(self.mass_bodies) + (R @ self.body_ipos[..., None])[..., 0]
        ximat = R @ self.body_iR
        inertia = ximat @ (self.body_inertia[..., None] * xp.swapaxes(ximat, -1, -2))  # (S, nb, 3, 3)
        jp, jr = self.jac(xp.concatenate([xipos, sites], axis=1), self.point_mask[chains], axes, anchors, xp)
        n = len(self.dof_adr)
        J = xp.concatenate([jp[:, :nb], jr[:, :nb]], axis=2)  # (S, nb, 6, n): COM linear, angular
        WJ = xp.concatenate([self.body_mass[:, None, None] * jp[:, :nb], inertia @ jr[:, :nb]], axis=2)
        mass = xp.swapaxes(J.reshape(-1, nb * 6, n), -1, -2) @ WJ.reshape(-1, nb * 6, n)
        pad_R = bR(meta.pad_body_ids)
        out = dict(q=qpos[:, self.qpos_adr], qd=qvel[:, self.dof_adr], tcp_pos=sites[:, 0],
                   tcp_jac=xp.concatenate([jp[:, nb], jr[:, nb]], axis=1), pad_pos=sites[:, 1:1 + P],
                   pad_jacp=jp[:, nb + 1:nb + 1 + P], pad_normal=(pad_R @ self.pad_normal_local)[..., 0],
                   pad_axis=(pad_R @ self.pad_axis_local)[..., 0], mass_matrix=mass + np.diag(self.armature))
        if not chains:
            return out
        ci = self.chain_idx
        cb = self.mass_bodies[ci]
        com = bx(cb) + (bR(cb) @ self.chain_com_local)[..., 0]
        return out | dict(pad_frame_pos=sites[:, 1 + P:], pad_frame_jacp=jp[:, nb + 1 + P:],
                          body_jacp=self.jac(com, self.chain_mask, axes, anchors, xp)[0], body_jacr=jr[:, ci],
                          body_inertia=inertia[:, ci])

    def fill(self, out: Kinematics, rows: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
             chains: bool = True) -> None:
        """Write rows ``rows`` of a batched numpy ``Kinematics`` from qpos (S, nq), qvel (S, nv):
        what ``fill_from_mujoco`` writes for each row, with the same ``chains`` meaning."""
        for name, v in self.arrays(qpos, qvel, chains).items():
            getattr(out, name)[rows] = v


def _quat2mat(q: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    return mat.reshape(3, 3)
