"""The paper's experiment: 4 policies x 2 reactions x 9 scenarios x N repetitions, and its run.

Every rollout goes to parquet (resumable); ``reproduce`` then writes the tables beside the
paper's, the figures and ``report.md``.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time
from collections.abc import Sequence

import pandas as pd

from skinjax import defaults as D, files, params as P
from skinjax.errors import InputError
from skinjax.policies import POLICIES
from skinjax.rollout import PAPER_REACTIONS, SimConfig

DEFAULT_OUT = pathlib.Path("runs/paper")  # the committed results/paper only when --out names it
DEFAULT_REPS = 10  # as in the paper
MUJOCO_CHUNK = 144  # rollouts per resumable chunk on the CPU; MJX runs the whole grid as one batch


def contact_types(paper_compat: bool) -> tuple[str, ...]:
    """The contact types a mode's run reports (``config.Variant.contact_types``): the paper's static
    obstacle is a quasi-static contact; the default run reports both types, the free body part
    (transient) first (docs/method.md §3)."""
    return SimConfig(paper_compat=paper_compat).variant.contact_types


def check_reps(reps: int) -> None:
    if not 1 <= reps <= 10_000:
        raise InputError("--reps", f"must be in [1, 10000] (got {reps})")


def resolve_backend(backend: str | None) -> str:
    """``backend`` or the machine's default; an unknown one is an ``InputError``."""
    from skinjax import backends

    return backends.get(backend).name


def add_wall_clock(clock: pathlib.Path, seconds: float) -> float:
    """Add ``seconds`` to the simulation wall time kept in ``clock`` (summed over invocations; a
    damaged file restarts at 0) and return the sum."""

    try:
        before = float(json.loads(clock.read_text())) if clock.exists() else 0.0
    except (ValueError, TypeError, OSError):
        print(f"skinjax: note: {clock} is damaged; the wall time restarts at 0", file=sys.stderr)
        before = 0.0
    files.atomic_write_text(json.dumps(before + seconds), clock)
    return before + seconds


def experiment_grid(reps: int, scenarios=P.SCENARIOS, policies=tuple(POLICIES),
                    contact_types: Sequence[str] = ("transient",), skin_model: str = "force") -> pd.DataFrame:
    """One row per rollout: every contact type x policy x reaction x scenario x repetition."""
    df = P.grid(contact_type=list(contact_types), policy=list(policies), reaction=list(PAPER_REACTIONS),
                scenario=list(scenarios), rep=list(range(reps)), skin_model=skin_model)
    # clamping is judged against the hand's quasi-static limit; the policies keep the paper's F_lim
    df.loc[df["contact_type"] == "quasi_static", "region_force_limit_n"] = D.QUASI_STATIC_FORCE_LIMIT_N
    return df


def run_experiment(grid: pd.DataFrame, out: pathlib.Path, cfg: SimConfig, backend: str,
                   chunk_size: int = 0) -> pd.DataFrame:
    """Run ``grid`` resumably under ``out/rollouts`` and write every row to ``out/rollouts.parquet``."""
    from skinjax import backends
    from skinjax.sweeps import runner

    chunk = chunk_size or (len(grid) if backends.get(backend).whole_grid else MUJOCO_CHUNK)
    res = runner.run_resumable(grid, out / "rollouts", cfg, backend, chunk_size=chunk, desc="reproduce")
    files.atomic_write_parquet(res, out / "rollouts.parquet")
    return res


def threshold_traces(cfg: SimConfig, policies=tuple(POLICIES)) -> dict:
    """One undisturbed run of each policy on MuJoCo C with per-tick levels."""
    from skinjax import backends

    df = P.grid(policy=list(policies), scenario="none")
    res = backends.run_mujoco(P.to_params(df, cfg), cfg, trace=True)
    return {pol: {"t_s": res.traces["t_s"][i], "levels": res.traces["levels"][i]} for i, pol in enumerate(policies)}


