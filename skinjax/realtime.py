"""Single-robot, real-time threshold logic for deployment (same policy math as the batch path).

``ThresholdEstimator.update(q, qd, stamp_s)`` takes one joint-state message and returns per-pad
levels, force estimates and robot masses. In the default mode it runs MuJoCo C's kinematics,
composite inertia and its factorised M, then a few whole-array numpy float64 operations for all
pads at once (``PadKinematics``, ``levels_from_force``; docs/method.md §13): no per-pad Python and
no jitted dispatch, 4x faster than a plain per-pad MuJoCo C + numpy loop in the same run
(``bench/serve_latency.py``). ``paper_compat`` (chain-truncated inertias, docs/method.md §5.6)
takes the jitted batch functions. It fails safe: a malformed, non-finite or stale message gives
every pad level 0 (docs/method.md §5.5).
"""
from __future__ import annotations

import functools
import math
import time

import jax
import mujoco
import numpy as np

from skinjax import defaults as D, kinematics, policies
from skinjax.errors import InputError
from skinjax.model import BODY_PARTS, ModelMeta, load_model, robot_for


@functools.lru_cache(maxsize=16)
def _compiled(mass_set: str, paper_compat: bool, pid: int):
    m, meta = load_model(mass_set, robot_for(paper_compat))

    @jax.jit
    def full_step(kin, pp, stale):
        return policies.thresholds(pid, kin, meta, pp, stale)

    @jax.jit
    def lean_step(qd, pad_jacp, mass_matrix, pp, stale):
        return policies.evaluate(pid, policies.pad_inputs(qd, pad_jacp, mass_matrix, meta, stale), pp)

    return m, meta, full_step, lean_step


def _slice(idx):
    idx = np.asarray(idx)
    return slice(int(idx[0]), int(idx[0]) + idx.size) if np.array_equal(idx, idx[0] + np.arange(idx.size)) else idx


def levels_from_force(force_n, speed_m_s, force_limit_n: float) -> np.ndarray:
    """``iso.force_to_level`` with the default mode's at-rest rule of ``policies._iso_levels``, in
    numpy: F >= F_lim -> 0, >= F_lim/2 -> 1, else 2; a non-finite F (every comparison false) or a pad
    slower than ``UNDEFINED_SPEED_M_S`` -> 0 (docs/method.md §5.5). Few ufunc calls: this is per message."""
    levels = np.add(force_n < force_limit_n, force_n < 0.5 * force_limit_n, dtype=np.int32)
    return levels * (speed_m_s >= D.UNDEFINED_SPEED_M_S)


