"""Rollout parameter tables: a pandas frame (one row per rollout) <-> batched ``RolloutParams``.

Every sweepable quantity is a column; validation happens here, before anything compiles.
"""
from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pandas as pd

import skinjax.system
from skinjax import contacts, defaults as D, iso, policies
from skinjax.errors import InputError
from skinjax.rollout.types import (
    CONTACT_TYPES,
    REACTIONS,
    SKIN_MODELS,
    ContactType,
    HumanParams,
    Reaction,
    ReactionParams,
    RolloutParams,
    SimConfig,
    SkinParams,
    TaskParams,
)
from skinjax.system import System

_DEFAULT_SYSTEM = skinjax.system.of()  # the default System (the UR10e's task): its scenarios are the columns' own
DEFAULTS = dict(
    # scenario: the default System's (``default_scenario``: a row's System gives its own)
    policy="uniform", reaction="stop", scenario=_DEFAULT_SYSTEM.default_scenario, v_max_m_s=D.V_MAX_M_S,
    human_mass_kg=D.HUMAN_MASS_KG,
    stiffness_n_m=D.STIFFNESS_N_M, pad_stiffness_n_m=D.PAD_STIFFNESS_N_M, force_limit_n=D.FORCE_LIMIT_N,
    region_force_limit_n=D.FORCE_LIMIT_N, level0=D.LEVEL_FRACTIONS[0], level1=D.LEVEL_FRACTIONS[1],
    level2=D.LEVEL_FRACTIONS[2], upper_arm_level=D.BODY_PART_LEVELS[0], lower_arm_level=D.BODY_PART_LEVELS[1],
    hand_level=D.BODY_PART_LEVELS[2], pressure_range_n=D.PRESSURE_RANGE_N, pressure_tau_s=D.PRESSURE_TAU_S,
    noise_std=D.NOISE_STD, trigger_progress=D.TRIGGER_PROGRESS, trigger_jitter=D.TRIGGER_JITTER,
    obstacle_lifetime_s=float("nan"), trigger_delay_s=float("nan"), seed=0, region="", skin_model="force",
    contact_type=D.CONTACT_TYPE, spawn_pad=-1, approach_deg=0.0, upper_arm_force_limit_n=float("nan"),
    lower_arm_force_limit_n=float("nan"), hand_force_limit_n=float("nan"),
)
# the ISO policies' F_lim per robot part (BODY_PARTS order): NaN takes the row's force_limit_n
PART_FORCE_LIMITS = ("upper_arm_force_limit_n", "lower_arm_force_limit_n", "hand_force_limit_n")
# coverage columns added after runs were committed: left out of a run's frame (and so its hash and its
# rows) where every row has the default, so a run made before them resumes as it was (runner.prepare)
AT_DEFAULT_OMITTED = ("spawn_pad", "approach_deg", *PART_FORCE_LIMITS)
APPROACH_LIMIT_DEG = 60.0  # beyond it the pad can pass the body part by (its gap at the spawn, §3)
SCENARIOS = _DEFAULT_SYSTEM.scenarios  # the default System's (the UR10e's task); ``System.scenarios`` in general


def parse_scenario(text: str, system: System | None = None) -> tuple[int, int]:
    """'+y:hand' -> (task phase, body part index) of ``system`` (None: the default); 'none' -> (-1, -1)."""
    return skinjax.system.of(system).parse_scenario(text)


def _skin_model_id(name: str) -> int:
    key = str(name).lower()
    if key not in SKIN_MODELS:
        raise InputError("skin_model", f"unknown {name!r}; choose one of {', '.join(SKIN_MODELS)}")
    return SKIN_MODELS.index(key)


def _reaction_id(name: str) -> int:
    key = str(name).lower()
    if key not in REACTIONS:
        raise InputError("reaction", f"unknown {name!r}; choose one of {', '.join(REACTIONS)}")
    return REACTIONS.index(key)


def _contact_type_id(name: str) -> int:
    return int(contacts.get(str(name)).id)