def check_chunk_size(chunk_size: int) -> None:
    if not 0 <= chunk_size <= 1_000_000:
        raise InputError("--chunk-size", f"must be in [1, 1000000], or 0 for the backend's default (got {chunk_size})")


def _checked(items: Sequence[str] | None, allowed: Sequence[str], field: str) -> list[str]:
    if items is None:
        return list(allowed)
    if not items:
        raise InputError(field, f"names none; give a comma-separated subset of {', '.join(allowed)} or all")
    for s in items:
        if s not in allowed:
            raise InputError(field, f"unknown {s!r}; choose from {', '.join(allowed)}")
    return list(items)


def _command(reps, paper_compat, backend, scenarios, policies, out, beside=None) -> str:
    """The ``skinjax reproduce`` command line that repeats this run (for the report)."""
    flags = ([f"--reps {reps}"] if reps != DEFAULT_REPS else []) + (["--paper-compat"] if paper_compat else [])
    flags += [f"--backend {backend}"] if backend else []
    flags += [f"--scenarios {','.join(scenarios)}"] if scenarios is not None else []
    flags += [f"--policies {','.join(policies)}"] if policies is not None else []
    flags += [f"--out {out}"] if out else []
    flags += [f"--beside {beside}"] if beside is not None else []
    return " ".join(["skinjax reproduce"] + flags)


def _beside_dir(beside, paper_compat: bool, out_dir: pathlib.Path) -> tuple[pathlib.Path | None, bool]:
    """The default run to put beside a paper-compatible report, and whether the user named it."""
    if beside is None:  # a finished default run next to the output (results/paper beside results/paper-compat)
        for d in (out_dir.parent / DEFAULT_OUT.name, DEFAULT_OUT):
            if paper_compat and (d / "rollouts.parquet").exists() and d.resolve() != out_dir.resolve():
                return d, False
        return None, False
    d = pathlib.Path(beside)
    if not paper_compat:
        raise InputError("--beside", "only a --paper-compat report puts the default run beside it")
    if not (d / "rollouts.parquet").is_file():
        raise InputError("--beside", f"{d} holds no finished run (no rollouts.parquet); run `skinjax reproduce` first")
    if d.resolve() == out_dir.resolve():
        raise InputError("--beside", "is the output directory itself; name the default run's directory")
    return d, True


def default_tables(run_dir: pathlib.Path, contact_type: str, policies, scenarios) -> tuple[dict, int]:
    """The paper's tables of a finished default run (its finite ``contact_type`` rows of these
    ``policies`` and ``scenarios``, force-based skin) and their row count; bad input is an
    ``InputError`` before anything is simulated."""
    from skinjax.paper import tables
    from skinjax.sweeps import runner

    path = run_dir / "rollouts.parquet"
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # a damaged file is bad input, not a crash
        raise InputError("--beside", f"cannot read {path}: {type(e).__name__}") from None
    need = {"contact_type", "policy", "scenario", "nonfinite", "skin_model"}
    if not need <= set(df.columns):
        raise InputError("--beside", f"{path} lacks columns {sorted(need - set(df.columns))}")
    if (df["skin_model"] != "force").any():
        raise InputError("--beside", f"{path} is not a default run (it has the authors' distance skin)")
    df = runner.finite_rows(df)
    df = df[(df.contact_type == contact_type) & df.policy.isin(policies) & df.scenario.isin(scenarios)]
    if df.empty:
        raise InputError("--beside", f"{path} has no finite {contact_type} rows of these policies and scenarios")
    try:
        return tables.all_tables(df), len(df)
    except KeyError as e:
        raise InputError("--beside", f"{path} lacks column {e}") from None


