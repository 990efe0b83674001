"""Convergence of the physics time step and solver settings (writes results/bench/convergence.json and .md).

Reference: MuJoCo C (float64) at a 0.1 ms time step (100 substeps per 10 ms control tick, so the
control rate stays 100 Hz), Newton with 100 iterations / 50 line-search iterations, tolerance 1e-12,
line-search tolerance 1e-6. Candidates vary one axis at a time from the default (time step, solver
iterations, line-search iterations, constraint Jacobian, integrator), then the cheapest combinations
of the values that passed on their own axis.

Workload (the same rows and seeds for every setting): the paper grid's contact cases (4 policies x
2 reactions x 9 scenarios at the defaults, 72 rows) plus extreme rows of bench/sweep.py's mixed
workload (v 0.1-1.0 m/s, m_H 0.6-40 kg, k 10-150 N/mm): the rows nearest each corner of that box.

Criterion (docs/method.md §12): per rollout, peak contact force, peak tissue-spring force, reaction
time and total time within 2 % of the reference (worst case over rows; the 95th percentile is
reported too). Float metrics are compared where both runs have a value (reaction time: both
reacted); the integer outcomes (contact, contact pad, detected, n_detections, reacted, timed out,
non-finite) must match exactly, and every row where they differ is counted as a flip. A setting
passes when the worst case of every metric is <= 2 % and it has no flip.

Speed: env-steps/s and simulated rollout-seconds per wall second of the C backend on the workload
(compile excluded), and raw ``mujoco.rollout`` steps/s of the bare model at that setting.

MJX (``--mjx``): the same rows through ``mjx.run`` (float32, the default 0.5 ms step) at the given
Newton / line-search caps, each compared with the float64 reference by the same criterion. The
reference rows are stored in the JSON (``reference_rows``), so a GPU host can reuse them with
``--reference-from`` instead of recomputing the 0.1 ms runs.

    python bench/convergence.py                         # full study (about 15 min on 2 cores)
    python bench/convergence.py --corner-rows 2 --settings default,dt1.0   # quick look
    python bench/convergence.py --reference-from results/bench/convergence.json --settings none \
        --mjx 4/8,2/4,1/4 --out results/bench/convergence_mjx.json      # MJX against it (a GPU)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import subprocess
import sys
import time

import jax
import mujoco
import numpy as np
import pandas as pd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, device_info

from skinjax import params as P, rollout
from skinjax.backends import mujoco_c
from skinjax.model import load_model
from skinjax.policies import POLICIES

CONTROL_DT_S = 0.01
TOL = 0.02  # the 2 % criterion
FLOAT_METRICS = ("peak_contact_force_n", "peak_spring_force_n", "reaction_time_s", "total_time_s")
EXTRA_METRICS = ("impulse_ns", "avoid_distance_m")  # reported, not part of the criterion
OUTCOMES = ("contact", "contact_pad", "detected", "n_detections", "reacted", "timed_out", "nonfinite")

COMPILE_S = [0.0]


def _on_duration(event: str, seconds: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        COMPILE_S[0] += seconds


jax.monitoring.register_event_duration_secs_listener(_on_duration)


@dataclasses.dataclass(frozen=True)
class Setting:
    name: str
    timestep_s: float = 0.0005
    iterations: int = 4
    ls_iterations: int = 8
    tolerance: float = 1e-8  # MuJoCo's defaults
    ls_tolerance: float = 0.01
    jacobian: str = "auto"  # auto = dense for this model (nv = 13 < 60), as MJX
    integrator: str = "implicitfast"
    axis: str = "default"
    coarse_substeps: int = 0  # > 0: phase-adaptive stepping, the contact-free phases at this many steps per tick

    @property
    def substeps(self) -> int:
        n = round(CONTROL_DT_S / self.timestep_s)
        assert abs(n * self.timestep_s - CONTROL_DT_S) < 1e-12, self
        return n

    def option(self) -> dict:
        return {"timestep": self.timestep_s, "iterations": self.iterations, "ls_iterations": self.ls_iterations,
                "tolerance": self.tolerance, "ls_tolerance": self.ls_tolerance, "jacobian": self.jacobian,
                "integrator": self.integrator, "substeps": self.substeps,
                "stepping": "adaptive" if self.coarse_substeps else "uniform",
                "coarse_timestep": CONTROL_DT_S / self.coarse_substeps if self.coarse_substeps else None}


REFERENCE = Setting("reference", timestep_s=0.0001, iterations=100, ls_iterations=50, tolerance=1e-12,
                    ls_tolerance=1e-6, axis="reference")
AXES = [
    Setting("default"),
    *(Setting(f"dt{dt * 1e3:g}", timestep_s=dt, axis="timestep") for dt in (0.00025, 0.001, 0.002)),
    *(Setting(f"it{i}", iterations=i, axis="iterations") for i in (1, 2)),
    *(Setting(f"ls{i}", ls_iterations=i, axis="ls_iterations") for i in (2, 4)),
    Setting("sparse", jacobian="sparse", axis="jacobian"),
    Setting("euler", integrator="euler", axis="integrator"),
    # phase-adaptive stepping (docs/method.md §12.1): the full model at 0.5 ms while a body part is
    # present, the contact-free one at a coarse step otherwise; a coarse step must divide the 10 ms
    # tick (4 ms does not: 2.5 and 3.33 ms stand beside it)
    *(Setting(f"adaptive{CONTROL_DT_S / n * 1e3:.3g}", coarse_substeps=n, axis="adaptive") for n in (10, 5, 4, 3, 2)),
]


def make_model(s: Setting) -> mujoco.MjModel:
    """The committed model with ``s``'s physics options."""
    m, _ = load_model()
    m.opt.timestep = s.timestep_s
    m.opt.iterations = s.iterations
    m.opt.ls_iterations = s.ls_iterations
    m.opt.tolerance = s.tolerance
    m.opt.ls_tolerance = s.ls_tolerance
    m.opt.jacobian = getattr(mujoco.mjtJacobian, f"mjJAC_{s.jacobian.upper()}")
    m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{s.integrator.upper()}")
    return m