def _numeric(df: pd.DataFrame, col: str) -> np.ndarray:
    try:
        v = pd.to_numeric(df[col]).to_numpy(np.float64)
    except (ValueError, TypeError):
        raise InputError(col, "must be a number") from None
    return v


def _check(col, v, *, positive=False, nonneg=False, finite=True, lo=None, hi=None):
    if finite and not np.all(np.isfinite(v)):
        raise InputError(col, "must be finite (got NaN or inf)")
    if positive and np.any(v <= 0):
        raise InputError(col, f"must be > 0 (got {v[v <= 0][0]:g})")
    if nonneg and np.any(v < 0):
        raise InputError(col, f"must be >= 0 (got {v[v < 0][0]:g})")
    if lo is not None and np.any(v < lo):
        raise InputError(col, f"must be >= {lo} (got {v[v < lo][0]:g})")
    if hi is not None and np.any(v > hi):
        raise InputError(col, f"must be <= {hi} (got {v[v > hi][0]:g})")


@dataclasses.dataclass(frozen=True)
class Column:
    """One parameter column: its unit, valid range and meaning (``skinjax params`` lists them)."""

    name: str
    unit: str
    doc: str
    positive: bool = False  # > 0
    nonneg: bool = False  # >= 0
    lo: float | None = None
    hi: float | None = None
    finite: bool = True
    choices: tuple[str, ...] | None = None  # text columns

    @property
    def default(self):
        return DEFAULTS.get(self.name, 0)

    def valid_range(self) -> str:
        if self.choices is not None:
            return " | ".join(self.choices)
        lo = "(0" if self.positive else "[0" if self.nonneg else f"[{self.lo:.10g}" if self.lo is not None else "(-inf"
        hi = f"{self.hi:.10g}]" if self.hi is not None else "inf)"
        return f"{lo}, {hi}"

    def check(self, v: np.ndarray) -> None:
        _check(self.name, v, positive=self.positive, nonneg=self.nonneg, finite=self.finite, lo=self.lo, hi=self.hi)


