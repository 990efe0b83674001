"""Sweep specs: a TOML file -> a validated parameter frame (one row per rollout).

    name = "speed-vs-region"
    reps = 3                                   # repetitions of every row (seeded, §3)
    [axes]                                     # any column of ``skinjax params``
    policy = ["uniform", "effective_mass"]     # a list: every value
    reaction = "all"                           # "all": every choice of a text column
    v_max_m_s = {start = 0.1, stop = 1.0, num = 10}            # linear range
    stiffness_n_m = {start = 1e4, stop = 1.5e5, num = 5, scale = "log"}
    region = ["hand_fingers", "lower_arm_wrist"]   # sets k, m_H and the limits together (Annex A)
    [fixed]                                    # one value for every row
    noise_std = 0.02
    [sample]                                   # optional: sample the ranges instead of a grid
    method = "sobol"                           # or "lhs"
    n = 256                                    # points; each is crossed with every list value
    seed = 0
    [coverage]                                 # optional: the contacts every setting is judged over
    scenario = "all"                           # every task phase x robot part
    spawn_pad = "each"                         # every pad of the scenario's part
    trigger_progress = [0.25, 0.75]            # early and late in the phase
    approach_deg = [0.0, 30.0]                 # head-on and oblique
    [sim]                                      # static settings (SimConfig)
    max_time_s = 20

Without ``[sample]`` the frame is the full grid over all axes. With it, the range axes are drawn
as one seeded quasi-random design of ``n`` points (``scipy.stats.qmc``) and crossed with the list
axes, so every policy (say) sees the same speeds. ``[coverage]`` crosses every setting (a grid point
or a sampled point) with one fixed contact set, its columns the fastest: the same rows and seeds in
every setting (a contact's seed is its place in the set), so settings differ by their parameters
only and each verdict rests on the whole set (docs/method.md §16.1). Everything is checked here, before anything
compiles; a problem raises ``InputError`` naming the field. ``parse_plan`` checks the spec and
counts its rows from the axes' sizes (a ``Plan``; nothing is made per row, which is all
``--dry-run`` needs), ``build`` makes and validates the frame, within ``MAX_ROWS``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import pathlib

import numpy as np
import pandas as pd

from skinjax import _toml, params as P, system as _system
from skinjax.errors import InputError
from skinjax.rollout import SimConfig
from skinjax.rollout.types import RolloutParams

TOP_KEYS = {"name", "reps", "axes", "fixed", "sample", "sim", "chunk_size", "coverage"}
# the disturbance columns: where and how the body part meets the robot, not what a user chooses;
# a [coverage] table takes these (optimize's too), and a setting is everything else that varies
COVERAGE = ("scenario", "spawn_pad", "approach_deg", "trigger_progress", "trigger_jitter", "trigger_delay_s", "seed")
MIN_CONTACTS = 30  # fewer contacts a setting than this: ``--dry-run`` warns (the best 95 % bound is > 9.5 %)
SAMPLE_METHODS = ("lhs", "sobol")
# The row limit: what one run holds in memory (docs/method.md §16). A run holds its frame (254 bytes
# a row built, pandas' deep size) and its params (108), hashes and writes its grid (``runner.prepare``),
# then holds its result rows (363 bytes a row) and reads them all again to write ``rollouts.parquet``
# (``sweep.finish``). Measured over a whole `skinjax sweep` (MuJoCo C backend, the physics replaced
# by a copy of a real result row; pandas 3.1, pyarrow 26): peak RSS growth 768 MiB at 0.5 M rows,
# 2,707 MiB at 2 M, 5,235 MiB at 4 M (1,611, 1,419, 1,372 bytes a row; 1,325-1,355 between them).
# Within a stated budget of 16 GiB, what the 24 GiB development machine holds beside the rest: 11 M
# rows. A larger study is split into specs.
RUN_BYTES_PER_ROW = 1_450
MEMORY_BUDGET_BYTES = 16 * 2**30
MAX_ROWS = MEMORY_BUDGET_BYTES // RUN_BYTES_PER_ROW // 1_000_000 * 1_000_000  # 11,000,000
# ``--dry-run`` builds no more rows than this to check a spec's values (``check``)
PROBE_ROWS = 20_000


def text_hash(text: str) -> str:
    """A spec's hash: that of its TOML text."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Spec:
    """A parsed sweep. ``frame`` is the parameter frame as it runs and ``params`` its batched
    ``RolloutParams``, both validated once here (``params.validate``); ``text`` the TOML it came from."""

    name: str
    frame: pd.DataFrame
    cfg: SimConfig
    chunk_size: int
    text: str
    params: RolloutParams | None = dataclasses.field(default=None, repr=False, compare=False)
    plan: Plan | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def hash(self) -> str:
        return text_hash(self.text)

    @property
    def system(self) -> _system.System:
        """The ``System`` it simulates: its plan's, built once (``parse_plan``)."""
        return self.plan.system if self.plan is not None else _system.build(self.cfg)

    @property
    def validated(self) -> P.Validated:
        """The frame and its params, for ``runner.prepare`` (nothing checked again)."""
        return P.Validated(self.frame, self.params) if self.params is not None else P.validate(self.frame, self.system)