def workload(corner_rows: int, pool: int = 4000, seed: int = 0) -> pd.DataFrame:
    """72 paper-grid rows at the defaults + the mixed-workload rows nearest the 8 corners of (v, m_H, k)."""
    paper = P.grid(policy=list(POLICIES), reaction=["stop", "avoid"], scenario=list(P.SCENARIOS))
    paper["set"] = "paper"
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from sweep import workload as mixed

    df = mixed(pool, seed=seed)
    lo, hi = np.array([0.1, 0.6, 10e3]), np.array([1.0, 40.0, 150e3])
    x = (df[["v_max_m_s", "human_mass_kg", "stiffness_n_m"]].to_numpy() - lo) / (hi - lo)
    picked: list[int] = []
    for corner in np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T:
        order = np.argsort(np.linalg.norm(x - corner, axis=1))
        picked += [i for i in order if i not in picked][:corner_rows]
    ext = df.loc[picked].reset_index(drop=True)
    ext["set"] = "extreme"
    out = pd.concat([paper, ext], ignore_index=True)
    return out


def _rows(res, prm) -> tuple[dict, int]:
    """A run's per-row metrics (with ``detected``) and its control ticks in all."""
    met = rollout.results(res.state, prm)
    met["detected"] = np.asarray(res.state.detected)
    return met, int(np.asarray(res.state.ticks).astype(np.int64).sum())


