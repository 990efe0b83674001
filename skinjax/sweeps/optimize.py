"""``skinjax optimize FILE.toml``: a policy's parameters searched for the most tasks per hour whose
95 % bound on P(contact over the limit) holds ε (docs/method.md §16.2).

    name = "optimize-hand"
    [optimize]
    policy = "effective_mass"     # the policy searched
    reaction = "avoid"
    max_bound = 0.05              # ε: a candidate is safe when its bound is at most this
    generations = 6               # CMA-ES generations of ``population`` candidates
    population = 8
    seed = 0
    anchor_speeds = [0.25, 0.5, 0.75, 1.0]   # the four policies at their defaults, for comparison
    [search]                      # setting columns searched: a range each
    v_max_m_s = {start = 0.2, stop = 1.5}
    force_limit_n = {start = 50, stop = 400, scale = "log"}
    [fixed]                       # setting columns held (the region and its limits, ...)
    region = "hand_fingers"
    [coverage]                    # the contacts every candidate is judged over: sweep axes
    scenario = "all"
    spawn_pad = "each"
    trigger_progress = [0.3, 0.7]
    [sim]
    max_time_s = 20

Every candidate runs over the same coverage set (the same rows and seeds: common random numbers, so
two candidates differ by their parameters only), a generation's candidates as one batch of the sweep
engine (``runner.run_frame``). The optimiser is CMA-ES (the ``cmaes`` package) over the unit cube of
the search ranges. A safe candidate scores minus its tasks/h; an unsafe one 1 + its bound, worse than
any safe one. The run is resumable: each generation is written when it is done (``state.json``), and a
resumed run replays the optimiser's asks from its seed and tells it the stored scores. At the end the
best safe candidate and the best safe anchor are exported as setting files and both are verified over
a fresh coverage set (``setting.verify``), and ``report.md`` says whether the search beat the anchors.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np
import pandas as pd

from skinjax import _toml, backends, params as P, policies
from skinjax.errors import InputError
from skinjax.sweeps import pareto, setting, spec as S

TOP_KEYS = {"name", "optimize", "search", "fixed", "coverage", "sim"}
OPT_KEYS = {"policy", "reaction", "max_bound", "generations", "population", "seed", "sigma", "anchor_speeds"}
ANCHORS = ("uniform", "body_parts", "link_velocity", "effective_mass")  # the paper's four policies
LEVEL_COLUMNS = ("level0", "level1", "level2")
LEVEL_GAP = 0.01  # the smallest step between two searched level fractions
INTEGER_COLUMNS = ("upper_arm_level", "lower_arm_level", "hand_level")
DEFAULT_OUT = pathlib.Path("runs")


@dataclasses.dataclass(frozen=True)
class Axis:
    """One searched column: ``lo``-``hi`` on a linear or log scale; an integer column rounds."""

    name: str
    lo: float
    hi: float
    scale: str

    def value(self, u: float):
        u = float(np.clip(u, 0.0, 1.0))
        v = math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo))) if self.scale == "log" else (
            self.lo + u * (self.hi - self.lo))
        return int(round(v)) if self.name in INTEGER_COLUMNS else float(v)


@dataclasses.dataclass(frozen=True)
class OptSpec:
    """An optimize spec, checked (``parse``). ``coverage``: the sweep plan of the contacts."""

    name: str
    policy: str
    reaction: str
    max_bound: float
    generations: int
    population: int
    seed: int
    sigma: float
    anchor_speeds: tuple[float, ...]
    axes: tuple[Axis, ...]
    fixed: dict
    coverage: S.Plan
    text: str

    @property
    def hash(self) -> str:
        return S.text_hash(self.text)

    @property
    def cfg(self):
        return self.coverage.cfg


def _int(d: dict, key: str, default: int, lo: int, hi: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise InputError(f"optimize.{key}", f"must be an integer in [{lo}, {hi}] (got {v!r})")
    return v


def parse(text: str, source: str = "spec", base_dir: pathlib.Path | None = None) -> OptSpec:
    """TOML text -> ``OptSpec``; every problem raises ``InputError`` naming the field."""
    doc = _toml.loads(text, source, "the spec")
    unknown = set(doc) - TOP_KEYS
    if unknown:
        raise InputError(sorted(unknown)[0], f"unknown key; an optimize spec has {', '.join(sorted(TOP_KEYS))}")
    for t in ("optimize", "search", "coverage"):
        if not isinstance(doc.get(t), dict) or not doc[t]:
            raise InputError(t, f"missing or empty [{t}] table")
    name = doc.get("name", pathlib.Path(source).stem)
    if not isinstance(name, str) or not name or any(c in name for c in "/\\"):
        raise InputError("name", f"must be a non-empty string without slashes (got {name!r})")
    o = doc["optimize"]
    bad = set(o) - OPT_KEYS
    if bad:
        raise InputError(f"optimize.{sorted(bad)[0]}", f"unknown key; choose from {', '.join(sorted(OPT_KEYS))}")
    pol = o.get("policy")
    if not isinstance(pol, str) or pol not in policies.POLICIES:
        raise InputError("optimize.policy", f"unknown {pol!r}; choose one of {', '.join(policies.POLICIES)}")
    rea = o.get("reaction", "stop")
    if not isinstance(rea, str) or rea not in P.COLUMNS["reaction"].choices:
        choices = ", ".join(P.COLUMNS["reaction"].choices)
        raise InputError("optimize.reaction", f"unknown {rea!r}; choose one of {choices}")
    eps = o.get("max_bound", setting.DEFAULT_MAX_BOUND)
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not 0 < eps < 1:
        raise InputError("optimize.max_bound", f"must be a probability in (0, 1) (got {eps!r})")
    sigma = o.get("sigma", 0.3)
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not 0 < sigma <= 1:
        raise InputError("optimize.sigma", f"must be in (0, 1], a share of each range (got {sigma!r})")
    speeds = o.get("anchor_speeds", [0.25, 0.5, 0.75, 1.0])
    if (not isinstance(speeds, list) or not speeds
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in speeds)):
        raise InputError("optimize.anchor_speeds", "expected a non-empty list of speeds, m/s")
    try:
        P.COLUMNS["v_max_m_s"].check(np.asarray(speeds, float))
    except InputError as e:
        raise InputError("optimize.anchor_speeds", e.reason) from None
    design = set(pareto.DESIGN) - {"policy", "reaction"}
    axes = []
    for f, r in doc["search"].items():
        if f not in design:
            raise InputError(f"search.{f}", f"not a setting column to search; choose from {', '.join(sorted(design))}")
        if not isinstance(r, dict):
            raise InputError(f"search.{f}", "expected a range {start, stop[, scale]}")
        if "num" in r:
            raise InputError(f"search.{f}.num", "a searched range has no num; the optimiser picks the values")
        (a, b), scale = S._range(f"search.{f}", r)
        P.COLUMNS[f].check(np.asarray([a, b]))
        if a == b:
            raise InputError(f"search.{f}", "empty range: start == stop; put a held value in [fixed]")
        axes.append(Axis(f, float(a), float(b), scale))
    fixed = doc.get("fixed", {})
    if not isinstance(fixed, dict):
        raise InputError("fixed", "must be a table ([fixed])")
    if fixed.get("region") or "region" in doc["coverage"]:
        taken = [a.name for a in axes if a.name in P.REGION_SET]
        if taken:
            raise InputError(f"search.{taken[0]}", "the region sets it (with k, m_H and the limit, docs/method.md §8); "
                                                   "search it without a region")
    for f in fixed:
        if f not in P.COLUMNS or f in setting.NOT_SETTING or f in ("policy", "reaction"):
            raise InputError(f"fixed.{f}", "not a setting column to hold (policy and reaction are in [optimize])")
        if f in doc["search"]:
            raise InputError(f"fixed.{f}", "given in both [search] and [fixed]")
    searched_levels = [a.name for a in axes if a.name in LEVEL_COLUMNS]
    held = [c for c in LEVEL_COLUMNS if c in fixed]
    if searched_levels and held:  # decode sorts the three together: a held one would move
        raise InputError(f"fixed.{held[0]}", "the level fractions are searched together; search it too or none")
    cov = doc["coverage"]
    for f in cov:  # the rest of [coverage] is checked as a sweep's is (spec.parse_plan): one spelling
        if f in doc["search"]:
            raise InputError(f"coverage.{f}", "given in [coverage] and in [search]")
    scen = cov.get("scenario", fixed.get("scenario"))  # the default is never 'none'
    if scen == "none" or (isinstance(scen, list) and "none" in scen):
        raise InputError("coverage.scenario", "'none' has no contact to judge a candidate on")
    plan = S.parse_plan(text, source, base_dir, doc={"name": name, "coverage": cov, "fixed": fixed,
                                                     "sim": doc.get("sim", {})})
    n = plan.n_rows
    need = math.ceil(math.log(0.05) / math.log(1 - eps))  # 0 of n contacts bounds P at 1 - 0.05^(1/n)
    if n < need:
        raise InputError("coverage", f"{n} contacts per candidate cannot show a bound of {eps:g} (at least {need} "
                                     "are needed even with none over the limit); add coverage or raise max_bound")
    gens = _int(o, "generations", 6, 1, 1000)
    pop = _int(o, "population", 8, 4, 1000)  # CMA-ES needs two parents (mu = pop // 2) to adapt
    seed = _int(o, "seed", 0, 0, 2**31 - 1)
    if (gens * pop + len(ANCHORS) * len(speeds)) * n > S.MAX_ROWS:
        raise InputError("optimize", "more rollouts than one run holds; fewer generations, candidates or contacts")
    sp = OptSpec(name=name, policy=pol, reaction=rea, max_bound=float(eps), generations=gens, population=pop,
                 seed=seed, sigma=float(sigma), anchor_speeds=tuple(float(v) for v in speeds), axes=tuple(axes),
                 fixed=dict(fixed), coverage=plan, text=text)
    # every value checked before anything runs: the coverage set at both ends of every searched range
    cov_df = coverage_frame(sp)
    for x in (np.zeros(len(axes)), np.ones(len(axes))):
        P.validate(candidate_frame(sp, cov_df, pol, decode(sp, x)), plan.cfg)
    return sp


def load(path: str) -> OptSpec:
    p = pathlib.Path(path)
    return parse(S._read(p), source=str(p), base_dir=p.parent)


def decode(sp: OptSpec, x: np.ndarray) -> dict:
    """A point of the unit cube -> the candidate's setting columns (level fractions repaired to increase)."""
    vals = {a.name: a.value(u) for a, u in zip(sp.axes, x)}
    if any(c in vals for c in LEVEL_COLUMNS):  # all three then, sorted, LEVEL_GAP apart
        base = {**P.DEFAULTS, **sp.fixed, **vals}
        fr = sorted(float(base[c]) for c in LEVEL_COLUMNS)
        for i in (1, 2):
            fr[i] = max(fr[i], fr[i - 1] + LEVEL_GAP)
        shift = max(fr[2] - 1.0, 0.0)  # the top at most 1: the three moved down together
        vals.update({c: fr[i] - shift for i, c in enumerate(LEVEL_COLUMNS)})
    return vals


