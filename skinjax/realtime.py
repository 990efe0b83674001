"""Single-robot, real-time threshold logic for deployment (same policy math as the batch path).

``ThresholdEstimator(PolicySetting(policy, ...), system=served_system(robot))`` serves any robot
description (a built-in key or a FILE.toml; docs/method.md §15.1). ``update(q, qd, stamp_s)`` takes
one joint-state message and returns per-pad levels, force estimates and robot masses. It runs the
policy's registry entry (``policies.Policy``): in the default mode a policy with a numpy twin (the
four built-ins) takes MuJoCo C's kinematics, composite inertia and factorised M, then a few
whole-array numpy float64 operations for all pads at once (``PadKinematics`` and the twin;
docs/method.md §13): no per-pad Python and no jitted dispatch, 4x faster than a plain per-pad MuJoCo
C + numpy loop in the same run (``bench/serve_latency.py``). A policy without a twin, and
paper-compat mode (its ``Estimation``'s chain-truncated inertias, docs/method.md §5.6), take the
jitted batch function ``policies.thresholds`` on MuJoCo C kinematics. It fails safe: a malformed
(wrong joint count), non-finite, impossible (outside the robot's joint range or speed limits,
``state_fault``) or stale message gives every pad level 0 (docs/method.md §5.5, §13). Its
parameters are checked against the parameter table's ranges (``params.COLUMNS``,
``PolicySetting``), as ``skinjax simulate`` and sweeps check them.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import operator
import pathlib
import time

import jax
import mujoco
import numpy as np

import skinjax.system
from skinjax import defaults as D, kinematics, params as P, policies
from skinjax.errors import InputError
from skinjax.model import DEFAULT_ROBOT, ModelMeta
from skinjax.rollout.types import SimConfig
from skinjax.system import System

# A measured joint state beyond the robot's joint range or its speed limits by more than these
# margins is no state the arm can be in (a unit mix-up, a corrupted or forged message, a driver
# fault): the live path answers it with every pad at level 0 (docs/method.md §13). The margins are
# slack for what a healthy arm reports at its limits, not extra range.
JOINT_RANGE_MARGIN_RAD = 0.1  # ~6 deg past a limit: overshoot at a hard stop, encoder and calibration offsets
VELOCITY_LIMIT_MARGIN = 0.5  # 50 % above the servo's speed limit: more than a transient overshoot of the command

# the estimator's parameters: the parameter table's column that holds each one's range, and the
# command-line flag an error names (one table of ranges for simulate, sweeps, thresholds and serve)
PARAM_COLUMNS = (("human_mass_kg", "--human-mass"), ("stiffness_n_m", "--stiffness"),
                 ("force_limit_n", "--force-limit"))


def check_param(column: str, flag: str, value) -> float:
    """``value`` as a float if the parameter table's column ``column`` allows it, else
    ``InputError(flag, reason)``."""
    col = P.COLUMNS[column]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(flag, f"must be a number (got {value!r})"[:200])
    try:
        v = float(value)
    except OverflowError:  # an integer beyond float range
        raise InputError(flag, f"must be in {col.valid_range()} {col.unit} (got an integer beyond float "
                               "range)") from None
    try:
        col.check(np.array([v]))
    except InputError as e:
        raise InputError(flag, f"{e.reason}; valid {col.valid_range()} {col.unit}") from None
    return v


def served_system(robot=DEFAULT_ROBOT, mass_set: str | None = None, paper_compat: bool = False) -> System:
    """The System served: a robot key or FILE.toml, its first mass set by default, in paper-compat
    mode or not (``SimConfig`` checks the pairing; an edited file is compiled again)."""
    if not isinstance(robot, (str, pathlib.Path)):
        raise InputError("robot", f"must be a robot's name or a FILE.toml (got {type(robot).__name__})")
    return skinjax.system.build(SimConfig(robot=str(robot), paper_compat=paper_compat,
                                          **({} if mass_set is None else {"mass_set": mass_set})))


@functools.lru_cache(maxsize=32)
def _jitted(system: System, policy: policies.Policy):
    """One policy's batch function on one System's model, jitted. Keyed by the entry, not its id: an
    id that a test frees and another policy takes must not reuse the old compiled function."""
    meta = system.meta

    @jax.jit
    def step(kin, pp, stale):
        return policies.thresholds(policy, kin, meta, pp, stale)

    return step


def _slice(idx):
    idx = np.asarray(idx)
    return slice(int(idx[0]), int(idx[0]) + idx.size) if np.array_equal(idx, idx[0] + np.arange(idx.size)) else idx


class PadKinematics:
    """Pad-point velocities and Khatib masses of one robot from MuJoCo C, all pads at once (float64):
    the ``policies.LiveInputs`` the numpy twins read.

    ``mj_jacSite`` writes the P pad-point Jacobians into one preallocated (P, 3, nv) array, and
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
        self.moving_mass_kg = np.cumsum(meta.chain_body_mass_kg)[meta.pad_chain_len - 1]
        self.pad_body_part = np.asarray(meta.pad_body_part)
        self.pad_vel_m_s = self.speed_m_s = self._sq = self._mass = None

    def update(self, q: np.ndarray, qd: np.ndarray) -> PadKinematics:
        """Take one state: pad velocities (P, 3) m/s and speeds (P,) m/s now; the masses on demand."""
        m, d, jac = self.m, self.d, self.jac
        d.qpos[self.qpos] = q
        kinematics.mujoco_inertia(m, d, factor=True)
        for rows, site in self.jac_rows:
            mujoco.mj_jacSite(m, d, rows, None, site)
        self.qvel[self.dof] = qd
        vel = jac @ self.qvel
        sq = (vel * vel).sum(1)
        self.pad_vel_m_s, self.speed_m_s, self._sq, self._mass = vel, np.sqrt(sq), sq, None
        return self

    def effective_mass_kg(self) -> np.ndarray:
        """m_u (P,) kg along each pad's velocity (along (1, 1, 1) for a pad at rest, as
        ``policies.effective_mass``), for the state of the last ``update``."""
        if self._mass is None:
            u, sq = self.pad_vel_m_s, self._sq
            if not sq.all():  # a pad at rest: the batch path's stand-in direction
                u = np.where(sq[:, None] > 0, u, 1.0)
                sq = (u * u).sum(1)
            w = np.matmul(u[:, None, :], self.jac)[:, 0]  # (P, nv) rows J_p^T u, one batched product
            mujoco.mj_solveM(self.m, self.d, self.x, w)
            self._mass = sq / (self.x * w).sum(1)  # |u|^2 / (u^T J M^-1 J^T u)
        return self._mass