def run_setting(s: Setting, df: pd.DataFrame, nthread: int) -> tuple[dict, dict]:
    cfg = rollout.SimConfig(substeps=s.substeps)
    prm = P.to_params(df.drop(columns=["set"]))
    m = make_model(s)
    orig = mujoco_c._step_fns
    _, meta, chain, step, init, kin = orig(cfg)  # jitted controller for this substep count (cached per cfg)
    # the backend as is, with this setting's model (its kinematics are the nominal model's: the
    # settings change the solver and the step, not the geometry)
    mujoco_c._step_fns = lambda c: (m, meta, chain, step, init, kin)
    COMPILE_S[0] = 0.0
    try:
        t = time.perf_counter()
        res = mujoco_c.run(prm, cfg, nthread=nthread, stepping="adaptive" if s.coarse_substeps else "uniform",
                           coarse_substeps=s.coarse_substeps or None)
        wall = time.perf_counter() - t
    finally:
        mujoco_c._step_fns = orig
    met, ticks = _rows(res, prm)
    run_s = wall - COMPILE_S[0]
    timing = {"wall_s": wall, "compile_s": COMPILE_S[0], "run_s": run_s,
              "env_steps_per_s": ticks * s.substeps / run_s, "sim_s_per_wall_s": ticks * CONTROL_DT_S / run_s}
    return met, timing


def parse_caps(text: str) -> list[str]:
    """``--mjx``: a comma list of "it/ls" (positive integers) or "model"."""
    caps = [c.strip() for c in text.split(",") if c.strip()]
    for c in caps:
        parts = c.split("/")
        if c != "model" and not (len(parts) == 2 and all(x.isdigit() and int(x) >= 1 for x in parts)):
            raise argparse.ArgumentTypeError(f"{c!r} is not it/ls (two integers >= 1) or 'model'")
    return caps


def run_mjx(caps: str, df: pd.DataFrame, impl: str = "jax") -> tuple[dict, dict]:
    """The workload through ``mjx.run`` at the default step with Newton / line-search caps ``caps``
    ("it/ls"; "model" = the model's own)."""
    from skinjax.backends import mjx as mjx_backend

    solver = {} if caps == "model" else dict(zip(("solver_iterations", "ls_iterations"),
                                                  map(int, caps.split("/"))))
    prm = P.to_params(df.drop(columns=["set"]))
    cfg = rollout.SimConfig()
    COMPILE_S[0] = 0.0
    t = time.perf_counter()
    res = mjx_backend.run(prm, cfg, impl=impl, **solver)
    wall = time.perf_counter() - t
    met, ticks = _rows(res, prm)
    return met, {"wall_s": wall, "compile_s": COMPILE_S[0], "run_s": wall - COMPILE_S[0],
                 "env_steps": ticks * cfg.substeps, "impl": impl, "caps": caps}


def reference_rows(met: dict) -> dict:
    """The reference's per-row values, JSON-ready (NaN as None)."""
    return {k: [None if isinstance(v, float) and not np.isfinite(v) else v
                for v in np.asarray(met[k]).tolist()] for k in FLOAT_METRICS + EXTRA_METRICS + OUTCOMES}


def load_reference(path: str, df: pd.DataFrame) -> tuple[dict, dict]:
    """Reference rows and options stored by an earlier run; its workload must be this one."""
    try:
        old = json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"skinjax: error: --reference-from: cannot read {path} ({e.__class__.__name__})")
    if "reference_rows" not in old:
        sys.exit(f"skinjax: error: --reference-from: {path} has no reference_rows (rerun bench/convergence.py)")
    mine = df[["policy", "reaction", "scenario", "seed", "rep"]].to_dict("list")
    if {k: old["workload"][k][:len(df)] for k in mine} != mine:  # --rows takes a prefix
        sys.exit(f"skinjax: error: --reference-from: {path} was made on another workload")
    ref = {k: np.asarray([np.nan if v is None else v for v in vals[:len(df)]])
           for k, vals in old["reference_rows"].items()}
    return ref, old["reference"]