def coverage_frame(sp: OptSpec) -> pd.DataFrame:
    """The coverage set: the plan's rows, each its own seed (the same for every candidate; ``spec._frame``)."""
    return S._frame(sp.coverage).reset_index(drop=True)


def candidate_frame(sp: OptSpec, cov: pd.DataFrame, policy: str, values: dict) -> pd.DataFrame:
    return cov.assign(policy=policy, reaction=sp.reaction, **values)


def evaluate(sp: OptSpec, cov: pd.DataFrame, cands: list[tuple[str, dict]], backend, options,
             progress=None) -> list[dict]:
    """Every candidate (policy, setting columns) over the coverage set, as one batch: its contacts,
    over count, bound, tasks/h and its interval, its worst peak / limit, non-finite and timed-out rows."""
    from skinjax.sweeps import runner

    frame = pd.concat([candidate_frame(sp, cov, pol, v) for pol, v in cands], ignore_index=True)
    v = P.validate(frame, sp.cfg)
    res = runner.run_frame(v.frame, sp.cfg, backend=backend, progress=progress, options=options, params=v.params)
    res["_cand"] = np.repeat(np.arange(len(cands)), len(cov))
    summ = pareto.productivity_safety(res, ["_cand"]).set_index("_cand")
    out = []
    for i, (pol, vals) in enumerate(cands):
        s = summ.loc[i]
        bound = float(s["over_limit_bound_pct"]) / 100.0
        safe = bool(s["contacts"] > 0 and bound <= sp.max_bound and s["n_nonfinite"] == 0)
        tph = float(s["tasks_per_hour"])
        out.append({"policy": pol, "values": vals, "contacts": int(s["contacts"]), "over": int(s["over"]),
                    "bound": bound if math.isfinite(bound) else 1.0, "tasks_per_hour": tph,
                    "tasks_per_hour_95": [float(s["tasks_per_hour_lo"]), float(s["tasks_per_hour_hi"])],
                    "peak_over_limit_max": float(s["peak_over_limit_max"]), "nonfinite": int(s["n_nonfinite"]),
                    "timed_out": int(s["timed_out"]), "safe": safe,
                    "score": -tph if safe else 1.0 + (bound if math.isfinite(bound) else 1.0)})
    return out