@dataclasses.dataclass(frozen=True)
class GridRange:
    """A range axis of a grid: ``num`` values from ``start`` to ``stop``, linear or log, made only
    when the frame is built (``values``); counted, probed and averaged over without them."""

    start: float
    stop: float
    num: int
    scale: str

    def __len__(self) -> int:
        return self.num

    def values(self) -> np.ndarray:
        a, b = self.start, self.stop
        return np.geomspace(a, b, self.num) if self.scale == "log" else np.linspace(a, b, self.num)

    def at(self, i: np.ndarray) -> np.ndarray:
        """The values at indices ``i`` (as ``values()[i]``, to rounding; the ends exact)."""
        i = np.asarray(i, np.float64)
        t = i / (self.num - 1) if self.num > 1 else np.zeros_like(i)
        a, b = self.start, self.stop
        v = np.exp(np.log(a) + t * (np.log(b) - np.log(a))) if self.scale == "log" else a + t * (b - a)
        return np.where(i == 0, a, np.where(i == self.num - 1, b, v))


def _range(field: str, r: dict) -> tuple[np.ndarray, str]:
    unknown = set(r) - {"start", "stop", "num", "scale"}
    if unknown:
        raise InputError(f"{field}.{sorted(unknown)[0]}", "unknown key; a range has start, stop, num, scale")
    for k in ("start", "stop"):
        if k not in r:
            raise InputError(field, f"a range needs {k}")
        if not isinstance(r[k], (int, float)) or isinstance(r[k], bool) or not np.isfinite(r[k]):
            raise InputError(f"{field}.{k}", f"must be a finite number (got {r[k]!r})")
    scale = r.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise InputError(f"{field}.scale", f"must be linear or log (got {scale!r})")
    if scale == "log" and (r["start"] <= 0 or r["stop"] <= 0):
        raise InputError(field, "a log range needs start and stop > 0")
    if r["stop"] < r["start"]:
        raise InputError(field, f"empty range: stop {r['stop']:g} < start {r['start']:g}")
    return np.asarray([r["start"], r["stop"]], float), scale


def _grid_range(field: str, r: dict) -> GridRange:
    (a, b), scale = _range(field, r)
    num = r.get("num")
    # refused before anything is allocated: a grid axis of more values than a run holds rows
    if not isinstance(num, int) or isinstance(num, bool) or num < 1:
        raise InputError(f"{field}.num", f"must be an integer >= 1 (got {num!r}); ranges need num without [sample]")
    if num > MAX_ROWS:
        raise InputError(f"{field}.num", f"{num} values is more than the {MAX_ROWS} rows one run holds in memory "
                                         "(docs/method.md §16); split the sweep")
    if num > 1 and a == b:
        raise InputError(field, "empty range: start == stop with num > 1")
    return GridRange(float(a), float(b), num, scale)