def raw_rollout(s: Setting, nthread: int, batch: int = 64, sim_s: float = 1.0, repeats: int = 3) -> dict:
    """Bare ``mujoco.rollout`` of the model at ``s`` (no controller, no contact): best of ``repeats``."""
    from mujoco import rollout as mj_rollout

    from skinjax.backends.mujoco_c import start_state

    m = make_model(s)
    _, meta = load_model()
    _, s0 = start_state(m, meta)
    steps = round(sim_s / s.timestep_s)
    state = np.tile(s0, (batch, 1))
    ctrl = np.full((batch, steps, m.nu), 0.1)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with mj_rollout.Rollout(nthread=nthread) as r:
        r.rollout([m] * batch, datas, state, ctrl[:, :10], nstep=10)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            r.rollout([m] * batch, datas, state, ctrl, nstep=steps)
            times.append(time.perf_counter() - t)
    dt = min(times)
    return {"steps_per_s": batch * steps / dt, "sim_s_per_wall_s": batch * sim_s / dt, "repeats_s": times}


def _stats(rel: np.ndarray) -> dict:
    if rel.size == 0:
        return {"n": 0, "worst": None, "p95": None}
    return {"n": int(rel.size), "worst": float(rel.max()), "p95": float(np.percentile(rel, 95))}


def compare(ref: dict, cand: dict, df: pd.DataFrame, dt_s: float) -> dict:
    flip = np.zeros(len(df), bool)
    out: dict = {"outcomes": {}}
    for k in OUTCOMES:
        diff = np.asarray(ref[k]) != np.asarray(cand[k])
        out["outcomes"][k] = int(diff.sum())
        flip |= diff
    out["flips"] = int(flip.sum())
    out["flip_rows"] = [
        {"row": int(i), **{c: (v.item() if hasattr(v, "item") else v)
                           for c, v in df.iloc[i][["set", "policy", "reaction", "scenario", "v_max_m_s",
                                                   "human_mass_kg", "stiffness_n_m"]].items()},
         **{f"ref_{k}": np.asarray(ref[k])[i].item() for k in OUTCOMES},
         **{f"cand_{k}": np.asarray(cand[k])[i].item() for k in OUTCOMES}}
        for i in np.nonzero(flip)[0]]
    out["metrics"] = {}
    for k in FLOAT_METRICS + EXTRA_METRICS:
        r, c = np.asarray(ref[k], np.float64), np.asarray(cand[k], np.float64)
        ok = np.isfinite(r) & np.isfinite(c) & (np.abs(r) > 0) & ~flip
        rel = np.abs(c[ok] - r[ok]) / np.abs(r[ok])
        st = _stats(rel)
        if rel.size:
            st["worst_row"] = int(np.nonzero(ok)[0][np.argmax(rel)])
            st["worst_abs"] = float(np.abs(c[ok] - r[ok]).max())
        st["by_set"] = {g: _stats(rel[(df["set"].to_numpy()[ok] == g)]) for g in ("paper", "extreme")}
        out["metrics"][k] = st
    worst = [out["metrics"][k]["worst"] or 0.0 for k in FLOAT_METRICS]
    out["passes"] = bool(max(worst) <= TOL and out["flips"] == 0)
    sets = df["set"].to_numpy()
    out["passes_by_set"] = {g: bool(all((out["metrics"][k]["by_set"][g]["worst"] or 0.0) <= TOL for k in FLOAT_METRICS)
                                    and not flip[sets == g].any()) for g in ("paper", "extreme")}
    # Reaction time = detection (tick end) - contact onset (end of the first substep in contact), so
    # its error is bounded below by the onset's resolution, one substep of either run. Reported
    # beside the criterion, not used by it: reaction time within max(2 %, dt + dt_ref).
    r, c = (np.asarray(x["reaction_time_s"], np.float64) for x in (ref, cand))
    ok = np.isfinite(r) & np.isfinite(c) & ~flip
    slack = np.maximum(TOL * np.abs(r[ok]), dt_s + REFERENCE.timestep_s)
    out["reaction_time_within_resolution"] = bool(np.all(np.abs(c[ok] - r[ok]) <= slack + 1e-7))
    out["passes_resolution_aware"] = bool(max(worst[:2] + worst[3:]) <= TOL and out["flips"] == 0
                                          and out["reaction_time_within_resolution"])
    return out