def _optimizer(sp: OptSpec):
    from cmaes import CMA

    d = len(sp.axes)
    return CMA(mean=np.full(d, 0.5), sigma=sp.sigma, bounds=np.tile([0.0, 1.0], (d, 1)), seed=sp.seed,
               population_size=sp.population)


def _state_path(out: pathlib.Path) -> pathlib.Path:
    return out / "state.json"


def _load_state(out: pathlib.Path, sp: OptSpec, physics: dict) -> dict:
    """The run's state: new, or this spec's on this physics (backend and the options that change a
    rollout's numbers); anything else in ``out`` is refused."""
    p = _state_path(out)
    if not p.exists():
        spec_file = out / "spec.toml"
        if out.exists() and any(out.iterdir()) and not (spec_file.exists() and spec_file.read_text() == sp.text):
            raise InputError("--out", f"{str(out)!r} holds something else; choose another directory or remove it")
        return {"spec_hash": sp.hash, "name": sp.name, "physics": physics, "anchors": None, "generations": []}
    try:
        st = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise InputError("--out", f"cannot read {p} ({e}); remove the directory to start again") from None
    if st.get("spec_hash") != sp.hash:
        raise InputError("--out", f"{str(out)!r} holds another optimize run; choose another directory or remove it")
    if st.get("physics") != physics:
        raise InputError("--backend", f"{str(out)!r} was run with {st.get('physics')}; resume it with the same "
                                      "backend and --stepping")
    return st