def _list_values(field: str, v, columns=None) -> list:
    col = (columns or P.COLUMNS)[field]
    if v == "all" and col.choices is not None:
        return [c for c in col.choices if c not in ("", "none")]
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise InputError(field, "empty list")
    for x in vals:
        if col.choices is not None:
            if not isinstance(x, str) or x not in col.choices:
                raise InputError(field, f"unknown {x!r}; choose from {', '.join(c for c in col.choices if c)}")
        elif not isinstance(x, (int, float)) or isinstance(x, bool):
            raise InputError(field, f"must be a number (got {x!r})")
    return vals


def _sample_plan(axes: dict[str, dict], sample: dict) -> tuple[tuple[str, int, int], dict[str, tuple]]:
    """``[sample]`` checked: ((method, n, seed), {field: (start, stop, scale)}); nothing drawn."""
    unknown = set(sample) - {"method", "n", "seed"}
    if unknown:
        raise InputError(f"sample.{sorted(unknown)[0]}", "unknown key; [sample] has method, n, seed")
    method = sample.get("method", "sobol")
    if method not in SAMPLE_METHODS:
        raise InputError("sample.method", f"unknown {method!r}; choose {' or '.join(SAMPLE_METHODS)}")
    n = sample.get("n")  # at most MAX_ROWS: ``check_rows``, after a dry run has counted it
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise InputError("sample.n", f"must be an integer >= 1 (got {n!r})")
    seed = sample.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("sample.seed", f"must be an integer >= 0 (got {seed!r})")
    if not axes:
        raise InputError("sample", "no range axis to sample ([axes] values given as {start, stop})")
    ranges = {}
    for field, r in axes.items():
        (a, b), scale = _range(field, r)
        ranges[field] = (float(a), float(b), scale)
    return (method, n, seed), ranges


def _draw(sample: tuple[str, int, int], ranges: dict[str, tuple], n: int | None = None) -> dict[str, np.ndarray]:
    """The seeded design's first ``n`` points (default: all of them), one array per sampled axis."""
    from scipy.stats import qmc

    method, n_all, seed = sample
    d = len(ranges)
    eng = qmc.Sobol(d, scramble=True, seed=seed) if method == "sobol" else qmc.LatinHypercube(d, seed=seed)
    u = eng.random(n_all if n is None else min(n, n_all))
    cols = {}
    for j, (field, (a, b, scale)) in enumerate(ranges.items()):
        if scale == "log":
            cols[field] = np.exp(np.log(a) + u[:, j] * (np.log(b) - np.log(a)))
        else:
            cols[field] = a + u[:, j] * (b - a)
    return cols


def files_from(sim: dict, base_dir: pathlib.Path | None) -> dict:
    """``[sim]`` with a robot or task given as a relative FILE.toml made absolute from ``base_dir``
    (the spec's or setting file's directory): workers and resumes run from anywhere."""
    sim = dict(sim)
    for k in ("robot", "task"):
        v = sim.get(k)
        if isinstance(v, str) and v.endswith(".toml") and base_dir is not None and not pathlib.Path(v).is_absolute():
            sim[k] = str((base_dir / v).resolve())
    return sim


def sim_config(sim: dict, base_dir: pathlib.Path | None) -> SimConfig:
    """``[sim]`` -> ``SimConfig``; a robot or task given as a file is relative to ``base_dir`` (the
    spec's directory); a refused field is named ``sim.FIELD``."""
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    for k in sim:
        if k not in fields:
            raise InputError(f"sim.{k}", f"unknown setting; choose from {', '.join(sorted(fields))}")
    try:
        return SimConfig(**files_from(sim, base_dir))
    except InputError as e:
        raise InputError(f"sim.{e.field}", e.reason) from None