def as_good_as(e: dict, base: dict) -> bool:
    """Every metric's worst case within max(2 %, 1.1 x the default's) and no more flips than the default."""
    return bool(e["flips"] <= base["flips"] and all(
        (e["metrics"][k]["worst"] or 0.0) <= max(TOL, 1.1 * (base["metrics"][k]["worst"] or 0.0))
        for k in FLOAT_METRICS))


def combos(axis_results: dict[str, dict]) -> list[Setting]:
    """Combinations of the cheaper values that held on their own axis, cheapest first. An axis value
    'holds' if it passes, or, where the default itself fails, if it is as good as the default."""
    base = axis_results["default"]
    holds = {n for n, r in axis_results.items() if r["passes"] or (not base["passes"] and as_good_as(r, base))}
    dts = sorted({s.timestep_s for s in AXES if s.name in holds and s.axis in ("timestep", "default")}, reverse=True)
    its = sorted({s.iterations for s in AXES if s.name in holds and s.axis in ("iterations", "default")})
    lss = sorted({s.ls_iterations for s in AXES if s.name in holds and s.axis in ("ls_iterations", "default")})
    out = []
    for dt in dts:
        for it in its:
            for ls in lss:
                if sum([dt != 0.0005, it != 4, ls != 8]) >= 2 and dt >= 0.0005:
                    out.append(Setting(f"dt{dt * 1e3:g}_it{it}_ls{ls}", timestep_s=dt, iterations=it,
                                       ls_iterations=ls, axis="combination"))
    # cost ~ physics steps x solver work: fewer substeps first, then fewer iterations
    out.sort(key=lambda s: (s.substeps, s.iterations, s.ls_iterations))
    return out