def _columns(scenarios: tuple[str, ...] = SCENARIOS) -> dict[str, Column]:
    regions = ("",) + tuple(iso.BODY_REGIONS)
    C = Column
    cols = (
        # the live registry's names, not a copy: a policy registered after import is a choice too
        C("policy", "", "threshold policy (docs/method.md §5)", choices=policies.POLICIES),
        C("reaction", "", "what the robot does when a pad fires (§6); decide: stop only if the policy's force "
          "estimate reaches force_limit_n (§15.4)", choices=REACTIONS),
        C("scenario", "", "task phase (a segment of the task) and body part of the contact, or none (§3)",
          choices=tuple(scenarios) + ("none",)),
        C("region", "", "ISO/TS 15066 body region: sets k, m_H and the contact type's limit together (§8); "
          "empty = none", choices=regions),
        C("contact_type", "", "how the body part meets the robot (§3): " + "; ".join(
            f"{c.name}: {c.doc}" for c in contacts.CONTACTS.values()), choices=CONTACT_TYPES),
        C("v_max_m_s", "m/s", "TCP speed of the task (§2)", positive=True, hi=D.V_MAX_LIMIT_M_S),
        C("human_mass_kg", "kg", "mass of the body part, m_H (§1)", positive=True, hi=D.HUMAN_MASS_LIMIT_KG),
        C("stiffness_n_m", "N/m", "tissue spring of the body part, k (§1)", positive=True, hi=D.STIFFNESS_LIMIT_N_M),
        C("pad_stiffness_n_m", "N/m", "the pad's compliance, in series with the tissue (§1)", positive=True,
          hi=D.STIFFNESS_LIMIT_N_M),
        C("force_limit_n", "N", "F_lim of the ISO policies (§5)", positive=True, hi=D.FORCE_LIMIT_LIMIT_N),
        *(C(f"{part}_force_limit_n", "N", f"F_lim of the ISO policies for the {part.replace('_', ' ')}'s pads (their "
            "levels' boundaries F_lim and F_lim / 2); NaN: force_limit_n (§5, §16.2)", positive=True,
            hi=D.FORCE_LIMIT_LIMIT_N, finite=False) for part in ("upper_arm", "lower_arm", "hand")),
        C("region_force_limit_n", "N", "the limit exceeded_limit compares the peak force with (§7)", nonneg=True,
          hi=D.FORCE_LIMIT_LIMIT_N),
        C("level0", "", "threshold of level 0 as a fraction of the pressure range (§4)", lo=0.0, hi=1.0),
        C("level1", "", "threshold of level 1, fraction (§4)", lo=0.0, hi=1.0),
        C("level2", "", "threshold of level 2, fraction (§4)", lo=0.0, hi=1.0),
        C("upper_arm_level", "", "BODY_PARTS level of the upper-arm pads: 0, 1 or 2 (§5)", lo=0, hi=2),
        C("lower_arm_level", "", "BODY_PARTS level of the lower-arm pads (§5)", lo=0, hi=2),
        C("hand_level", "", "BODY_PARTS level of the hand pads (§5)", lo=0, hi=2),
        C("skin_model", "", "force: ours (§4); distance: the authors' simulated skin and z-score detector (§4.6)",
          choices=SKIN_MODELS),
        C("pressure_range_n", "N", "force at which a pad's signal saturates (§4)", positive=True,
          hi=D.PRESSURE_RANGE_LIMIT_N),
        C("pressure_tau_s", "s", "pneumatic lag of the pad (§4)", positive=True, hi=10.0),
        C("noise_std", "", "pad noise, fraction of the range (§4)", nonneg=True, hi=1.0),
        C("trigger_progress", "", "fraction of the phase where the body part appears (§3)", lo=0.0, hi=1.0),
        C("trigger_jitter", "", "seeded +- jitter of that fraction (§3)", lo=0.0, hi=0.5),
        C("spawn_pad", "", "the pad of the scenario's robot part the body part appears in front of, by its index "
          "among that part's pads in model order (0 first); -1: the paper's rule; a spec's \"each\": every pad "
          "(§3, §16.1)", lo=-1, hi=63),
        C("approach_deg", "deg", "angle between the line from that pad to the body part and the pad's motion, "
          "tilted towards the pad's outward normal; 0: head-on (§3, §16.1)", nonneg=True, hi=APPROACH_LIMIT_DEG),
        C("trigger_delay_s", "s", "paper-compat: the body part appears this long after its phase began; NaN ="
          " trigger_progress x the phase's length / v_max_m_s (§3)", nonneg=True, hi=D.MAX_TIME_LIMIT_S, finite=False),
        C("obstacle_lifetime_s", "s",
          "longest stay of the body part; NaN = 1 s for STOP and DECIDE, forever for AVOID (§3)",
          positive=True, hi=D.MAX_TIME_LIMIT_S, finite=False),
        C("seed", "", "noise and trigger seed", nonneg=True, hi=2**31 - 1),
        C("rep", "", "repetition index (mixed into the seed)", nonneg=True, hi=2**31 - 1),
    )
    return {c.name: c for c in cols}


def grid(**columns) -> pd.DataFrame:
    """Cartesian product of the given column values (scalars or lists), defaults filled in."""
    keys = list(columns)
    unknown = [k for k in keys if k not in DEFAULTS and k != "rep"]
    if unknown:
        raise InputError(unknown[0], "unknown parameter")
    vals = [list(v) if isinstance(v, (list, tuple, range, np.ndarray, pd.Series)) else [v] for v in columns.values()]
    idx = pd.MultiIndex.from_product(vals, names=keys) if keys else None
    df = idx.to_frame(index=False) if idx is not None else pd.DataFrame([{}])
    return with_defaults(df)


def default_scenario(system: System | SimConfig | None = None) -> str:
    """The scenario of a row that names none: ``system``'s (``System.default_scenario``)."""
    return skinjax.system.of(system).default_scenario


