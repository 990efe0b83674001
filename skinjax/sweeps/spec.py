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
    [sim]                                      # static settings (SimConfig)
    max_time_s = 20

Without ``[sample]`` the frame is the full grid over all axes. With it, the range axes are drawn
as one seeded quasi-random design of ``n`` points (``scipy.stats.qmc``) and crossed with the list
axes, so every policy (say) sees the same speeds. Everything is checked here, before anything
compiles; a problem raises ``InputError`` naming the field.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import pathlib

import numpy as np
import pandas as pd

from skinjax import _toml, params as P
from skinjax.errors import InputError
from skinjax.rollout import SimConfig
from skinjax.rollout.types import RolloutParams

TOP_KEYS = {"name", "reps", "axes", "fixed", "sample", "sim", "chunk_size"}
SAMPLE_METHODS = ("lhs", "sobol")
MAX_ROWS = 50_000_000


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

    @property
    def hash(self) -> str:
        return text_hash(self.text)

    @property
    def validated(self) -> P.Validated:
        """The frame and its params, for ``runner.prepare`` (nothing checked again)."""
        return P.Validated(self.frame, self.params) if self.params is not None else P.validate(self.frame, self.cfg)


def _range(field: str, r: dict) -> np.ndarray:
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


def _grid_values(field: str, r: dict) -> list[float]:
    (a, b), scale = _range(field, r)
    num = r.get("num")
    if not isinstance(num, int) or isinstance(num, bool) or num < 1:
        raise InputError(f"{field}.num", f"must be an integer >= 1 (got {num!r}); ranges need num without [sample]")
    if num > 1 and a == b:
        raise InputError(field, "empty range: start == stop with num > 1")
    v = np.geomspace(a, b, num) if scale == "log" else np.linspace(a, b, num)
    return v.tolist()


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


def _sample(axes: dict[str, dict], sample: dict) -> pd.DataFrame:
    from scipy.stats import qmc

    unknown = set(sample) - {"method", "n", "seed"}
    if unknown:
        raise InputError(f"sample.{sorted(unknown)[0]}", "unknown key; [sample] has method, n, seed")
    method = sample.get("method", "sobol")
    if method not in SAMPLE_METHODS:
        raise InputError("sample.method", f"unknown {method!r}; choose {' or '.join(SAMPLE_METHODS)}")
    n = sample.get("n")
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_ROWS:
        raise InputError("sample.n", f"must be an integer in [1, {MAX_ROWS}] (got {n!r})")
    seed = sample.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise InputError("sample.seed", f"must be an integer >= 0 (got {seed!r})")
    if not axes:
        raise InputError("sample", "no range axis to sample ([axes] values given as {start, stop})")
    d = len(axes)
    eng = qmc.Sobol(d, scramble=True, seed=seed) if method == "sobol" else qmc.LatinHypercube(d, seed=seed)
    u = eng.random(n)
    cols = {}
    for j, (field, r) in enumerate(axes.items()):
        (a, b), scale = _range(field, r)
        if scale == "log":
            cols[field] = np.exp(np.log(a) + u[:, j] * (np.log(b) - np.log(a)))
        else:
            cols[field] = a + u[:, j] * (b - a)
    return pd.DataFrame(cols)


def _sim_config(sim: dict, base_dir: pathlib.Path | None) -> SimConfig:
    """``[sim]`` -> ``SimConfig``; a robot or task given as a file is relative to the spec's directory."""
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    for k in sim:
        if k not in fields:
            raise InputError(f"sim.{k}", f"unknown setting; choose from {', '.join(sorted(fields))}")
    sim = dict(sim)
    for k in ("robot", "task"):
        v = sim.get(k)
        if isinstance(v, str) and v.endswith(".toml") and base_dir is not None and not pathlib.Path(v).is_absolute():
            sim[k] = str((base_dir / v).resolve())  # absolute: workers and resumes run from anywhere
    try:
        return SimConfig(**sim)
    except InputError as e:
        raise InputError(f"sim.{e.field}", e.reason) from None


