"""Single-robot, real-time threshold logic for deployment (same policy code as the batch path).

``ThresholdEstimator.update(q, qd, stamp_s)`` takes one joint-state message, computes the
kinematics with MuJoCo C and the policy with one jitted call, and returns per-pad levels.
It fails safe: a malformed, non-finite or stale message gives every pad level 0.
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
from skinjax.model import BODY_PARTS, load_model


@functools.lru_cache(maxsize=16)
def _compiled(mass_set: str, paper_compat: bool, pid: int):
    m, meta = load_model(mass_set)

    @jax.jit
    def full_step(kin, pp, stale):
        return policies.thresholds(pid, kin, meta, pp, stale)

    @jax.jit
    def lean_step(qd, pad_jacp, mass_matrix, pp, stale):
        return policies.evaluate(pid, policies.pad_inputs(qd, pad_jacp, mass_matrix, meta, stale), pp)

    return m, meta, full_step, lean_step


class ThresholdEstimator:
    """Live threshold updates for one robot (the 25 Hz loop of the paper, or faster)."""

    def __init__(self, policy: str = "effective_mass", human_mass_kg: float = D.HUMAN_MASS_KG,
                 stiffness_n_m: float = D.STIFFNESS_N_M, force_limit_n: float = D.FORCE_LIMIT_N,
                 paper_compat: bool = False, mass_set: str = "paper",
                 max_age_s: float = 0.1):
        self.policy_id = policies.policy_id(policy)
        for name, v in (("human_mass_kg", human_mass_kg), ("stiffness_n_m", stiffness_n_m),
                        ("force_limit_n", force_limit_n)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(name, f"must be a positive number (got {v!r})")
        self.m, self.meta, self._full_step, self._lean_step = _compiled(mass_set, paper_compat, self.policy_id)
        self.d = mujoco.MjData(self.m)
        self._scratch: dict = {}
        self.params = policies.policy_params(human_mass_kg, stiffness_n_m, force_limit_n, paper_compat=paper_compat)
        self.max_age_s = max_age_s

    def kinematics(self, q, qd) -> kinematics.Kinematics:
        self.d.qpos[self.meta.joint_qpos_adr] = q
        self.d.qvel[self.meta.joint_dof_adr] = qd
        return kinematics.from_mujoco(self.m, self.d, self.meta)

    def update(self, q, qd, stamp_s: float | None = None, now_s: float | None = None) -> policies.PolicyOutput:
        """Levels for one joint-state message. Malformed, non-finite or stale input -> all level 0."""
        q, qd = np.asarray(q, np.float64).ravel(), np.asarray(qd, np.float64).ravel()
        now_s = time.monotonic() if now_s is None else now_s
        stale = stamp_s is not None and (now_s - stamp_s > self.max_age_s or not math.isfinite(stamp_s))
        ok = q.shape == (6,) and qd.shape == (6,) and np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
        if not ok:
            P = self.meta.n_pads
            nan = np.full(P, np.nan)
            return policies.PolicyOutput(np.zeros(P, np.int32), nan, nan, nan)
        stale = np.asarray(bool(stale))
        if self.params.paper_compat:  # truncated chains need every body's Jacobian
            out = self._full_step(self.kinematics(q, qd), self.params, stale)
        else:
            out = self._lean_step(qd.astype(np.float32), *self._pad_jacobians_and_inertia(q), self.params, stale)
        return jax.tree_util.tree_map(np.asarray, out)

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