def with_defaults(df: pd.DataFrame, system: System | SimConfig | None = None) -> pd.DataFrame:
    df = df.copy()
    for k, v in DEFAULTS.items():
        if k not in df:
            df[k] = default_scenario(system) if k == "scenario" else v
    if "rep" not in df:
        df["rep"] = 0
    return df


# the columns a row's ISO/TS 15066 body region sets, together from its Annex A row (docs/method.md §8)
REGION_SET = ("stiffness_n_m", "human_mass_kg", "force_limit_n", "region_force_limit_n")


def apply_regions(df: pd.DataFrame) -> pd.DataFrame:
    """Rows naming an ISO/TS 15066 body region take its Annex A row together (docs/method.md §8):
    k, m_H, and the limit of the row's contact type (``contacts.Contact.limit``) as both the limit
    it is judged against and its ISO policies' F_lim, as a risk assessment that found that hazard
    would set them. The one place a region is applied (``skinjax simulate``, sweeps, ``table``)."""
    df = df.copy()
    for name in pd.unique(df["region"]):
        if isinstance(name, str) and name:
            r = iso.body_region(name)
            sel = (df["region"] == name).to_numpy()
            types = df.loc[sel, "contact_type"].astype(str)
            lim = np.empty(int(sel.sum()))
            for t in pd.unique(types):
                c = contacts.get(t)
                if c.limit_n(r) <= 0:  # the face and skull allow no transient contact (limit 0 N)
                    ok = " or ".join(repr(o.name) for o in contacts.CONTACTS.values() if o.limit_n(r) > 0)
                    raise InputError("region", f"{name!r} allows no {c.name} contact (limit 0 N); "
                                               f"use contact_type = {ok} there")
                lim[(types == t).to_numpy()] = c.limit_n(r)
            df.loc[sel, "stiffness_n_m"] = r.stiffness_n_m
            df.loc[sel, "human_mass_kg"] = r.mass_kg
            df.loc[sel, "region_force_limit_n"] = lim
            df.loc[sel, "force_limit_n"] = lim
    return df


def _per_value(col: pd.Series, fn) -> np.ndarray:
    """``fn`` applied once per distinct value of a text column, broadcast to the rows."""
    codes, uniq = pd.factorize(col.astype(str))
    return np.asarray([fn(u) for u in uniq])[codes]


def to_params(df: pd.DataFrame, system: System | None = None) -> RolloutParams:
    """Validate a parameter frame and turn it into batched ``RolloutParams`` (numpy arrays) for the
    rollouts of ``system`` (a ``System`` or a ``SimConfig``; None: the default), whose task and robot
    name the scenarios."""
    return _params_of(table(df, system), system)


@dataclasses.dataclass(frozen=True)
class Validated:
    """A parameter frame as it runs (``table``, index 0..n-1) and its batched ``RolloutParams``,
    checked once (``validate``): a sweep carries it from its spec to its chunks (``rows``)."""

    frame: pd.DataFrame
    params: RolloutParams

    def __len__(self) -> int:
        return len(self.frame)

    def rows(self, start: int, stop: int) -> Validated:
        """Rows ``start:stop``; every parameter is per row, so they are what those rows validate to."""
        return Validated(self.frame.iloc[start:stop], jax.tree_util.tree_map(lambda x: x[start:stop], self.params))


def validate(df: pd.DataFrame, system: System | None = None) -> Validated:
    """``table`` and ``to_params`` of a frame at once. The frame leaves out the columns of
    ``AT_DEFAULT_OMITTED`` that hold their default in every row: a run that does not use them has the
    frame, hash and rows it had before they existed (their values reach the rollouts through the
    params, made before)."""
    frame = table(df, system).reset_index(drop=True)
    params = _params_of(frame, system)
    def at_default(c):
        v, d = pd.to_numeric(frame[c], errors="coerce").to_numpy(np.float64), DEFAULTS[c]
        return bool(np.all(np.isnan(v)) if np.isnan(d) else np.all(v == d))

    drop = [c for c in AT_DEFAULT_OMITTED if at_default(c)]
    return Validated(frame.drop(columns=drop), params)