@dataclasses.dataclass(frozen=True)
class PolicySetting:
    """The policy a live estimator runs and its parameters, checked when made against the parameter
    table's ranges (``params.COLUMNS``; ``InputError`` naming the flag or field): ``policy`` a
    registered name, ``body_part_levels`` 3 levels in 0..2 (upper arm, lower arm, hand),
    ``part_force_limits_n`` the ISO policies' F_lim per robot part (NaN: ``force_limit_n``), as the
    batch path's ``params.PART_FORCE_LIMITS``. Numbers are stored as floats, levels as ints."""

    policy: str = "effective_mass"
    human_mass_kg: float = D.HUMAN_MASS_KG
    stiffness_n_m: float = D.STIFFNESS_N_M
    force_limit_n: float = D.FORCE_LIMIT_N
    body_part_levels: tuple[int, ...] = tuple(D.BODY_PART_LEVELS)
    part_force_limits_n: tuple[float, ...] = (float("nan"),) * 3

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        policies.get(self.policy)  # an unregistered policy: InputError("policy", ...)
        # before anything casts them to float32 (1e300 kg would overflow there)
        for (col, flag) in PARAM_COLUMNS:
            set_(col, check_param(col, flag, getattr(self, col)))
        levels = self.body_part_levels
        bpl = list(levels) if isinstance(levels, (list, tuple, np.ndarray)) else None
        if bpl is None or len(bpl) != 3 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                                   and 0 <= v <= 2 for v in bpl):
            raise InputError("body_part_levels", f"expected 3 levels in 0..2 (upper arm, lower arm, hand), "
                                                 f"got {levels!r}"[:200])
        set_("body_part_levels", tuple(int(v) for v in bpl))
        limits = self.part_force_limits_n
        parts = list(limits) if isinstance(limits, (list, tuple, np.ndarray)) else None
        if parts is None or len(parts) != 3:
            raise InputError("part_force_limits_n", f"expected 3 limits (upper arm, lower arm, hand; NaN: "
                                                    f"force_limit_n), got {limits!r}"[:200])
        set_("part_force_limits_n", tuple(
            v if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isnan(v)
            else check_param("force_limit_n", col, v) for v, col in zip(parts, P.PART_FORCE_LIMITS)))


