"""The successor paper's experiment as a study: ``skinjax reproduce --study sensitivity``
(docs/method.md §15.6).

Every detected contact is judged (reaction DECIDE, §15.4) in three modes: FACTORY (no estimate:
always stop), FIXED MASS (half the moving mass up to the hit link) and ADAPTIVE MASS (the Khatib
mass), at three TCP speeds, on each robot: the UR10e with its skin and the KUKA iiwa 14 with
external joint torques. The task is the pick-and-place of §2; a contact in its downward leg (−z)
is a clamp against a fixed support (quasi-static), the others are transient. Rollouts go to
parquet per robot (resumable); the tables and ``report.md`` compare the modes.
"""
from __future__ import annotations

import dataclasses
import pathlib
import time
from collections.abc import Sequence

import numpy as np
import pandas as pd

from skinjax import defaults as D, files, params as P
from skinjax.errors import InputError
from skinjax.rollout import SimConfig

STUDIES = ("sensitivity",)
DEFAULT_OUT = pathlib.Path("runs/study-sensitivity")  # results/study-sensitivity only when --out names it
DEFAULT_REPS = 100  # per mode, speed and scenario: the successor's 100 repetitions per mode
SPEEDS_M_S = (0.2, 0.4, 0.6)
# mode -> the policy whose estimate DECIDE judges (§15.4)
MODES = {"factory": "uniform", "fixed_mass": "link_velocity", "adaptive_mass": "effective_mass"}
ROBOTS = ("nominal", "iiwa14")
ROBOT_TITLES = {"nominal": "UR10e (skin)", "iiwa14": "KUKA iiwa 14 (joint torques)"}
MUJOCO_CHUNK = 270  # rollouts per resumable chunk on the CPU


def available_robots() -> tuple[str, ...]:
    """The study's robots this build can simulate (the iiwa needs ``SimConfig.robot``)."""
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    return ROBOTS if "robot" in fields else ROBOTS[:1]


def sim_config(robot: str) -> SimConfig:
    return SimConfig(robot=robot)


NO_PAD_STIFFNESS_N_M = 1e6  # a robot without skin: no pad compliance in series (the column's maximum, §8)


def study_grid(reps: int, speeds: Sequence[float] = SPEEDS_M_S, scenarios: Sequence[str] = P.SCENARIOS,
               robot: str = "nominal") -> pd.DataFrame:
    """One row per rollout: mode x speed x scenario x repetition, all with DECIDE; the downward
    leg's contacts clamp (judged against the quasi-static limit), the others are transient. A
    robot without skin (the iiwa) meets the body part with its bare link: no pad compliance."""
    from skinjax.model.robots import get
    from skinjax.rollout.detection import SENSINGS

    df = P.grid(policy=list(MODES.values()), reaction="decide", v_max_m_s=list(speeds), scenario=list(scenarios),
                rep=list(range(reps)))
    if not SENSINGS[get(robot).sensing].padded:
        df["pad_stiffness_n_m"] = NO_PAD_STIFFNESS_N_M
    clamp = df["scenario"].str.startswith("-z:")
    df["contact_type"] = np.where(clamp, "quasi_static", "transient")
    # the successor judges the quasi-static leg against the quasi-static limit: DECIDE and the result
    df.loc[clamp, ["region_force_limit_n", "force_limit_n"]] = D.QUASI_STATIC_FORCE_LIMIT_N
    df.insert(0, "mode", df["policy"].map({v: k for k, v in MODES.items()}))
    return df


def mode_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per robot, speed and mode (finite rows): the share of rollouts that finished the task, their
    cycle time (task time, no detection penalty; a time-out is not a cycle) and its gain in cycles
    per hour over FACTORY at the same robot and speed, the mean with time-outs at the time limit,
    stops (``n_interruptions``), detections judged "continue" at their onset, and the peak force
    against the row's limit."""
    d = df.assign(peak_over_limit=df["peak_force_n"] / df["region_force_limit_n"],
                  finished_time_s=df["task_time_s"].where(~df["timed_out"].astype(bool)))
    g = d.groupby(["robot", "v_max_m_s", "mode"], sort=False)
    out = g.agg(n=("task_time_s", "size"), finished_pct=("timed_out", lambda s: 100 * (1 - s.mean())),
                cycle_time_s=("finished_time_s", "mean"), mean_time_with_timeouts_s=("task_time_s", "mean"),
                stops=("n_interruptions", "mean"), continued_at_onset=("n_continued", "mean"),
                over_limit_pct=("exceeded_limit", lambda s: 100 * s.mean()),
                peak_over_limit_max=("peak_over_limit", "max")).reset_index()
    factory = out[out["mode"] == "factory"].set_index(["robot", "v_max_m_s"])["cycle_time_s"]
    ref = out.set_index(["robot", "v_max_m_s"]).index.map(factory.to_dict())
    out["gain_over_factory_pct"] = 100.0 * (np.asarray(ref, float) / out["cycle_time_s"] - 1.0)
    order = {m: i for i, m in enumerate(MODES)}
    return out.sort_values(["robot", "v_max_m_s", "mode"], key=lambda s: s.map(order) if s.name == "mode" else s,
                           kind="stable").reset_index(drop=True)