@dataclasses.dataclass(frozen=True)
class Plan:
    """A spec checked but not built: its axes, sample and fixed values, from which ``n_rows`` is
    counted (no row is made), ``--dry-run`` describes, estimates and probes it, and ``build``
    makes the frame. ``axes``: the crossed axes in frame order (a list of values or a
    ``GridRange``); ``sampled``: the ranges drawn as one design (field -> (start, stop, scale)) of
    ``sample`` = (method, n, seed)."""

    name: str
    cfg: SimConfig
    chunk_size: int
    text: str
    reps: int
    axes: dict
    sampled: dict
    sample: tuple | None
    fixed: dict
    columns: dict = dataclasses.field(repr=False, compare=False, default=None)
    each_pad: bool = False  # ``spawn_pad = "each"``: every row once per pad of its scenario's part
    coverage: tuple[str, ...] | None = None  # the [coverage] table's axes, the last (fastest); None: no table
    # the System of ``cfg``, built once by ``parse_plan``: the plan's checks, estimates and run read it
    system: _system.System = dataclasses.field(repr=False, compare=False, default=None)

    @property
    def scenarios(self) -> list[str]:
        """The scenarios the rows take, in axis order: the axis's, else the fixed or default one."""
        return list(self.axes.get("scenario") or [self.fixed.get("scenario", P.default_scenario(self.system))])

    def pads_per_scenario(self) -> dict[str, int]:
        """With ``each_pad``: each scenario of the plan -> the pads of its robot part (``System``)."""
        system = self.system
        return {s: len(system.pads_of_part(system.parse_scenario(s)[1])) for s in dict.fromkeys(self.scenarios)}

    @property
    def hash(self) -> str:
        return text_hash(self.text)

    @property
    def n_points(self) -> int:
        return self.sample[1] if self.sample else 1

    @property
    def n_rows(self) -> int:
        """Rows of the frame: sample points x the product of the axes' sizes x reps (a Python int)."""
        n = self.n_points * math.prod(len(v) for v in self.axes.values()) * self.reps
        if self.each_pad:
            pads = self.pads_per_scenario()
            scen = self.axes.get("scenario")
            n = n // len(scen) * sum(pads[s] for s in scen) if scen else n * next(iter(pads.values()))
        return n

    @property
    def n_settings(self) -> int:
        """Settings: the design's points x the sizes of the axes that are not disturbances (``COVERAGE``)."""
        return self.n_points * math.prod(len(v) for f, v in self.axes.items() if f not in COVERAGE)

    @property
    def contacts_per_setting(self) -> int:
        """The rollouts of a setting that meet a body part: its rows but those of scenario 'none'
        (every setting has the same, from the same axes)."""
        per = self.n_rows // self.n_settings
        scen = self.axes.get("scenario")
        if not scen:
            return 0 if self.scenarios == ["none"] else per
        return per * sum(s != "none" for s in scen) // len(scen)

    def mean(self, field: str, f) -> float:
        """The mean over the frame's rows of ``f`` (numpy, elementwise) of column ``field``, from
        the axes alone: a grid axis's values each take the same share of the rows, a sampled
        one's are uniform over its (log) range (its design fills it), a fixed one's is its value."""
        if field in self.fixed:
            return float(np.mean(f(np.asarray([self.fixed[field]], float))))
        ax = self.axes.get(field)
        if isinstance(ax, GridRange):
            block, total = 1 << 20, 0.0
            for s in range(0, ax.num, block):
                total += float(np.sum(f(ax.at(np.arange(s, min(ax.num, s + block))))))
            return total / ax.num
        if ax is not None:
            return float(np.mean(f(np.asarray(ax, float))))
        if field in self.sampled:
            a, b, scale = self.sampled[field]
            t = (np.arange(4096) + 0.5) / 4096
            v = np.exp(np.log(a) + t * (np.log(b) - np.log(a))) if scale == "log" else a + t * (b - a)
            return float(np.mean(f(v)))
        return float(np.mean(f(np.asarray([P.DEFAULTS[field]], float))))


def check_rows(plan: Plan) -> None:
    """The row limit (``MAX_ROWS``, what one run holds in memory), from the count alone."""
    n = plan.n_rows
    if n > MAX_ROWS:
        raise InputError("sample.n" if plan.n_points > MAX_ROWS else "axes",
                         f"{n} rows is more than the {MAX_ROWS} one run holds in memory "
                                 f"(~{RUN_BYTES_PER_ROW} bytes a row within {MEMORY_BUDGET_BYTES / 2**30:g} GiB; "
                                 "docs/method.md §16); split the sweep")