def parse(text: str, source: str = "spec", base_dir: pathlib.Path | None = None) -> Spec:
    """TOML text -> ``Spec``; raises ``InputError`` (field: reason) on any problem. ``[sim]`` may name
    a robot (``robot = "FILE.toml"``) and a task (``task = "FILE.toml"``), relative to ``base_dir``."""
    doc = _toml.loads(text, source, "the spec")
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
    for table in ("axes", "fixed", "sample", "sim"):
        if table in doc and not isinstance(doc[table], dict):
            raise InputError(table, "must be a table ([name])")
    cfg = _sim_config(doc.get("sim", {}), base_dir)
    columns = P.columns(cfg)  # the scenario vocabulary is the simulated task's and robot's
    axes, fixed = doc.get("axes", {}), doc.get("fixed", {})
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
    lists = {f: _list_values(f, v, columns) for f, v in axes.items() if f not in ranges}
    sampled = "sample" in doc
    if sampled:
        base = _sample(ranges, doc["sample"])
    else:
        lists = {**{f: _grid_values(f, r) for f, r in ranges.items()}, **lists}
        base = pd.DataFrame([{}])
    n_rows = len(base) * int(np.prod([len(v) for v in lists.values()])) * reps
    if n_rows > MAX_ROWS:
        raise InputError("axes", f"{n_rows} rows is more than {MAX_ROWS}; split the sweep")
    combos = pd.DataFrame(list(itertools.product(*lists.values())), columns=list(lists))
    if not lists:
        combos = pd.DataFrame([{}])
    df = base.merge(combos, how="cross").merge(pd.DataFrame({"rep": range(reps)}), how="cross")
    for f, v in fixed.items():
        if isinstance(v, (list, dict)):
            raise InputError(f"fixed.{f}", "takes one value; lists and ranges go in [axes]")
        df[f] = _list_values(f, v, columns)[0]
    # defaults and regions applied (``params.apply_regions``: k, m_H and the limits of a region
    # together) and every value checked against its column's range (the scenarios its task's), once
    v = P.validate(df, cfg)
    return Spec(name=name, frame=v.frame, cfg=cfg, chunk_size=chunk, text=text, params=v.params)


def load(path: str | pathlib.Path) -> Spec:
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError("spec", f"cannot read {str(path)!r} ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise InputError("spec", f"{str(path)!r} is not a text file") from None
    return parse(text, source=str(path), base_dir=path.parent)


def describe(spec: Spec) -> str:
    """A short summary for ``--dry-run``: rows and what varies."""
    df = spec.frame
    varying = [c for c in df.columns if df[c].nunique(dropna=False) > 1 and c != "rep"]
    parts = [f"{c} ({df[c].nunique()})" for c in varying]
    return f"{spec.name}: {len(df)} rollouts; varying {', '.join(parts) or 'nothing'}; reps {df['rep'].nunique()}"


def provenance(spec: Spec, backend: str) -> dict:
    """What produced a run: the spec's hash, the git revision, package versions, the device."""
    import platform
    import subprocess

    import jax
    import mujoco

    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=pathlib.Path(__file__).parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        rev = None
    from importlib.metadata import PackageNotFoundError, version

    def ver(pkg):
        try:
            return version(pkg)
        except PackageNotFoundError:
            return None

    devs = jax.devices()
    return {"spec_hash": spec.hash, "name": spec.name, "rows": len(spec.frame), "git_revision": rev,
            "backend": backend, "sim": dataclasses.asdict(spec.cfg),
            "versions": {p: ver(p) for p in ("skinjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "pandas")}
            | {"python": platform.python_version()}, "mujoco_c": mujoco.__version__,
            "device": {"platform": devs[0].platform, "kind": devs[0].device_kind, "count": len(devs),
                       "host": platform.node(), "cpu_count": __import__("os").cpu_count()}}


def dumps(d: dict) -> str:
    return json.dumps(d, indent=1, sort_keys=True, default=str) + "\n"