class ThresholdEstimator:
    """Live threshold updates for one robot (the 25 Hz loop of the paper, or faster).

    ``ThresholdEstimator(setting, system=..., max_age_s=0.1, use_twin=True)``: the ``PolicySetting``
    (None: the defaults, EFFECTIVE_MASS) served on the ``System`` ``system`` (a ``System`` or a
    ``SimConfig``; None: the default, the UR10e; ``served_system`` builds one from a robot key or
    FILE.toml, a mass set and paper-compat mode).
    ``max_age_s``: a message older than this is stale (level 0). ``use_twin`` False runs the jitted
    batch function even for a policy with a numpy twin (to compare or time the two)."""

    def __init__(self, setting: PolicySetting | None = None, *, system=None, max_age_s: float = 0.1,
                 use_twin: bool = True):
        if setting is not None and not isinstance(setting, PolicySetting):
            raise TypeError(f"ThresholdEstimator: expected a PolicySetting or None, got {type(setting).__name__} "
                            f"(a policy's name: PolicySetting(name))")
        setting = setting or PolicySetting()
        self.setting, self.system = setting, skinjax.system.of(system)
        self.entry = policies.get(setting.policy)
        self.policy = self.entry.name
        self.policy_id = policies.policy_id(self.policy)
        self.body_part_levels = setting.body_part_levels
        self.m, self.meta = self.system.model, self.system.meta  # read only: the System's model is shared
        meta = self.meta
        self.d = mujoco.MjData(self.m)
        self.n_joints = meta.n_joints
        self.joint_names: tuple[str, ...] = self.system.robot.joint_names
        self.start_pose_rad = np.array(self.system.robot.start_pose_rad, np.float64)
        # per pad where a part has its own F_lim (as the batch path's params)
        limit = P.pad_force_limits(setting.force_limit_n, list(setting.part_force_limits_n), meta.pad_body_part)
        limit = float(limit) if limit.ndim == 0 else limit
        est = self.system.estimation  # the mode's rules (the default mode's, or paper-compat mode's quirks)
        self.params = policies.policy_params(setting.human_mass_kg, setting.stiffness_n_m, limit,
                                             self.body_part_levels, est)
        self.live_params = policies.LiveParams(setting.human_mass_kg, setting.stiffness_n_m, limit,
                                               np.asarray(self.body_part_levels, np.int32))
        self.max_age_s = max_age_s
        # the twins compute one estimation (the default mode's); paper-compat mode's truncated chains
        # need every chain body's Jacobian, which the jitted function reads
        self._live = self.entry.live if use_twin and est.twins else None
        self.pads = PadKinematics(self.m, meta) if self._live is not None else None
        self._step = _jitted(self.system, self.entry) if self._live is None else None
        self._chains = est.chains  # the fields only the chains' inputs read
        self._scratch: dict = {}
        # float32 rows the jitted path fills in place: no host-side cast per call
        self._kin = jax.tree_util.tree_map(lambda x: x.astype(np.float32), kinematics.empty_batch(meta, 1))
        self._kin_row = jax.tree_util.tree_map(lambda x: x[0], self._kin)
        self._nan = np.full(meta.n_pads, np.nan)
        self._set_state_limits()

    def _set_state_limits(self) -> None:
        """The states the arm can be in: each joint's range from the compiled model (``jnt_range``;
        the description's symmetric range for a joint MuJoCo leaves unlimited) widened by
        ``JOINT_RANGE_MARGIN_RAD``, each speed up to ``velocity_limit_rad_s`` x (1 +
        ``VELOCITY_LIMIT_MARGIN``). Stacked as (q, qd), 2n values, for one comparison per message."""
        m, r = self.m, self.system.robot
        lo, hi = [], []
        for name, rng in zip(self.joint_names, r.joint_range_rad):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            a, b = (float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1])) if m.jnt_limited[j] else (-rng, rng)
            lo.append(a - JOINT_RANGE_MARGIN_RAD)
            hi.append(b + JOINT_RANGE_MARGIN_RAD)
        qd_max = np.asarray(r.velocity_limit_rad_s, np.float64) * (1.0 + VELOCITY_LIMIT_MARGIN)
        self.state_lo = np.concatenate([lo, -qd_max])
        self.state_hi = np.concatenate([hi, qd_max])
        self._lo, self._hi = tuple(self.state_lo.tolist()), tuple(self.state_hi.tolist())

    def state_fault(self, x) -> tuple[str, str] | None:
        """None if the stacked state ``x`` = (q, qd) (2n floats, the model's joint order; a sequence
        or an array) is one the arm can be in; else (reason, detail), reason ``nonfinite`` or
        ``range``. A NaN fails every comparison, so the common case is two passes of C-level
        compares over plain floats: a third of the time of numpy's when the caches are cold, as
        between the messages of a 25 Hz loop."""
        v = x.tolist() if isinstance(x, np.ndarray) else x
        if all(map(operator.le, self._lo, v)) and all(map(operator.le, v, self._hi)):
            return None
        x = np.asarray(v, np.float64)
        n, lo, hi = self.n_joints, self.state_lo, self.state_hi
        bad = [int(k) for k in np.flatnonzero(~((lo <= x) & (x <= hi)))]
        k = next((k for k in bad if not math.isfinite(x[k])), None)
        if k is not None:
            return "nonfinite", f"{'q' if k < n else 'qd'} of {self.joint_names[k % n]} is not finite"
        k = bad[0]
        name = self.joint_names[k % n]
        if k < n:
            return "range", (f"q of {name} is {x[k]:.6g} rad, outside its range [{lo[k]:.4g}, {hi[k]:.4g}] rad "
                             f"(a {JOINT_RANGE_MARGIN_RAD:g} rad margin included)")
        return "range", (f"qd of {name} is {x[k]:.6g} rad/s, beyond its limit of "
                         f"{self.system.robot.velocity_limit_rad_s[k - n]:g} rad/s by more than the "
                         f"{VELOCITY_LIMIT_MARGIN:.0%} margin")

    def kinematics(self, q, qd) -> kinematics.Kinematics:
        self.d.qpos[self.meta.joint_qpos_adr] = q
        self.d.qvel[self.meta.joint_dof_adr] = qd
        return kinematics.from_mujoco(self.m, self.d, self.meta)

    def failsafe(self) -> policies.PolicyOutput:
        """Every pad at level 0, no estimates: the answer to input that cannot be used."""
        return policies.PolicyOutput(np.zeros(self.meta.n_pads, np.int32), self._nan, self._nan, self._nan)

    def update(self, q, qd, stamp_s: float | None = None, now_s: float | None = None) -> policies.PolicyOutput:
        """Levels for one joint-state message. Malformed (not n joint values each), non-finite,
        impossible (``state_fault``) or stale input -> all level 0; never raises on its values."""
        try:
            q, qd = np.asarray(q, np.float64).ravel(), np.asarray(qd, np.float64).ravel()
        except (TypeError, ValueError, OverflowError):  # not numbers at all
            return self.failsafe()
        stale = False
        if stamp_s is not None:
            now_s = time.monotonic() if now_s is None else now_s
            stale = not math.isfinite(stamp_s) or now_s - stamp_s > self.max_age_s
        n = self.n_joints
        if q.shape != (n,) or qd.shape != (n,) or self.state_fault(np.concatenate([q, qd])) is not None:
            return self.failsafe()
        return self.update_valid(q, qd, stale)

    def update_valid(self, q: np.ndarray, qd: np.ndarray, stale: bool = False) -> policies.PolicyOutput:
        """``update`` for n joint angles and velocities (arrays or float sequences) already checked
        (``state_fault``): the policy's numpy twin, else the jitted batch function. Same levels as
        ``policies.thresholds``."""
        live = self._live
        if live is None:
            return self._update_jitted(q, qd, stale)
        pads = self.pads.update(q, qd)
        out = live(pads, self.live_params)
        # as policies.evaluate: non-finite pad velocity or stale input -> level 0 in every policy
        speed = pads.speed_m_s
        if stale or not math.isfinite(sum(speed.tolist())):
            levels = np.where(np.isfinite(speed) & (not stale), out.levels, 0).astype(np.int32)
            out = policies.PolicyOutput(levels, out.force_n, out.effective_mass_kg, out.speed_m_s)
        return out

    def _update_jitted(self, q: np.ndarray, qd: np.ndarray, stale: bool) -> policies.PolicyOutput:
        """``policies.thresholds`` (jitted, float32) on MuJoCo C kinematics of this state."""
        m, d, meta = self.m, self.d, self.meta
        d.qpos[meta.joint_qpos_adr] = q
        d.qvel[meta.joint_dof_adr] = qd
        kinematics.fill_from_mujoco(m, d, meta, self._kin, 0, chains=self._chains, scratch=self._scratch)
        out = self._step(self._kin_row, self.params, np.asarray(stale))
        return jax.tree_util.tree_map(np.asarray, out)

    def table(self, q, qd) -> list[dict]:
        out = self.update(q, qd)
        none = lambda v: None if not np.isfinite(v) else float(v)
        parts = D.BODY_PARTS  # ModelMeta.pad_body_part's indices
        return [
            dict(pad=i, body_part=parts[self.meta.pad_body_part[i]], speed_m_s=none(out.speed_m_s[i]),
                 effective_mass_kg=none(out.effective_mass_kg[i]), force_n=none(out.force_n[i]),
                 level=int(out.levels[i]))
            for i in range(self.meta.n_pads)
        ]