class PadKinematics:
    """Pad-point velocities and Khatib masses of one robot from MuJoCo C, all pads at once (float64).

    ``mj_jacSite`` writes the 11 pad-point Jacobians into one preallocated (P, 3, nv) array, and
    MuJoCo's sparse factor of M (``mj_factorM``/``mj_solveM``) gives M^-1 J^T u without forming M or
    inverting it; the rest is a few whole-array numpy operations. The body part's dofs are decoupled
    from the arm (docs/method.md §1) and have zero columns in the pads' Jacobians, so the full-nv
    solve gives the arm's. Same values as ``kinematics.from_mujoco`` + ``effective_mass_kg``.
    """

    def __init__(self, m: mujoco.MjModel, meta: ModelMeta):
        self.m, self.meta = m, meta
        self.d = mujoco.MjData(m)
        # index arrays as slices where contiguous: a view instead of a fancy-index copy per call
        self.qpos, self.dof = _slice(meta.joint_qpos_adr), _slice(meta.joint_dof_adr)
        P = meta.n_pads
        self.jac = np.zeros((P, 3, m.nv))
        self.jac_rows = [(self.jac[k], int(s)) for k, s in enumerate(meta.pad_site_ids)]  # views mj_jacSite fills
        self.qvel = np.zeros(m.nv)  # arm joint velocities in MuJoCo's dof layout, the body part's 0
        self.x = np.zeros((P, m.nv))

    def update(self, q: np.ndarray, qd: np.ndarray):
        """-> pad velocities (P, 3) m/s, speeds (P,) m/s, and m_u (P,) kg along each pad's velocity
        (along (1, 1, 1) for a pad at rest, as ``policies.effective_mass``)."""
        m, d, jac = self.m, self.d, self.jac
        d.qpos[self.qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        mujoco.mj_factorM(m, d)
        for rows, site in self.jac_rows:
            mujoco.mj_jacSite(m, d, rows, None, site)
        self.qvel[self.dof] = qd
        vel = jac @ self.qvel
        sq = (vel * vel).sum(1)
        speed = np.sqrt(sq)
        u = vel
        if not sq.all():  # a pad at rest: the batch path's stand-in direction
            u = np.where(sq[:, None] > 0, vel, 1.0)
            sq = (u * u).sum(1)
        w = (jac * u[:, :, None]).sum(1)  # (P, nv) rows J_p^T u
        mujoco.mj_solveM(m, d, self.x, w)
        mass = sq / (self.x * w).sum(1)  # |u|^2 / (u^T J M^-1 J^T u)
        return vel, speed, mass


class ThresholdEstimator:
    """Live threshold updates for one robot (the 25 Hz loop of the paper, or faster)."""

    def __init__(self, policy: str = "effective_mass", human_mass_kg: float = D.HUMAN_MASS_KG,
                 stiffness_n_m: float = D.STIFFNESS_N_M, force_limit_n: float = D.FORCE_LIMIT_N,
                 paper_compat: bool = False, mass_set: str = "paper",
                 max_age_s: float = 0.1):
        self.policy_id = policies.policy_id(policy)
        self.policy = list(policies.POLICIES)[self.policy_id]
        for name, v in (("human_mass_kg", human_mass_kg), ("stiffness_n_m", stiffness_n_m),
                        ("force_limit_n", force_limit_n)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(name, f"must be a positive number (got {v!r})")
        self.m, self.meta, self._full_step, self._lean_step = _compiled(mass_set, paper_compat, self.policy_id)
        self.d = mujoco.MjData(self.m)
        self._scratch: dict = {}
        self.params = policies.policy_params(human_mass_kg, stiffness_n_m, force_limit_n, paper_compat=paper_compat)
        self._hm, self._k, self._flim = float(human_mass_kg), float(stiffness_n_m), float(force_limit_n)
        self.max_age_s = max_age_s
        self.pads = None if paper_compat else PadKinematics(self.m, self.meta)
        meta = self.meta
        self._half_moving_mass_kg = 0.5 * np.cumsum(meta.chain_body_mass_kg)[meta.pad_chain_len - 1]
        self._body_part_levels = np.asarray(D.BODY_PART_LEVELS, np.int32)[meta.pad_body_part]
        self._nan = np.full(meta.n_pads, np.nan)

    def kinematics(self, q, qd) -> kinematics.Kinematics:
        self.d.qpos[self.meta.joint_qpos_adr] = q
        self.d.qvel[self.meta.joint_dof_adr] = qd
        return kinematics.from_mujoco(self.m, self.d, self.meta)

    def failsafe(self) -> policies.PolicyOutput:
        """Every pad at level 0, no estimates: the answer to input that cannot be used."""
        return policies.PolicyOutput(np.zeros(self.meta.n_pads, np.int32), self._nan, self._nan, self._nan)

    def update(self, q, qd, stamp_s: float | None = None, now_s: float | None = None) -> policies.PolicyOutput:
        """Levels for one joint-state message. Malformed, non-finite or stale input -> all level 0."""
        q, qd = np.asarray(q, np.float64).ravel(), np.asarray(qd, np.float64).ravel()
        stale = False
        if stamp_s is not None:
            now_s = time.monotonic() if now_s is None else now_s
            stale = not math.isfinite(stamp_s) or now_s - stamp_s > self.max_age_s
        # a finite sum means finite entries (one that overflows is refused too: fail safe)
        if q.shape != (6,) or qd.shape != (6,) or not math.isfinite(sum(q.tolist()) + sum(qd.tolist())):
            return self.failsafe()
        if self.pads is None:  # paper_compat: truncated chains need every body's Jacobian
            out = self._full_step(self.kinematics(q, qd), self.params, np.asarray(stale))
            return jax.tree_util.tree_map(np.asarray, out)
        return self.update_valid(q, qd, stale)

    def update_valid(self, q: np.ndarray, qd: np.ndarray, stale: bool = False) -> policies.PolicyOutput:
        """``update`` for six finite float64 joint angles and velocities already checked (not in
        ``paper_compat``): the numpy path. Same levels as ``policies.thresholds`` on the same state."""
        vel, speed, mass = self.pads.update(q, qd)
        name = self.policy
        if name in ("effective_mass", "link_velocity"):
            if name == "link_velocity":
                mass = self._half_moving_mass_kg
            force = speed * np.sqrt(self._k * (mass * self._hm / (mass + self._hm)))  # iso.transient_force_n
            levels = levels_from_force(force, speed, self._flim)
        else:
            force = mass = self._nan
            levels = np.zeros(speed.shape, np.int32) if name == "uniform" else self._body_part_levels.copy()
        # as policies.evaluate: non-finite pad velocity or stale input -> level 0 in every policy
        if stale or not math.isfinite(sum(speed.tolist())):
            levels = np.where(np.isfinite(speed) & (not stale), levels, 0).astype(np.int32)
        return policies.PolicyOutput(levels, force, mass, speed)

    def _pad_jacobians_and_inertia(self, q):
        """Pad-point Jacobians (P, 3, 6) and the arm's M (6, 6) from MuJoCo C, as float32 (no
        host-side cast per jitted call)."""
        m, d, meta = self.m, self.d, self.meta
        d.qpos[meta.joint_qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        jac = np.empty((meta.n_pads, 3, 6), np.float32)
        mass = np.empty((6, 6), np.float32)
        kinematics.pad_jacobians_and_mass(m, d, meta, jac, mass, self._scratch)
        return jac, mass

    def table(self, q, qd) -> list[dict]:
        out = self.update(q, qd)
        none = lambda v: None if not np.isfinite(v) else float(v)
        return [
            dict(pad=i, body_part=BODY_PARTS[self.meta.pad_body_part[i]], speed_m_s=none(out.speed_m_s[i]),
                 effective_mass_kg=none(out.effective_mass_kg[i]), force_n=none(out.force_n[i]),
                 level=int(out.levels[i]))
            for i in range(self.meta.n_pads)
        ]