def _params_of(df: pd.DataFrame, system: System | None) -> RolloutParams:
    """``to_params`` of a ``table`` (defaults and regions applied)."""
    system = skinjax.system.of(system)
    n = len(df)
    if n == 0:
        raise InputError("rollouts", "no rollouts to run")
    pol = _per_value(df["policy"], policies.policy_id).astype(np.int32)
    rea = _per_value(df["reaction"], _reaction_id).astype(np.int32)
    skin_model = _per_value(df["skin_model"], _skin_model_id).astype(np.int32)
    sc = _per_value(df["scenario"], system.parse_scenario).astype(np.int32).reshape(n, 2)
    ct = _per_value(df["contact_type"], _contact_type_id).astype(np.int32)
    if np.any((ct == ContactType.QUASI_STATIC) & (sc[:, 0] < 0)):
        raise InputError("contact_type", "quasi_static needs a scenario with a body part to clamp (got 'none')")
    text_cols = ("policy", "reaction", "scenario", "region", "skin_model", "contact_type")
    num = {c: _numeric(df, c) for c in [*DEFAULTS, "rep"] if c not in text_cols}
    delay = num["trigger_delay_s"]
    if np.any(delay[~np.isnan(delay)] < 0) or np.any(np.isinf(delay)):
        raise InputError("trigger_delay_s", "must be finite and >= 0 (or NaN for the default)")
    for c in num:
        if COLUMNS[c].finite:
            COLUMNS[c].check(num[c])
        else:  # NaN asks for the default (docs/method.md §3); every given value has the column's range
            dataclasses.replace(COLUMNS[c], finite=True).check(num[c][~np.isnan(num[c])])
    fr = np.stack([num["level0"], num["level1"], num["level2"]], axis=1)
    if np.any(np.diff(fr, axis=1) <= 0):
        raise InputError("level_fractions", "threshold fractions must increase: level0 < level1 < level2")
    bpl = np.stack([num["upper_arm_level"], num["lower_arm_level"], num["hand_level"]], axis=1)
    for c in ("upper_arm_level", "lower_arm_level", "hand_level"):
        if not np.all(np.isin(num[c], (0, 1, 2))):
            raise InputError(c, "must be 0, 1 or 2")
    force_limit = pad_force_limits(num["force_limit_n"], np.stack([num[c] for c in PART_FORCE_LIMITS], axis=1),
                                   system.meta.pad_body_part)
    spawn = num["spawn_pad"]
    if np.any(spawn != np.round(spawn)):
        raise InputError("spawn_pad", f"must be an integer (got {spawn[spawn != np.round(spawn)][0]:g})")
    spawn_pad = spawn_pads(spawn.astype(np.int64), sc[:, 1], system)
    seed = num["seed"]
    life = num["obstacle_lifetime_s"]
    life = np.where(np.isnan(life), np.where(rea != Reaction.AVOID, D.STOP_OBSTACLE_LIFETIME_S, np.inf), life)
    if np.any(life <= 0):
        raise InputError("obstacle_lifetime_s", "must be > 0")
    # seeded jitter of the trigger point, so repetitions differ as in the paper
    pairs, inv = np.unique(np.stack([seed, num["rep"]], axis=1).astype(np.int64), axis=0, return_inverse=True)
    jitter = np.array([np.random.default_rng([int(s), int(r)]).uniform(-1, 1) for s, r in pairs])[inv.reshape(-1)]
    trig = np.clip(num["trigger_progress"] + num["trigger_jitter"] * jitter, 0.02, 0.95)
    # the authors' delays (their data/configs) are unpublished: by default the time the phase's
    # trigger_progress point is reached at the task speed, unjittered (docs/method.md §3)
    k = np.clip(sc[:, 0], 0, system.task.n_phases - 1)
    seg_m, seg_speed = system.nominal_lengths_m()[k], system.task_arrays["speed"].astype(np.float64)[k]
    delay = np.where(np.isnan(delay), num["trigger_progress"] * seg_m / (num["v_max_m_s"] * seg_speed), delay)
    f = lambda x: np.asarray(x, np.float32)
    seed = (seed.astype(np.uint64) * 1_000_003 + num["rep"].astype(np.uint64)).astype(np.uint32)
    return RolloutParams(
        policy_id=pol,
        policy=policies.PolicyParams(human_mass_kg=f(num["human_mass_kg"]), stiffness_n_m=f(num["stiffness_n_m"]),
                                     force_limit_n=f(force_limit), body_part_levels=bpl.astype(np.int32)),
        task=TaskParams(v_max_m_s=f(num["v_max_m_s"])),
        human=HumanParams(phase=sc[:, 0], body_part=sc[:, 1], mass_kg=f(num["human_mass_kg"]),
                          stiffness_n_m=f(num["stiffness_n_m"]), pad_stiffness_n_m=f(num["pad_stiffness_n_m"]),
                          trigger_progress=f(trig), trigger_delay_s=f(delay), lifetime_s=f(life),
                          force_limit_n=f(num["region_force_limit_n"]), contact_type=ct,
                          spawn_pad=spawn_pad.astype(np.int32), approach_rad=f(np.deg2rad(num["approach_deg"]))),
        skin=SkinParams(level_fractions=f(fr), pressure_range_n=f(num["pressure_range_n"]),
                        pressure_tau_s=f(num["pressure_tau_s"]), noise_std=f(num["noise_std"]), seed=seed,
                        model=skin_model),
        reaction=ReactionParams(kind=rea),
    )