def _save_state(out: pathlib.Path, st: dict) -> None:
    from skinjax.files import atomic_write_text

    atomic_write_text(json.dumps(st, indent=1), _state_path(out))


def _setting_of(sp: OptSpec, rec: dict) -> dict:
    return {"policy": rec["policy"], "reaction": sp.reaction, **sp.fixed, **rec["values"]}


def _export(sp: OptSpec, rec: dict, dest: pathlib.Path, out: pathlib.Path, command: str, backend: str) -> None:
    scen = sorted(set(sp.coverage.scenarios))
    claim = {"max_bound": sp.max_bound, "contacts": rec["contacts"], "over": rec["over"],
             "over_limit_bound_pct": 100.0 * rec["bound"], "tasks_per_hour": rec["tasks_per_hour"], "scenarios": scen}
    sim = {k: v for k, v in setting.sim_entries(dataclasses.asdict(sp.cfg)).items()
           if v != getattr(type(sp.cfg)(), k)}
    prov = {"run": str(out), "command": command, "git_revision": _git_revision() or "", "backend": backend}
    setting.write(dest, _setting_of(sp, rec), claim, sim, prov)


def _best(recs: list[dict]) -> dict | None:
    safe = [r for r in recs if r["safe"]]
    return max(safe, key=lambda r: r["tasks_per_hour"]) if safe else None


def _git_revision() -> str | None:
    from skinjax.sweeps import runner

    return runner.git_revision()  # only where this package's directory tops its git tree


