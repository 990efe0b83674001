"""A sweep's chosen setting as a file an integrator can keep, and its re-check (docs/method.md §16.1).

``skinjax pareto DIR --export SETTING.toml`` writes the most productive safe setting of one condition
(``--condition region=hand``): every parameter column the setting's rollouts held fixed (policy,
reaction, speed, level fractions, the region and its limit, ...), the claim it was chosen on (its
contacts, over-limit count, 95 % bound, tasks/h) and where it came from (the run, its command and git
revision). ``skinjax verify SETTING.toml`` simulates that setting over a fresh coverage set: its
scenarios, trigger points spread over each phase (``trigger_progress`` 0.1-0.9), fresh seeds, and
exits 0 if the bound holds the file's ``max_bound``, 1 if not, 2 on bad input.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np
import pandas as pd

from skinjax import params as P, rollout
from skinjax.errors import InputError
from skinjax.sweeps import pareto

# columns of a rollout that are its disturbances or bookkeeping, not part of a setting
NOT_SETTING = ("scenario", "seed", "rep", "trigger_progress", "trigger_jitter", "trigger_delay_s", "spawn_pad",
               "approach_deg")
# the [sim] settings a setting file carries: those that change a rollout beside its row
SETTING_SIM = ("robot", "task", "paper_compat", "mass_set", "servo_kp_1_s")
DEFAULT_MAX_BOUND = 0.05  # the bound a verify must hold unless the file says otherwise
VERIFY_SEED = 1_000_003  # verify's seeds start here: never the sweep's own (0, 1, ...)


def _toml_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))  # a TOML basic string


def _table(name: str, d: dict) -> list[str]:
    return [f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in d.items()] + [""]


def _condition(text: str | None) -> dict:
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise InputError("--condition", f"expected COLUMN=VALUE[,COLUMN=VALUE], got {part!r}")
        k, v = (x.strip() for x in part.split("=", 1))
        out[k] = v
    return out


def check_condition(run_dir, condition: str | None, by: list[str] | None = None) -> None:
    """``pareto DIR --export``'s ``--condition``, checked against the run's grid before anything is
    written: each COLUMN must be a condition the answer groups by and each VALUE one the run holds
    (the message lists the valid ones); without ``--condition`` the run must hold one condition only.
    A run whose grid cannot be read is left to ``pareto.report``, which names what is wrong."""
    want = _condition(condition)
    try:
        grid = pd.read_parquet(pathlib.Path(run_dir) / "grid.parquet")
    except Exception:
        return
    conds = [c for c in (by or pareto.setting_columns(grid)) if c in pareto.CONDITIONS and c in grid]
    values = {c: sorted(pd.unique(grid[c].astype(str))) for c in conds}
    for k, v in want.items():
        if k not in values:
            raise InputError("--condition", f"{k!r} is not a condition of this run; its conditions: "
                                            f"{', '.join(conds) or 'none'}")
        if v not in values[k]:
            raise InputError("--condition", f"{k}={v!r} is not in this run; valid {k} values: {', '.join(values[k])}")
    several = {c: vs for c, vs in values.items() if c not in want and len(vs) > 1}
    if several:
        c, vs = next(iter(several.items()))
        raise InputError("--condition", f"this run has {len(vs)} values of {c} ({', '.join(vs)}); name one, "
                                        f"e.g. --condition {c}={vs[0]}")


def export(rep: dict, path: str, condition: str | None = None) -> dict:
    """The most productive safe setting of ``rep`` (``pareto.report``'s result) for ``condition``
    (COLUMN=VALUE pairs of the answer's conditions; default: the answer's first row) into ``path``."""
    from skinjax.files import check_file

    dest = check_file(path, "--export", (".toml",))
    ans, by = rep["answer"], rep["by"]
    if not len(ans):
        raise InputError("--export", "no setting is safe in this run: nothing to export")
    want = _condition(condition)
    pick = ans
    for k, v in want.items():
        if k not in ans:
            conds = [c for c in ans.columns if not c.startswith(("best_", "uniform_", "gain_"))]
            raise InputError("--condition", f"{k!r} is not a condition of this answer ({', '.join(conds) or 'none'})")
        pick = pick[pick[k].astype(str) == v]
    if not len(pick):
        raise InputError("--condition", f"no safe setting for {condition!r}")
    a = pick.iloc[0]
    key = {c: a[c] for c in by if c in ans}  # the condition
    key.update({c: a[f"best_{c}"] for c in ("policy", "reaction", "v_max_m_s") if f"best_{c}" in a})
    mine = pareto.setting_rows(rep, key)  # its rows, read a chunk at a time
    setting = {}
    for name in P.COLUMNS:
        if name in NOT_SETTING or name not in mine:
            continue
        vals = pd.unique(mine[name])
        if len(vals) == 1:  # held fixed for this setting: part of it
            setting[name] = vals[0].item() if hasattr(vals[0], "item") else vals[0]
    scenarios = sorted(pd.unique(mine["scenario"]).tolist())
    prov = {}
    for p in sorted(pathlib.Path(rep["dir"]).parent.glob("provenance*.json")):
        prov = json.loads(p.read_text())
        break
    claim = {"max_bound": rep.get("max_bound") or DEFAULT_MAX_BOUND, "contacts": int(a["best_contacts"]),
             "over": int(a["best_over"]), "over_limit_bound_pct": float(a["best_over_limit_bound_pct"]),
             "tasks_per_hour": float(a["best_tasks_per_hour"]), "scenarios": scenarios}
    sim = sim_entries(prov.get("sim") or {})
    provenance = {"run": str(pathlib.Path(rep["dir"]).parent), "command": prov.get("command", ""),
                  "git_revision": prov.get("git_revision", ""), "backend": prov.get("backend", "")}
    write(dest, setting, claim, sim, provenance)
    return {"setting": setting, "claim": claim, "path": str(dest)}


def write(dest: pathlib.Path, setting: dict, claim: dict, sim: dict, provenance: dict) -> None:
    """A setting file (``load`` reads it): its ``[setting]``, ``[claim]``, ``[sim]`` and ``[provenance]``."""
    from skinjax.files import atomic_write_text

    text = "\n".join(["# skinjax setting: `skinjax verify` re-checks it; docs/method.md §16.1", ""]
                     + _table("setting", setting) + _table("claim", claim) + (_table("sim", sim) if sim else [])
                     + _table("provenance", provenance))
    atomic_write_text(text, dest)


@dataclasses.dataclass(frozen=True)
class Setting:
    """A setting file, checked (``load``).

    Attributes:
        values: the parameter columns the setting fixes (``params.COLUMNS`` names).
        scenarios: the scenarios its claim covered.
        max_bound: the bound on P(over the limit) a verify must hold.
        sim: ``SimConfig`` fields (robot, task).
    """

    values: dict
    scenarios: tuple[str, ...]
    max_bound: float
    sim: dict


def sim_entries(sim: dict) -> dict:
    """A run's ``SimConfig`` fields as a setting file's ``[sim]``: those in ``SETTING_SIM`` that are
    set, the hold's gain left out where it is the default the run's other fields resolve (None, or
    the resolved value an older run's provenance recorded)."""
    out = {k: v for k, v in sim.items() if k in SETTING_SIM and v is not None}
    if "servo_kp_1_s" in out:
        implied = {k: sim[k] for k in ("paper_compat", "control_hz") if k in sim}
        if out["servo_kp_1_s"] == rollout.SimConfig(**implied).hold_kp_1_s:
            del out["servo_kp_1_s"]
    return out


def load(path: str, field: str = "SETTING", need_claim: bool = True) -> Setting:
    """Read and check a setting file. ``field``: the argument that named it (a file that cannot be
    read is refused under that name: ``--config`` for the live commands); ``need_claim``: whether its
    ``[claim]`` is needed (``verify``: yes; ``serve`` and ``run`` read only ``[setting]`` and ``[sim]``,
    and a ``[claim]`` they are given is still checked)."""
    from skinjax import _toml

    data = _toml.load_path(path, field)
    if not isinstance(data.get("setting"), dict) or not data["setting"]:
        raise InputError("setting", f"{path}: no [setting] table")
    values = data["setting"]
    unknown = [k for k in values if k not in P.COLUMNS or k in NOT_SETTING]
    if unknown:
        raise InputError(f"setting.{unknown[0]}", "not a setting's parameter column (skinjax params lists them)")
    claim = data.get("claim", {})
    if not isinstance(claim, dict):
        raise InputError("claim", f"{path}: [claim] must be a table")
    scen = claim.get("scenarios", [])
    given = need_claim or "claim" in data  # serve / run need no [claim]; one they are given is checked
    if given and not (isinstance(scen, list) and scen and all(isinstance(s, str) for s in scen)):
        raise InputError("claim.scenarios", "expected a non-empty list of scenario names")
    mb = claim.get("max_bound", DEFAULT_MAX_BOUND)
    if isinstance(mb, bool) or not isinstance(mb, (int, float)) or not 0 < mb < 1:
        raise InputError("claim.max_bound", f"must be a probability in (0, 1) (got {mb!r})")
    sim = data.get("sim", {})
    if not isinstance(sim, dict) or any(k not in SETTING_SIM for k in sim):
        raise InputError("sim", f"only {', '.join(SETTING_SIM)} may be given")
    import skinjax.system
    from skinjax.sweeps import spec

    # a robot or task file relative to the setting file, as a spec's are to the spec; the scenarios
    # are those of the setting's own robot and task, not the default's
    sim = spec.files_from(sim, pathlib.Path(path).resolve().parent)
    known = skinjax.system.build(spec.sim_config(sim, None)).scenarios
    bad = [s for s in scen if s not in known]
    if bad:
        raise InputError("claim.scenarios", f"unknown scenario {bad[0]!r} for this robot and task; "
                                            f"choose from {', '.join(known)}")
    return Setting(values=values, scenarios=tuple(scen), max_bound=float(mb), sim=sim)


def given_flags(args, flags) -> list[str]:
    """The ``--flag`` names of ``flags`` ((attribute, default) pairs) given on the command line: each
    such flag defaults to None (not given), so a flag given at its default value counts too."""
    return [f"--{flag.replace('_', '-')}" for flag, _ in flags if getattr(args, flag, None) is not None]


def fill_defaults(args, flags) -> None:
    """Without ``--config``: each of ``flags`` not given takes its default."""
    for flag, default in flags:
        if getattr(args, flag, None) is None:
            setattr(args, flag, default)


def for_live(path: str, args, flags) -> tuple[Setting, dict, np.ndarray]:
    """A setting file for a live command (``serve --config``, ``run --config``): each of ``flags``
    ((attribute, default) pairs, the flag None when not given) given beside it is refused (one source
    of truth), even at its default value. The file needs ``[setting]`` and may have ``[sim]``; its
    ``[claim]`` is not needed. Returns the setting, every parameter column's value (the file's over the
    defaults) and each level's pressure threshold (N: level fraction x pressure range)."""
    given = given_flags(args, flags)
    if given:
        raise InputError(given[0], f"set by --config {path}; leave it out (given beside it: {', '.join(given)})")
    s = load(path, "--config", need_claim=False)
    v = {**{c.name: c.default for c in P.COLUMNS.values()}, **s.values}
    return s, v, np.array([v["level0"], v["level1"], v["level2"]], np.float64) * float(v["pressure_range_n"])


def coverage(s: Setting, contacts: int, seed: int = VERIFY_SEED) -> pd.DataFrame:
    """``contacts`` rows of the setting: every pad of each of its scenarios' robot parts in turn
    (``spawn_pad``; the first pad of every scenario, then the second, ...), head-on, each at trigger
    points spread evenly over (0.1, 0.9) of its phase, with fresh seeds (from ``seed``)."""
    import skinjax.system

    if isinstance(contacts, bool) or not isinstance(contacts, int) or not 1 <= contacts <= 1_000_000:
        raise InputError("--contacts", f"must be an integer in [1, 1000000] (got {contacts!r})")
    system = skinjax.system.build(rollout.SimConfig(**s.sim))
    pads = {sc: len(system.pads_of_part(system.parse_scenario(sc)[1])) for sc in s.scenarios}
    if not all(pads.values()):
        raise InputError("claim.scenarios", f"{min(pads, key=pads.get)!r}: its robot part has no pad")
    # pad by pad across the scenarios, so that a few contacts already reach every scenario
    combos = [(sc, k) for k in range(max(pads.values())) for sc in s.scenarios if k < pads[sc]]
    i = np.arange(contacts)
    n_c = len(combos)
    per = -(-contacts // n_c)  # trigger points per scenario and pad
    pick = i % n_c
    df = pd.DataFrame({"scenario": np.asarray([c[0] for c in combos], object)[pick],
                       "spawn_pad": np.asarray([c[1] for c in combos], np.int64)[pick],
                       "trigger_progress": 0.1 + 0.8 * ((i // n_c) + 0.5) / per,
                       "seed": seed + i, "rep": 0})
    for k, v in s.values.items():
        df[k] = v
    return df


def verify(path: str, contacts: int = 200, backend: str | None = None, seed: int = VERIFY_SEED,
           out: str | None = None, progress=None, options: dict | None = None) -> tuple[int, dict]:
    """Re-simulate a setting file over a fresh coverage set. Returns (exit code, report): 0 if the
    95 % bound on P(over the limit) is at most the file's ``max_bound``, 1 if not. ``options``: the
    backend's (``runner.run_frame``), e.g. ``stepping``."""
    import skinjax.system
    from skinjax import backends
    from skinjax.files import atomic_write_text, check_file
    from skinjax.sweeps import runner

    s = load(path)
    dest = check_file(out, "--out", (".json",)) if out else None
    options = dict(options or {})
    if "stepping" not in options:  # adaptive by default (docs/method.md §12.1)
        options["stepping"] = backends.default_stepping(backend or backends.default_backend(), options)
    df = coverage(s, contacts, seed)
    cfg = rollout.SimConfig(**s.sim)
    v = P.validate(df, skinjax.system.build(cfg))
    res = runner.run_frame(v.frame, cfg, backend=backend, progress=progress, params=v.params, options=options)
    res = res.assign(_all="setting")
    summ = pareto.productivity_safety(res, ["_all"]).iloc[0]
    rep = {"setting": path, "contacts_asked": contacts, "rollouts": int(summ["n"]), "contacts": int(summ["contacts"]),
           "over": int(summ["over"]), "over_limit_bound": float(summ["over_limit_bound_pct"]) / 100.0,
           "max_bound": s.max_bound, "peak_over_limit_max": float(summ["peak_over_limit_max"]),
           "tasks_per_hour": float(summ["tasks_per_hour"]), "tasks_per_hour_95": [float(summ["tasks_per_hour_lo"]),
                                                                                  float(summ["tasks_per_hour_hi"])],
           "nonfinite": int(summ["n_nonfinite"]), "timed_out": int(summ["timed_out"]), "seed": seed,
           "scenarios": list(s.scenarios)}
    holds = bool(rep["contacts"] > 0 and rep["over_limit_bound"] <= s.max_bound)
    rep["holds"] = holds
    if dest is not None:
        atomic_write_text(json.dumps(rep, indent=1), dest)
    return (0 if holds else 1), rep