def machine() -> dict:
    info = device_info()
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        fields = dict(line.split(":", 1) for line in lscpu.splitlines() if ":" in line)
        info["cpu_model"] = fields.get("Model name", "").strip()
        info["cpu_cores"] = fields.get("CPU(s)", "").strip()
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        root = pathlib.Path(__file__).resolve().parents[1]
        info["git_rev"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                         timeout=10).stdout.strip()
        info["git_dirty"] = bool(subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True,
                                                text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def pct(x) -> str:
    return "—" if x is None else f"{100 * x:.2f}"


def _error_cells(e: dict) -> list[str]:
    """Worst / p95 of each criterion metric (reaction time with its worst absolute error, ms), then
    flips and the three pass columns."""
    cells = [f"{pct(e['metrics'][k]['worst'])} / {pct(e['metrics'][k]['p95'])}" for k in FLOAT_METRICS]
    if e["metrics"]["reaction_time_s"].get("worst_abs") is not None:
        cells[2] += f" ({1e3 * e['metrics']['reaction_time_s']['worst_abs']:.2f})"
    yes = lambda b: "yes" if b else "no"
    return cells + [str(e["flips"]), yes(e["passes"]), yes(e["passes_resolution_aware"]),
                    yes(e["passes_by_set"]["paper"])]


def _summary(name: str, e: dict, seconds: float) -> str:
    return (f"{name} {({k: (pct(v['worst']), pct(v['p95'])) for k, v in e['metrics'].items()})} flips {e['flips']} "
            f"pass {e['passes']} pass(res.) {e['passes_resolution_aware']} {seconds:.1f}s")


def markdown(out: dict) -> str:
    lines = [
        "# Physics convergence (bench/convergence.py)", "",
        f"Reference: {out['reference']['option']}. Rows: {out['rows']} ({out['rows_paper']} paper grid + "
        f"{out['rows'] - out['rows_paper']} extreme mixed). Machine: {out['machine'].get('cpu_model')} x "
        f"{out['machine'].get('cpu_cores')}, rev {out['machine'].get('git_rev', '')[:10]}.", "",
        "Errors relative to the reference, worst / 95th percentile over rows (%); flips = rows whose integer "
        "outcome differs; pass = every worst case <= 2 % and no flip; pass (res.) = the same with the reaction "
        "time allowed max(2 %, dt + 0.1 ms), its onset resolution; pass (paper rows) = the criterion on the 72 "
        "paper-grid rows only; speed-up = C-backend run time of the default / "
        "this setting (compile excluded).", "",
        "| setting | dt (ms) | it | ls | jac | integrator | contact-sensor force | spring force (peak_force_n) "
        "| reaction time (worst abs, ms) | total time | flips | pass | pass (res.) | pass (paper rows) "
        "| C env-steps/s | C sim-s/s | raw steps/s | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    base = out["settings"]["default"]["timing"]["run_s"] if "default" in out["settings"] else None
    for name, r in out["settings"].items():
        o, e, t = r["option"], r.get("errors"), r["timing"]
        cells = _error_cells(e) if e else ["ref"] * len(FLOAT_METRICS) + ["—"] * 4
        lines.append(
            f"| {name} | {o['timestep'] * 1e3:g} | {o['iterations']} | {o['ls_iterations']} | {o['jacobian']} | "
            f"{o['integrator']} | " + " | ".join(cells) + f" | {t['env_steps_per_s']:.3g} | "
            f"{t['sim_s_per_wall_s']:.3g} | {r['raw']['steps_per_s']:.3g} | {base / t['run_s']:.2f} |")
    if out["settings"]:
        lines += ["", f"Passing (2 % worst case, no flip): {out.get('passing') or 'none'}. As good as the default "
                  f"(worst within max(2 %, 1.1 x default's), no more flips): "
                  f"{out.get('as_good_as_default') or 'none'}.", "", f"Chosen: {out.get('chosen')}", ""]
        if "chosen_coarse" in out:
            lines += ["Phase-adaptive stepping (`adaptiveN`: N ms contact-free step, the full model at 0.5 ms while "
                      f"a body part is present): holding the default's errors: {out['adaptive_holding'] or 'none'}; "
                      f"chosen coarse step: {out['chosen_coarse']}.", ""]
    if out.get("mjx"):
        lines += ["## MJX (float32, 0.5 ms) against the same reference", "",
                  f"Device: {out['machine'].get('device')}.", "",
                  "| caps (it / ls) | impl | contact-sensor force | spring force (peak_force_n) | reaction time "
                  "(worst abs, ms) | total time | flips | pass | pass (res.) | pass (paper rows) | wall s (compile) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for caps, r in out["mjx"].items():
            t = r["timing"]
            lines.append(f"| {caps} | {t['impl']} | " + " | ".join(_error_cells(r["errors"]))
                         + f" | {t['wall_s']:.0f} ({t['compile_s']:.0f}) |")
        lines.append("")
    return "\n".join(lines)


def write(out: dict, path: str) -> None:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1, default=float))
    md = markdown(out)
    path.with_suffix(".md").write_text(md)
    print(md)
    print(path)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--corner-rows", type=int, default=6, help="mixed-workload rows per corner of (v, m_H, k)")
    ap.add_argument("--settings", default="", help="comma list of setting names (default: all axes + combos)")
    ap.add_argument("--max-combos", type=int, default=3)
    ap.add_argument("--nthread", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=str(RESULTS / "convergence.json"))
    ap.add_argument("--reference-from", default="", help="reuse the reference rows of this earlier JSON")
    ap.add_argument("--mjx", type=parse_caps, default=[],
                    help="comma list of MJX Newton/line-search caps (e.g. 4/8,1/4; 'model' = the model's), each run "
                    "on MJX and compared with the reference")
    ap.add_argument("--mjx-impl", default="jax", choices=("jax", "warp"))
    ap.add_argument("--rows", type=int, default=0, help="only the first N rows (a quick look; 0 = all)")
    args = ap.parse_args()
    df = workload(args.corner_rows)
    if args.rows > 0:
        df = df.iloc[:args.rows].reset_index(drop=True)
    out = {"command": " ".join(["python bench/convergence.py"] + sys.argv[1:]), "machine": machine(),
           "rows": len(df), "rows_paper": int((df["set"] == "paper").sum()), "tolerance": TOL,
           "metrics": list(FLOAT_METRICS), "extra_metrics": list(EXTRA_METRICS), "outcomes": list(OUTCOMES),
           "workload": df[["set", "policy", "reaction", "scenario", "v_max_m_s", "human_mass_kg", "stiffness_n_m",
                           "seed", "rep"]].to_dict("list")}
    wanted = [s for s in args.settings.split(",") if s]
    if args.reference_from:
        ref, out["reference"] = load_reference(args.reference_from, df)
        out["reference"]["from"] = args.reference_from
    else:
        ref, t = run_setting(REFERENCE, df, args.nthread)
        out["reference"] = {"option": REFERENCE.option(), "timing": t, "raw": raw_rollout(REFERENCE, args.nthread),
                            "contacts": int(np.sum(ref["contact"])), "detected": int(np.sum(ref["detected"])),
                            "reacted": int(np.sum(ref["reacted"]))}
        print("reference", out["reference"]["timing"], flush=True)
    out["reference_rows"] = reference_rows(ref)
    out["settings"] = {}
    out["mjx"] = {}
    for caps in args.mjx:
        met, timing = run_mjx(caps, df, args.mjx_impl)
        e = compare(ref, met, df, AXES[0].timestep_s)
        out["mjx"][caps] = {"timing": timing, "errors": e}
        print(_summary(f"mjx {caps}", e, timing["wall_s"]), flush=True)
    if wanted == ["none"]:  # MJX only
        write(out, args.out)
        return

    def one(s: Setting) -> dict:
        met, timing = run_setting(s, df, args.nthread)
        r = {"axis": s.axis, "option": s.option(), "timing": timing, "raw": raw_rollout(s, args.nthread),
             "errors": compare(ref, met, df, s.timestep_s)}
        out["settings"][s.name] = r
        print(_summary(s.name, r["errors"], timing["run_s"]), flush=True)
        return r

    settings = [s for s in AXES if not wanted or s.name in wanted]
    if "default" not in [s.name for s in settings]:
        settings.insert(0, AXES[0])
    for s in settings:
        one(s)
    if not wanted:
        tried = 0
        for s in combos({n: r["errors"] for n, r in out["settings"].items()}):
            if tried >= args.max_combos:
                break
            tried += 1
            e = one(s)["errors"]
            if e["passes"] or (not out["settings"]["default"]["errors"]["passes"]
                               and as_good_as(e, out["settings"]["default"]["errors"])):
                break
    passing = [(n, r) for n, r in out["settings"].items() if r["errors"]["passes"]]
    default_run = out["settings"]["default"]["timing"]["run_s"]
    cheaper = [(n, r) for n, r in passing if r["timing"]["run_s"] < default_run * 0.97]
    # cost order: physics steps per tick x solver work, the quantity the setting controls
    key = lambda nr: (nr[1]["option"]["substeps"], nr[1]["option"]["iterations"], nr[1]["option"]["ls_iterations"])
    out["passing"] = [n for n, _ in passing]
    base = out["settings"]["default"]["errors"]
    out["as_good_as_default"] = [n for n, r in out["settings"].items()
                                 if n != "default" and as_good_as(r["errors"], base)]
    out["chosen"] = (min(cheaper, key=key)[0] if cheaper and not all(
        out["settings"][n]["axis"] == "adaptive" for n, _ in cheaper) else "default (nothing cheaper passes)")
    # adaptive stepping: the coarsest contact-free step that holds the default's errors (as_good_as)
    holding = [n for n in out["as_good_as_default"] if out["settings"][n]["axis"] == "adaptive"]
    out["adaptive_holding"] = holding
    out["chosen_coarse"] = (max(holding, key=lambda n: out["settings"][n]["option"]["coarse_timestep"])
                            if holding else "none holds")
    write(out, args.out)


if __name__ == "__main__":
    main()