def pad_force_limits(force_limit_n, parts_n, pad_body_part) -> np.ndarray:
    """The ISO policies' F_lim as ``PolicyParams.force_limit_n`` takes it: ``force_limit_n`` (...,) as it
    is where no part has its own (``parts_n`` (..., 3), BODY_PARTS order, all NaN), else (..., P), each
    pad its part's limit, NaN taking ``force_limit_n``. The batch path and the live estimator share it."""
    fl, parts = np.asarray(force_limit_n, np.float64), np.asarray(parts_n, np.float64)
    if np.isnan(parts).all():
        return fl
    return np.where(np.isnan(parts), fl[..., None], parts)[..., np.asarray(pad_body_part)]


def spawn_pads(index: np.ndarray, part: np.ndarray, system: System) -> np.ndarray:
    """Each row's ``spawn_pad`` (an index among its scenario's part's pads, -1 the rule) as a model pad
    index (-1 the rule); an index the part has no pad for is refused, naming the part's count."""
    out = np.full(index.shape, -1, np.int64)
    forced = index >= 0
    if not forced.any():
        return out
    if np.any(forced & (part < 0)):
        raise InputError("spawn_pad", "a scenario 'none' has no pad to appear in front of; leave spawn_pad at -1")
    for b in np.unique(part[forced]):
        pads = system.pads_of_part(int(b))
        sel = forced & (part == b)
        bad = index[sel] >= len(pads)
        if bad.any():
            n = len(pads)
            raise InputError("spawn_pad", f"{int(index[sel][bad][0])} is beyond the {n} pad{'s' if n != 1 else ''} "
                                          f"of the {D.BODY_PARTS[b]} (0-{n - 1})")
        out[sel] = pads[index[sel]]
    return out


COLUMNS = _columns()


def columns(system: System | SimConfig | None = None) -> dict[str, Column]:
    """Every parameter column of ``system``'s rollouts: ``COLUMNS``, the scenarios its task's and robot's."""
    system = skinjax.system.of(system)
    return COLUMNS if system.scenarios == SCENARIOS else _columns(system.scenarios)


def table(df: pd.DataFrame, system: System | SimConfig | None = None) -> pd.DataFrame:
    """The validated parameter frame as it will run (defaults, ``system``'s, and regions applied)."""
    return apply_regions(with_defaults(df, system))