def run(path: str, out: str | None = None, backend: str | None = None, options: dict | None = None,
        verify_contacts: int | None = None, command: str = "") -> dict:
    """Run (or resume) an optimize spec into ``out``; returns the report (also ``report.json``/``.md``)."""
    from skinjax.files import atomic_write_csv, atomic_write_text, check_dir
    from skinjax.progress import bar as progress_bar

    sp = load(path)
    out_dir = check_dir(pathlib.Path(out) if out else DEFAULT_OUT / sp.name, "--out")
    cov = coverage_frame(sp)
    n = len(cov)
    vc = 2 * n if verify_contacts is None else verify_contacts
    if isinstance(vc, bool) or not isinstance(vc, int) or not 1 <= vc <= 1_000_000:
        raise InputError("--verify-contacts", f"must be an integer in [1, 1000000] (got {vc!r})")
    from skinjax.sweeps import runner

    b = backends.get(backend).name  # before the directory is made
    options = dict(options or {})
    if "stepping" not in options:  # the default; a run begun before it resumes with its own
        options["stepping"] = backends.default_stepping(b, options)
        try:
            was = json.loads(_state_path(out_dir).read_text()).get("physics", {})
        except (OSError, ValueError, AttributeError):  # none yet, or damaged: _load_state names it
            was = {}
        if isinstance(was, dict) and was.get("backend") == b and was.get("stepping", "uniform") != options["stepping"]:
                options["stepping"] = was.get("stepping", "uniform")
                print(f"{out_dir}: resuming with --stepping {options['stepping']}, the stepping this run began with")
    physics = {"backend": b, **runner._physics_options(options, sp.cfg, b)}
    st = _load_state(out_dir, sp, physics)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(sp.text, out_dir / "spec.toml")
    total = (len(ANCHORS) * len(sp.anchor_speeds) + sp.generations * sp.population) * n
    done = (len(st["anchors"] or []) + sum(len(g) for g in st["generations"])) * n
    with progress_bar(total, f"optimize {sp.name}", initial=done) as bar:  # a line per generation without a tty
        def progress(base):
            return lambda k: bar.update(base + k - bar.n)

        if st["anchors"] is None:
            cands = [(pol, {"v_max_m_s": v}) for pol in ANCHORS for v in sp.anchor_speeds]
            st["anchors"] = evaluate(sp, cov, cands, backend, options, progress(bar.n))
            _save_state(out_dir, st)
            bar.chunk_done()
        opt = _optimizer(sp)
        for g in range(sp.generations):
            xs = [opt.ask() for _ in range(sp.population)]
            if g < len(st["generations"]):  # resumed: the stored generation, told again
                recs = st["generations"][g]
                xs = [np.asarray(r["x"]) for r in recs]
            else:
                recs = evaluate(sp, cov, [(sp.policy, decode(sp, x)) for x in xs], backend, options,
                                progress(bar.n))
                for r, x in zip(recs, xs):
                    r["x"] = [float(u) for u in x]
                st["generations"].append(recs)
                _save_state(out_dir, st)
                bar.chunk_done()
            opt.tell([(x, r["score"]) for x, r in zip(xs, recs)])
    found = _best([r for g in st["generations"] for r in g])
    anchor = _best(st["anchors"])
    rep = {"name": sp.name, "policy": sp.policy, "reaction": sp.reaction, "max_bound": sp.max_bound,
           "contacts_per_candidate": n, "candidates": sp.generations * sp.population,
           "searched": [a.name for a in sp.axes], "found": found, "best_anchor": anchor,
           "safe_candidates": sum(r["safe"] for g in st["generations"] for r in g),
           "safe_anchors": sum(r["safe"] for r in st["anchors"])}
    vpath = out_dir / "verify.json"
    ident = {"spec_hash": sp.hash, "physics": physics, "contacts": vc}
    verified = json.loads(vpath.read_text()) if vpath.exists() else {}
    if verified.get("run") != ident:  # another verify (contacts, physics) or an older file: done again
        verified = {"run": ident}
    for key, rec in (("found", found), ("best_anchor", anchor)):
        if rec is None or key in verified:
            continue
        dest = out_dir / f"{key}_setting.toml"
        _export(sp, rec, dest, out_dir, command, b)
        with progress_bar(vc, f"verify {key}") as bar:
            rc, vr = setting.verify(str(dest), contacts=vc, backend=backend, options=options,
                                    progress=lambda k, bar=bar: bar.update(k - bar.n))
            bar.chunk_done()
        verified[key] = vr
        atomic_write_text(json.dumps(verified, indent=1), vpath)
    rep["verify"] = {k: v for k, v in verified.items() if k != "run"}
    verified = rep["verify"]
    f, a = verified.get("found"), verified.get("best_anchor")
    rep["gain_after_verify"] = (f["tasks_per_hour"] / a["tasks_per_hour"]
                                if f and a and f["holds"] and a["holds"] else None)
    # the two verified tasks/h intervals (95 %) overlapping: the gain, either way, is within the noise
    ends = np.array([f["tasks_per_hour_95"], a["tasks_per_hour_95"]], float) if f and a else np.full((2, 2), np.nan)
    rep["gain_within_noise"] = (bool(ends[0, 0] <= ends[1, 1] and ends[1, 0] <= ends[0, 1])
                                if rep["gain_after_verify"] is not None and np.all(np.isfinite(ends)) else None)
    # beaten: the found setting holds and the best anchor does not, or both hold and the found one's
    # tasks/h are higher beyond the noise (their 95 % intervals apart)
    rep["beats_anchors"] = bool(f and f["holds"] and (not a or not a["holds"] or (
        rep["gain_after_verify"] > 1 and rep["gain_within_noise"] is False)))
    atomic_write_text(json.dumps(rep, indent=1), out_dir / "report.json")
    atomic_write_text(report_md(rep, st), out_dir / "report.md")
    rows = [{"generation": g, "policy": r["policy"], **r["values"], **{k: r[k] for k in (
        "contacts", "over", "bound", "tasks_per_hour", "peak_over_limit_max", "safe")}}
            for g, recs in enumerate(st["generations"]) for r in recs]
    rows += [{"generation": -1, "policy": r["policy"], **r["values"], **{k: r[k] for k in (
        "contacts", "over", "bound", "tasks_per_hour", "peak_over_limit_max", "safe")}} for r in st["anchors"]]
    atomic_write_csv(pd.DataFrame(rows), out_dir / "candidates.csv")
    rep["dir"] = str(out_dir)
    return rep