def reproduce(*, reps: int = DEFAULT_REPS, backend: str | None = None, paper_compat: bool = False,
              out: str | pathlib.Path | None = None, scenarios: Sequence[str] | None = None,
              policies: Sequence[str] | None = None, chunk_size: int = 0, figures: bool = True,
              beside: str | pathlib.Path | None = None) -> dict[str, pd.DataFrame]:
    """Run (or resume) the experiment and write rollouts, tables (CSV), figures and ``report.md``.

    ``scenarios`` / ``policies`` default to all 9 / all 4; ``out`` to ``runs/paper`` (or
    ``runs/paper-compat``; the committed ``results/paper`` only when named); ``backend`` to the
    machine's default; ``chunk_size`` 0 to the backend's. ``beside``: a default run's directory whose
    tables (same contact type) join a paper-compatible report as ``default_*`` columns (default: a
    finished ``paper`` run beside the output directory, else ``runs/paper``). Bad input raises
    ``InputError`` before anything is simulated. Returns the tables.
    """
    from skinjax.paper import figures as figs, report, tables
    from skinjax.sweeps import runner

    check_reps(reps)
    out_dir = pathlib.Path(out) if out else (DEFAULT_OUT.with_name(DEFAULT_OUT.name + "-compat")
                                             if paper_compat else DEFAULT_OUT)
    files.check_dir(out_dir, "--out")  # checked, not yet made: a refusal below writes nothing
    check_chunk_size(chunk_size)
    scens = _checked(scenarios, P.SCENARIOS, "--scenarios")
    pols = _checked(policies, tuple(POLICIES), "--policies")
    beside_dir, named = _beside_dir(beside, paper_compat, out_dir)
    beside_tabs = None
    if beside_dir is not None:
        try:
            beside_tabs = default_tables(beside_dir, contact_types(True)[0], pols, scens)
        except InputError:
            if named:
                raise
            beside_dir = None  # results/paper found but unusable: the report goes without it
    backend_used = resolve_backend(backend)
    cfg = SimConfig(paper_compat=paper_compat)
    runner.check_writable(out_dir)  # the input is accepted: make the directory
    t0 = time.time()
    types = cfg.variant.contact_types
    # paper-compat is the authors' simulation, their simulated skin included (docs/method.md §14)
    grid = experiment_grid(reps, scens, pols, types, cfg.variant.skin_model)
    res = run_experiment(grid, out_dir, cfg, backend_used, chunk_size)
    # the simulation's wall time summed over the invocations that ran chunks (a resumed run that
    # found every chunk on disk adds ~0), kept beside the chunks
    sim_s = add_wall_clock(out_dir / "rollouts" / "wall_s.json", time.time() - t0)
    good = runner.finite_rows(res)
    by_type = {t: good[good["contact_type"] == t] for t in types}
    tabs = tables.all_tables(by_type[types[0]])  # the paper's tables and figures: the first type
    others = {t: tables.all_tables(by_type[t]) for t in types[1:]}
    default_run = None
    if beside_tabs is not None:
        tabs = tables.beside(tabs, beside_tabs[0])
        default_run = {"dir": str(beside_dir), "n_rollouts": beside_tabs[1]}
    for name, t in tabs.items():
        files.atomic_write_text(t.to_csv(index=False), out_dir / f"{name}.csv")
    for typ, tt in others.items():
        for name, t in tt.items():
            files.atomic_write_text(t.to_csv(index=False), out_dir / f"{name}_{typ}.csv")
    meta = {"default_run": default_run,
            "command": _command(reps, paper_compat, backend, scenarios, policies, out_dir if out else None, beside),
            "backend": backend_used, "paper_compat": paper_compat, "reps": reps, "contact_types": types,
            "n_rollouts": len(res), "n_nonfinite": int(res.nonfinite.sum()), "wall_s": sim_s,
            "reaction_force_correlation": tables.reaction_force_correlation(by_type[types[0]]),
            "others": {t: {"tables": others[t], "reaction_force_correlation":
                           tables.reaction_force_correlation(by_type[t])} for t in others}}
    if figures:
        figs.write_figures(out_dir, tabs, threshold_traces(cfg, pols))
    report.write_report(out_dir, by_type[types[0]], tabs, meta)
    print(tabs["total_time"].round(2).to_string(index=False))
    print(f"wrote {out_dir}/report.md ({len(res)} rollouts, {time.time() - t0:.0f} s)")
    return tabs