def contact_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per robot, contact type and mode: peak forces against the limits (contacts only)."""
    d = df[df["contact"].astype(bool)]
    d = d.assign(peak_over_limit=d["peak_force_n"] / d["region_force_limit_n"])
    g = d.groupby(["robot", "contact_type", "mode"])
    return g.agg(contacts=("peak_force_n", "size"), limit_n=("region_force_limit_n", "first"),
                 peak_force_mean_n=("peak_force_n", "mean"), peak_force_max_n=("peak_force_n", "max"),
                 peak_over_limit_max=("peak_over_limit", "max"),
                 over_limit_pct=("exceeded_limit", lambda s: 100 * s.mean()),
                 stops=("n_interruptions", "mean"), finished_pct=("timed_out", lambda s: 100 * (1 - s.mean())),
                 ).reset_index()


def _headline(modes: pd.DataFrame, theirs_pct: float) -> str:
    gains = modes[modes["mode"] != "factory"].dropna(subset=["gain_over_factory_pct"])
    if gains.empty:
        return ""
    best = gains.loc[gains["gain_over_factory_pct"].idxmax()]
    return (f"Largest gain in cycles per hour over FACTORY here, over the rollouts that finished: "
            f"{best['gain_over_factory_pct']:.1f} % ({ROBOT_TITLES.get(best['robot'], best['robot'])}, "
            f"{best['v_max_m_s']:g} m/s, {best['mode']}); the successor reports over {theirs_pct:g} % (see below)."
            + _timeouts(modes) + "\n")


def _timeouts(modes: pd.DataFrame) -> str:
    """A sentence on where FACTORY did not finish while a mode that lets contacts pass did."""
    f = modes[modes["mode"] == "factory"].set_index(["robot", "v_max_m_s"])["finished_pct"]
    other = modes[modes["mode"] != "factory"].groupby(["robot", "v_max_m_s"])["finished_pct"].max()
    worse = [(r, v) for (r, v), pct in f.items() if pct < other.get((r, v), pct)]
    if not worse:
        return ""
    where = ", ".join(f"{ROBOT_TITLES.get(r, r)} at {v:g} m/s" for r, v in worse)
    return (f" Time-outs are not cycles: FACTORY finished fewer rollouts than a deciding mode ({where}); it stalls "
            "on a slow clamp (it stops, the clamp releases, it presses and stops again until the 20 s limit), where "
            "a mode that lets the clamp pass finishes by pressing through it (the peaks of the second table).")


def write_report(out_dir: pathlib.Path, modes: pd.DataFrame, contacts: pd.DataFrame, meta: dict) -> None:
    from skinjax.paper import reference_study as ref
    from skinjax.paper.report import markdown_table

    skipped = meta["robots_skipped"]
    text = [
        "# The successor's study: stop or continue (docs/method.md §15.6)\n",
        f"`{meta['command']}`: {meta['n_rollouts']} rollouts ({meta['n_nonfinite']} non-finite, left out), "
        f"{meta['reps']} repetitions per mode, speed and scenario, backend {meta['backend']}, "
        f"{meta['wall_s']:.0f} s of simulation wall time.\n",
        "Reaction DECIDE in three modes (FACTORY: always stop; FIXED MASS: the estimate with half the moving "
        "mass up to the hit link; ADAPTIVE MASS: with the Khatib mass), TCP speeds "
        f"{', '.join(f'{v:g}' for v in meta['speeds'])} m/s, the 9 scenarios of §3 (the −z leg's contacts clamp "
        "against a support, the others are transient), the body part of the defaults (5.6 kg, 75 N/mm; limits "
        f"{D.FORCE_LIMIT_N:g} N transient, {D.QUASI_STATIC_FORCE_LIMIT_N:g} N quasi-static).\n",
        ("" if not skipped else f"Not simulated by this build: {', '.join(skipped)}.\n"),
        "## Cycle time, stops and forces per robot, speed and mode\n",
        "`finished_pct`: rollouts that finished the task within 20 s; `cycle_time_s`: their mean task time "
        "(without the first paper's detection penalty); `mean_time_with_timeouts_s`: the mean with a time-out "
        "counted at 20 s; `stops`: reactions that took effect (`n_interruptions`); `continued_at_onset`: "
        "detections judged \"continue\" at their onset (a later tick may still stop them, §15.4); "
        "`gain_over_factory_pct`: FACTORY's cycle time over this mode's, minus 1 (more cycles per hour).\n",
        markdown_table(modes),
        _headline(modes, ref.HEADLINE_GAIN_PCT),
        "## Peak forces against the limits, contacts only\n",
        markdown_table(contacts),
        ref.COMPARISON,
    ]
    files.atomic_write_text("\n".join(t for t in text if t), out_dir / "report.md")


def _command(reps, backend, robots, out) -> str:
    flags = ["--study sensitivity"] + ([f"--reps {reps}"] if reps != DEFAULT_REPS else [])
    flags += [f"--backend {backend}"] if backend else []
    flags += [f"--robots {','.join(robots)}"] if robots is not None else []
    flags += [f"--out {out}"] if out else []
    return " ".join(["skinjax reproduce"] + flags)


def run(*, reps: int = DEFAULT_REPS, backend: str | None = None, out: str | pathlib.Path | None = None,
        robots: Sequence[str] | None = None, chunk_size: int = 0) -> dict[str, pd.DataFrame]:
    """Run (or resume) the study and write rollouts (per robot), ``modes.csv``, ``contacts.csv``
    and ``report.md``. Bad input raises ``InputError`` before anything is simulated."""
    from skinjax import backends
    from skinjax.paper.experiment import add_wall_clock, check_chunk_size, check_reps, resolve_backend
    from skinjax.sweeps import runner

    check_reps(reps)
    check_chunk_size(chunk_size)
    if robots is not None and not robots:
        raise InputError("--robots", "names no robot; give nominal, iiwa14 or both")
    robots = list(dict.fromkeys(robots)) if robots is not None else None
    backend_used = resolve_backend(backend)
    have = available_robots()
    for r in robots or ():
        if r not in ROBOTS:
            raise InputError("--robots", f"unknown {r!r}; choose from {', '.join(ROBOTS)}")
        if r not in have:
            raise InputError("--robots", f"{r!r} cannot be simulated by this build")
    chosen = list(robots) if robots else list(have)
    out_dir = pathlib.Path(out) if out else DEFAULT_OUT
    runner.check_writable(out_dir)  # every input checked above: only now is the directory made
    t0 = time.time()
    parts = []
    for robot in chosen:
        grid = study_grid(reps, robot=robot)
        chunk = chunk_size or (len(grid) if backends.get(backend_used).whole_grid else MUJOCO_CHUNK)
        res = runner.run_resumable(grid, out_dir / robot / "rollouts", sim_config(robot), backend_used,
                                   chunk_size=chunk, desc=f"study {robot}")
        files.atomic_write_parquet(res, out_dir / robot / "rollouts.parquet")
        parts.append(res.assign(robot=robot))
    sim_s = add_wall_clock(out_dir / "wall_s.json", time.time() - t0)
    all_rows = pd.concat(parts, ignore_index=True)
    good = runner.finite_rows(all_rows)
    tabs = {"modes": mode_table(good), "contacts": contact_table(good)}
    for name, t in tabs.items():
        files.atomic_write_text(t.to_csv(index=False), out_dir / f"{name}.csv")
    meta = {"command": _command(reps, backend, robots, out_dir if out else None), "backend": backend_used,
            "reps": reps, "speeds": SPEEDS_M_S, "n_rollouts": len(all_rows),
            "n_nonfinite": int(all_rows["nonfinite"].sum()), "wall_s": sim_s,
            "robots_skipped": [ROBOT_TITLES[r] for r in ROBOTS if r not in have]}
    write_report(out_dir, tabs["modes"], tabs["contacts"], meta)
    print(tabs["modes"].round(2).to_string(index=False))
    print(f"wrote {out_dir}/report.md ({len(all_rows)} rollouts, {time.time() - t0:.0f} s)")
    return tabs