def parse_plan(text: str, source: str = "spec", base_dir: pathlib.Path | None = None, doc: dict | None = None) -> Plan:
    """TOML text -> ``Plan``: every check of the spec itself (keys, types, values, ranges, counts),
    nothing made per row; raises ``InputError`` (field: reason). ``[sim]`` may name a robot
    (``robot = "FILE.toml"``) and a task (``task = "FILE.toml"``), relative to ``base_dir``. ``doc``:
    the text already parsed (another file's tables, as ``optimize``'s coverage set)."""
    doc = _toml.loads(text, source, "the spec") if doc is None else doc
    if not doc:  # an empty or all-comment file is a mistake, not a sweep of one default rollout
        raise InputError(source, "the spec is empty; give at least [axes], [fixed], [sample] or reps (see examples/)")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        raise InputError(sorted(unknown)[0], f"unknown key; a spec has {', '.join(sorted(TOP_KEYS))}")
    name = doc.get("name", pathlib.Path(source).stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\"):
        raise InputError("name", f"must be a non-empty string without slashes (got {name!r})")
    reps = doc.get("reps", 1)
    if not isinstance(reps, int) or isinstance(reps, bool) or not 1 <= reps <= 1_000_000:
        raise InputError("reps", f"must be an integer in [1, 1000000] (got {reps!r})")
    chunk = doc.get("chunk_size", 0)
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 0:
        raise InputError("chunk_size", f"must be an integer >= 0 (0: the backend's default; got {chunk!r})")
    for table in ("axes", "fixed", "sample", "sim", "coverage"):
        if table in doc and not isinstance(doc[table], dict):
            raise InputError(table, "must be a table ([name])")
    cfg = sim_config(doc.get("sim", {}), base_dir)
    system = _system.build(cfg)  # built once: every check, estimate and run of the plan reads this one
    columns = P.columns(system)  # the scenario vocabulary is the simulated task's and robot's
    axes, fixed, cov = doc.get("axes", {}), doc.get("fixed", {}), doc.get("coverage", {})
    _check_coverage(cov, axes, fixed)
    for field in list(axes) + list(fixed):
        if field not in P.COLUMNS or field == "rep":
            hint = " (use reps)" if field == "rep" else "; `skinjax params` lists them"
            raise InputError(f"axes.{field}" if field in axes else f"fixed.{field}", f"unknown parameter{hint}")
    both = set(axes) & set(fixed)
    if both:
        raise InputError(sorted(both)[0], "given in both [axes] and [fixed]")
    ranges = {f: v for f, v in axes.items() if isinstance(v, dict)}
    for f in ranges:
        if P.COLUMNS[f].choices is not None:
            raise InputError(f, "a text column takes a list, not a range")
    each_pad = (cov if "coverage" in doc else axes).get("spawn_pad") == "each"  # every pad of each row's part
    lists = {f: _list_values(f, v, columns) for f, v in axes.items()
             if f not in ranges and not (f == "spawn_pad" and each_pad)}
    sample, sampled = (None, {})
    if "sample" in doc:
        sample, sampled = _sample_plan(ranges, doc["sample"])
    else:
        lists = {**{f: _grid_range(f, r) for f, r in ranges.items()}, **lists}
    if "spawn_pad" in fixed and fixed["spawn_pad"] == "each":
        raise InputError("fixed.spawn_pad", '"each" is an axis: put it in [axes]')
    cov_axes = _coverage_axes(cov, columns)
    lists = {**lists, **cov_axes}  # the contact set last: the fastest axes, one block per setting
    pad_field = "coverage.spawn_pad" if "coverage" in doc else "axes.spawn_pad"
    if each_pad and "none" in (lists.get("scenario") or [fixed.get("scenario")]):
        raise InputError(pad_field, '"each" needs scenarios with a body part (got \'none\')')
    fixed_values = {}
    for f, v in fixed.items():
        if isinstance(v, (list, dict)):
            raise InputError(f"fixed.{f}", "takes one value; lists and ranges go in [axes]")
        fixed_values[f] = _list_values(f, v, columns)[0]
    plan = Plan(name=name, cfg=cfg, chunk_size=chunk, text=text, reps=reps, axes=lists, sampled=sampled,
                sample=sample, fixed=fixed_values, columns=columns, each_pad=each_pad,
                coverage=tuple(cov_axes) if "coverage" in doc else None, system=system)
    if each_pad:
        empty = [s for s, n in plan.pads_per_scenario().items() if n == 0]
        if empty:
            raise InputError(pad_field, f'"each" with {empty[0]!r}: its robot part has no pad')
    if "coverage" in doc and plan.contacts_per_setting == 0:
        raise InputError("coverage.scenario", "the coverage set has no contact (every scenario is 'none'); "
                                              "name scenarios with a body part, e.g. scenario = \"all\"")
    return plan


def _check_coverage(cov: dict, axes: dict, fixed: dict) -> None:
    """A [coverage] table names disturbance columns only, none of them also in [axes] or [fixed];
    with one, the disturbances that vary are all in it (a setting's rows are then one block)."""
    for f in cov:
        if f not in COVERAGE:
            why = "unknown parameter; `skinjax params` lists them" if f not in P.COLUMNS else \
                "a setting or a condition, not a disturbance: it goes in [axes] or [fixed]"
            raise InputError(f"coverage.{f}", f"{why} (a coverage column is one of {', '.join(COVERAGE)})")
        for table, where in (("axes", axes), ("fixed", fixed)):
            if f in where:
                raise InputError(f"coverage.{f}", f"given in both [{table}] and [coverage]")
    if cov:
        moved = [f for f in axes if f in COVERAGE]
        if moved:
            raise InputError(f"axes.{moved[0]}", "a disturbance column: with a [coverage] table it goes there")


def _coverage_axes(cov: dict, columns: dict) -> dict:
    """[coverage]'s columns as grid axes (a list, "all", spawn_pad "each", a range with num); never
    sampled: every setting runs over the whole set. A refused value is named ``coverage.FIELD``."""
    out = {}
    for f, v in cov.items():
        if f == "spawn_pad" and v == "each":
            continue  # not an axis: ``_each_pad`` repeats every row once per pad
        try:
            out[f] = _grid_range(f, v) if isinstance(v, dict) else _list_values(f, v, columns)
        except InputError as e:
            field = e.field if e.field.startswith("coverage.") else f"coverage.{e.field}"
            raise InputError(field, e.reason) from None
    return out


def _frame(plan: Plan) -> pd.DataFrame:
    """The frame before ``params.validate``: the design's points (or one row) x the axes' product
    (the last axis fastest) x reps (fastest), then the fixed values; each column made from its
    axis's values by index, never row by row."""
    sizes = [len(v) for v in plan.axes.values()]
    n_points, reps = plan.n_points, plan.reps
    n_combo = math.prod(sizes)
    cols = {}
    if plan.sample:
        for f, v in _draw(plan.sample, plan.sampled).items():
            cols[f] = np.repeat(v, n_combo * reps)
    for j, (f, ax) in enumerate(plan.axes.items()):
        inner, outer = math.prod(sizes[j + 1:]) * reps, n_points * math.prod(sizes[:j])
        codes = np.tile(np.repeat(np.arange(sizes[j]), inner), outer)
        vals = pd.Series(ax.values() if isinstance(ax, GridRange) else ax)  # the dtype a list of them infers
        cols[f] = vals.take(codes).reset_index(drop=True)
        del codes
    cols["rep"] = np.tile(np.arange(reps, dtype=np.int64), n_points * n_combo)
    df = pd.DataFrame(cols)
    for f, v in plan.fixed.items():
        df[f] = v
    df = _each_pad(df, plan) if plan.each_pad else df
    if plan.coverage is not None and "seed" not in plan.axes and "seed" not in plan.fixed:
        # a contact's seed is its place in its setting's block: the same seeds in every setting
        df["seed"] = np.arange(len(df), dtype=np.int64) % (len(df) // plan.n_settings)
    return df


def _each_pad(df: pd.DataFrame, plan: Plan) -> pd.DataFrame:
    """Every row once per pad of its scenario's robot part (``spawn_pad`` 0..k-1, fastest)."""
    pads = plan.pads_per_scenario()
    scen = df["scenario"] if "scenario" in df else pd.Series([P.default_scenario(plan.system)] * len(df))
    counts = scen.map(pads).to_numpy(np.int64)
    start = np.cumsum(counts) - counts
    out = df.take(np.repeat(np.arange(len(df)), counts)).reset_index(drop=True)
    out["spawn_pad"] = np.arange(int(counts.sum())) - np.repeat(start, counts)
    return out


def build(plan: Plan) -> Spec:
    """The frame of a ``Plan`` (within ``MAX_ROWS``), validated once (``params.validate``: defaults
    and regions applied, every value checked against its column, the scenarios its task's)."""
    check_rows(plan)
    v = P.validate(_frame(plan), plan.system)
    return Spec(name=plan.name, frame=v.frame, cfg=plan.cfg, chunk_size=plan.chunk_size, text=plan.text,
                params=v.params, plan=plan)


def parse(text: str, source: str = "spec", base_dir: pathlib.Path | None = None) -> Spec:
    """TOML text -> ``Spec``; raises ``InputError`` (field: reason) on any problem (``plan``, then
    ``build``)."""
    return build(parse_plan(text, source, base_dir))


PROBE_VALUES = 64  # per range axis: its ends and evenly spaced values between; sampled: the first points


def _probe(plan: Plan) -> pd.DataFrame:
    """At most ~``PROBE_ROWS`` rows of a plan's frame for ``--dry-run`` to validate: a base row
    (every axis at its first value), every value of every axis with the others at the base (a
    range: ``PROBE_VALUES`` of them, its ends included), every combination of the text axes (the
    ones whose columns constrain each other: region and contact type, contact type and scenario)
    when they fit, else each alone, the first design points, every axis at its last value and the
    last repetition."""
    vals = {}
    for f, ax in plan.axes.items():
        if isinstance(ax, GridRange):
            vals[f] = ax.at(np.unique(np.round(np.linspace(0, ax.num - 1, min(ax.num, PROBE_VALUES)))))
        else:
            vals[f] = list(dict.fromkeys(ax))
    points = pd.DataFrame(_draw(plan.sample, plan.sampled, PROBE_VALUES)) if plan.sample else pd.DataFrame([{}])
    base = {**points.iloc[0].to_dict(), **{f: v[0] for f, v in vals.items()}, "rep": 0}
    rows = [base, {**points.iloc[-1].to_dict(), **{f: v[-1] for f, v in vals.items()}, "rep": plan.reps - 1}]
    text = [f for f in vals if plan.columns[f].choices is not None]
    if math.prod(len(vals[f]) for f in text) <= PROBE_ROWS // 2:
        rows += [{**base, **dict(zip(text, combo))} for combo in itertools.product(*(vals[f] for f in text))]
    else:
        rows += [{**base, f: v} for f in text for v in vals[f]]
    rows += [{**base, f: v} for f in vals if f not in text for v in vals[f][1:]]
    rows += [{**base, **p} for p in points.to_dict("records")[1:]]
    df = pd.DataFrame(rows)
    for f, v in plan.fixed.items():
        df[f] = v
    return df


def check(plan: Plan) -> str:
    """Validate a plan's values without building more than ``PROBE_ROWS`` rows (``--dry-run``):
    its whole frame when it has no more rows, else a probe (``_probe``). Returns what was checked."""
    if plan.n_rows <= PROBE_ROWS:
        P.validate(_frame(plan), plan.system)
        return "every row checked"
    probe = _probe(plan)
    P.validate(probe, plan.system)
    return (f"every axis value checked in {len(probe)} probe rows"
            f"{' (the first design points)' if plan.sample else ''}; every row is checked when it runs")


def _read(path: pathlib.Path) -> str:
    try:
        return path.read_text()
    except OSError as e:
        raise InputError("spec", f"cannot read {str(path)!r} ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise InputError("spec", f"{str(path)!r} is not a text file") from None


def load_plan(path: str | pathlib.Path) -> Plan:
    """A spec file's ``Plan`` (checked, not built)."""
    path = pathlib.Path(path)
    return parse_plan(_read(path), source=str(path), base_dir=path.parent)


def load(path: str | pathlib.Path) -> Spec:
    return build(load_plan(path))


def describe(plan: Plan | Spec) -> str:
    """A short summary for ``--dry-run``: rows and what varies, from the axes (no frame)."""
    plan = plan.plan if isinstance(plan, Spec) else plan
    parts = [f"{f} ({plan.n_points} sampled)" for f in plan.sampled]
    for f, ax in plan.axes.items():
        k = len(ax) if isinstance(ax, GridRange) else len(dict.fromkeys(ax))
        if k > 1:
            parts.append(f"{f} ({k}{', with its k, m_H and limits' if f == 'region' else ''})")
    if plan.each_pad:
        parts.append("spawn_pad (each pad of the scenario's part)")
    return f"{plan.name}: {plan.n_rows} rollouts; varying {', '.join(parts) or 'nothing'}; reps {plan.reps}"


def coverage_lines(plan: Plan | Spec) -> list[str]:
    """What each setting's verdict can rest on, for ``--dry-run``: its contacts (the same set in every
    setting) and the best 95 % bound on P(over the limit) they allow (0 of n over: 1 - 0.05^(1/n),
    ``pareto.best_bound``), with a warning below ``MIN_CONTACTS``."""
    plan = plan.plan if isinstance(plan, Spec) else plan
    n, k = plan.n_settings, plan.contacts_per_setting
    if k == 0:
        return [f"contacts: none ({n} settings, every scenario 'none'): a productivity sweep, no safety verdict"]
    from skinjax.sweeps.pareto import best_bound

    best = 100.0 * float(best_bound(k))
    where = "[coverage]" if plan.coverage is not None else "the disturbance axes"
    out = [f"contacts: {n} settings x {k} contacts each ({where}, the same set in every setting); the best "
           f"95 % bound on P(over the limit) they allow: {best:.3g} % (0 of {k} over)"]
    if k < MIN_CONTACTS:
        out.append(f"warning: {k} contacts a setting (fewer than {MIN_CONTACTS}) cannot bound P(over the limit) "
                   f"below {best:.3g} %: no verdict of this sweep is a safety claim; cross each setting with a "
                   "[coverage] table (scenario, spawn_pad = \"each\", trigger_progress, approach_deg; "
                   "examples/coverage.toml)")
    return out


def git_revision() -> str | None:
    """The checkout's git revision, None outside one."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=pathlib.Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(spec: Spec, backend: str) -> dict:
    """What produced a run: the spec's hash, the git revision, package versions, the device."""
    import platform

    import jax
    import mujoco

    rev = git_revision()
    from importlib.metadata import PackageNotFoundError, version

    def ver(pkg):
        try:
            return version(pkg)
        except PackageNotFoundError:
            return None

    devs = jax.devices()
    return {"spec_hash": spec.hash, "name": spec.name, "rows": len(spec.frame), "git_revision": rev,
            "backend": backend, "sim": dataclasses.asdict(spec.cfg), "hold_kp_1_s": spec.cfg.hold_kp_1_s,
            "versions": {p: ver(p) for p in ("skinjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "pandas")}
            | {"python": platform.python_version()}, "mujoco_c": mujoco.__version__,
            "device": {"platform": devs[0].platform, "kind": devs[0].device_kind, "count": len(devs),
                       "host": platform.node(), "cpu_count": __import__("os").cpu_count()}}


def dumps(d: dict) -> str:
    return json.dumps(d, indent=1, sort_keys=True, default=str) + "\n"