def _line(rec: dict | None, vr: dict | None) -> str:
    if rec is None:
        return "| none safe | | | | |"
    vals = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in rec["values"].items())
    ver = (f"{vr['over']} of {vr['contacts']}, bound {100 * vr['over_limit_bound']:.2f} %, "
           f"{vr['tasks_per_hour']:.1f} tasks/h ({vr['tasks_per_hour_95'][0]:.0f}-{vr['tasks_per_hour_95'][1]:.0f}), "
           f"{'holds' if vr['holds'] else 'DOES NOT HOLD'}") if vr else "not run"
    return (f"| {rec['policy']}: {vals} | {rec['over']} of {rec['contacts']} | {100 * rec['bound']:.2f} % | "
            f"{rec['tasks_per_hour']:.1f} | {ver} |")


def report_md(rep: dict, st: dict) -> str:
    v = rep.get("verify", {})
    gain = rep["gain_after_verify"]
    lines = [f"# optimize {rep['name']}", "",
             f"{rep['policy']} / {rep['reaction']}, searched {', '.join(rep['searched'])}; safe = 95 % bound on "
             f"P(contact over the limit) at most {100 * rep['max_bound']:g} % over {rep['contacts_per_candidate']} "
             f"contacts a candidate (the same for every candidate). {rep['candidates']} candidates "
             f"({rep['safe_candidates']} safe) against the four policies at their defaults over "
             f"{len(st['anchors']) // len(ANCHORS)} speeds ({rep['safe_anchors']} safe). docs/method.md §16.2.", "",
             "| setting | over (search) | bound | tasks/h | verify (fresh contacts) |", "|---|---|---|---|---|",
             "| **found**, " + _line(rep["found"], v.get("found"))[2:],
             "| **best anchor**, " + _line(rep["best_anchor"], v.get("best_anchor"))[2:], "",
             (f"After verify the found setting makes {gain:.3f}x the best anchor's tasks per hour"
              + ("; their 95 % intervals of tasks/h overlap, so the difference is within the noise of "
                 f"{v['found']['contacts']} contacts." if rep["gain_within_noise"] else
                 "; their 95 % intervals of tasks/h do not overlap." if rep["gain_within_noise"] is False else
                 "; too few contacts for an interval.") if gain else
              "No gain is stated: " + ("the found setting did not hold its bound on fresh contacts."
                                       if v.get("found") and not v["found"]["holds"] else
                                       "the anchor did not hold its bound, or nothing safe was found.")), ""]
    return "\n".join(lines)
