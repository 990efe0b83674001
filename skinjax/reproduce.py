"""``skinjax reproduce``: the paper's experiment end to end, with its tables side by side.

4 policies x 2 reactions x 9 scenarios x N repetitions; every rollout to parquet (resumable),
the paper's tables recomputed next to its values, the measured contact forces next to the
ISO estimates, figures, and a markdown report.
"""
from __future__ import annotations

import argparse
import pathlib
import time

import numpy as np
import pandas as pd

from skinjax import paper, params as P
from skinjax.errors import InputError
from skinjax.model import BODY_PARTS
from skinjax.policies import POLICIES
from skinjax.rollout import REACTIONS, SimConfig

DEFAULT_OUT = pathlib.Path("results/paper")
PART_OF_SCENARIO = {"upper": "upper_arm", "lower": "lower_arm", "hand": "hand"}


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--reps", type=int, default=10, help="repetitions per scenario (paper: 10)")
    sp.add_argument("--backend", default=None, help="mujoco (CPU default) | mjx (GPU default)")
    sp.add_argument("--paper-compat", action="store_true", help="reproduce the authors' code's quirks")
    sp.add_argument("--out", default=None, help=f"output directory (default {DEFAULT_OUT}, or {DEFAULT_OUT}-compat)")
    sp.add_argument("--scenarios", default="all", help="comma-separated PHASE:PART subset (default all 9)")
    sp.add_argument("--policies", default="all", help="comma-separated subset (default all 4)")
    sp.add_argument("--chunk-size", type=int, default=0, help="rollouts per resumable chunk (default: backend's)")
    sp.add_argument("--no-figures", action="store_true")
    sp.set_defaults(fn=main)


def experiment_grid(reps: int, scenarios=P.SCENARIOS, policies=tuple(POLICIES)) -> pd.DataFrame:
    return P.grid(policy=list(policies), reaction=list(REACTIONS), scenario=list(scenarios), rep=list(range(reps)))


# ------------------------------------------------------------------ tables
def _with_part(df: pd.DataFrame) -> pd.DataFrame:
    return df.assign(body_part=df["scenario"].str.split(":").str[1].map(PART_OF_SCENARIO),
                     phase=df["scenario"].str.split(":").str[0])


def total_time_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for pol in POLICIES:
        for ri, rea in enumerate(REACTIONS):
            g = df[(df.policy == pol) & (df.reaction == rea)]["total_time_s"]
            if g.empty:
                continue
            ref = paper.TOTAL_TIME_S[pol][ri]
            rows.append(dict(policy=paper.POLICY_LABELS[pol], reaction=rea.upper(), mean_s=g.mean(), sd_s=g.std(ddof=1),
                             paper_mean_s=ref, diff_s=g.mean() - ref, n=len(g)))
    return pd.DataFrame(rows)


def _beside(row: dict, key: str, ours: float, ref: float) -> None:
    """Put our value, the paper's and the difference side by side in a table row."""
    row[f"{key}_pct"], row[f"{key}_paper_pct"], row[f"{key}_diff_pct"] = ours, ref, ours - ref


def reacted_table(df: pd.DataFrame) -> pd.DataFrame:
    df = _with_part(df)
    rows = []
    for pol in POLICIES:
        g = df[df.policy == pol]
        if g.empty:
            continue
        row = dict(policy=paper.POLICY_LABELS[pol])
        for i, part in enumerate(BODY_PARTS):
            gp = g[g.body_part == part]["reacted"]
            _beside(row, part, 100.0 * gp.mean() if len(gp) else np.nan, paper.REACTED_PCT[pol][i])
        rows.append(row)
    return pd.DataFrame(rows)


def level_share_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for pol in POLICIES:
        lv = df[(df.policy == pol) & df.contact.astype(bool)]["level_at_impact"]
        if lv.empty:
            continue
        row = dict(policy=paper.POLICY_LABELS[pol], n_contacts=len(lv))
        for k in range(3):
            _beside(row, f"level{k}", 100.0 * (lv == k).mean(), paper.LEVEL_SHARE_PCT[pol][k])
        rows.append(row)
    return pd.DataFrame(rows)


def reaction_time_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for pol in POLICIES:
        for rea in REACTIONS:
            g = df[(df.policy == pol) & (df.reaction == rea) & df.reacted.astype(bool)]["reaction_time_s"]
            if (df.policy == pol).any():
                rows.append(dict(policy=paper.POLICY_LABELS[pol], reaction=rea.upper(), n_reacted=len(g),
                                 mean_s=g.mean(), sd_s=g.std(ddof=1), max_s=g.max()))
    return pd.DataFrame(rows)


def reaction_force_correlation(df: pd.DataFrame) -> float:
    """Pearson r of reaction time vs the policy's force estimate (dynamic policies, reacted rows)."""
    g = df[df.reacted.astype(bool) & df.policy.isin(["link_velocity", "effective_mass"])]
    g = g[np.isfinite(g.force_est_at_impact_n) & np.isfinite(g.reaction_time_s)]
    if len(g) < 3 or g.reaction_time_s.std() == 0 or g.force_est_at_impact_n.std() == 0:
        return float("nan")
    return float(np.corrcoef(g.reaction_time_s, g.force_est_at_impact_n)[0, 1])


def avoid_distance_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for pol in POLICIES:
        g = df[(df.policy == pol) & (df.reaction == "avoid")]["avoid_distance_m"]
        if not g.empty:
            rows.append(dict(policy=paper.POLICY_LABELS[pol], mean_m=g.mean(), sd_m=g.std(ddof=1), max_m=g.max()))
    return pd.DataFrame(rows)


def estimated_force_table(df: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table V: estimates during x / y motion for hand and lower arm, plus our measured peak."""
    rows = []
    labels = ("hand_x", "hand_y", "lower_x", "lower_y")
    for pol in ("link_velocity", "effective_mass"):
        for i, (sc, lab) in enumerate(zip(paper.FORCE_TABLE_SCENARIOS, labels)):
            g = df[(df.policy == pol) & (df.scenario == sc) & df.contact.astype(bool)]
            if g.empty:
                continue
            est = g.force_est_at_impact_n.mean()
            rows.append(dict(policy=paper.POLICY_LABELS[pol], case=lab, estimate_n=est,
                             paper_estimate_n=paper.ESTIMATED_FORCE_N[pol][i],
                             diff_n=est - paper.ESTIMATED_FORCE_N[pol][i], measured_peak_n=g.peak_force_n.mean(),
                             paper_real_measured_n=paper.REAL_MEASURED_FORCE_N[i]))
    return pd.DataFrame(rows)


def measured_force_table(df: pd.DataFrame) -> pd.DataFrame:
    """Measured peak contact force next to both ISO estimates, per policy and scenario."""
    g = df[df.contact.astype(bool)].groupby(["policy", "scenario"], sort=False)
    out = g.agg(n=("peak_force_n", "size"), reacted_pct=("reacted", lambda s: 100 * s.mean()),
                peak_force_n=("peak_force_n", "mean"), peak_force_max_n=("peak_force_n", "max"),
                iso_lv_n=("iso_lv_force_at_impact_n", "mean"), iso_em_n=("iso_em_force_at_impact_n", "mean"),
                energy_j=("energy_j", "mean"), exceeded_pct=("exceeded_limit", lambda s: 100 * s.mean())).reset_index()
    out["peak_over_iso_em"] = out.peak_force_n / out.iso_em_n
    out["policy"] = out.policy.map(paper.POLICY_LABELS)
    return out


# ------------------------------------------------------------------ report
def _md(df: pd.DataFrame, digits: int = 2) -> str:
    if df.empty:
        return "_(no rows)_\n"
    cols = list(df.columns)
    fmt = lambda v: (f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) and np.isfinite(v)
                     else ("–" if isinstance(v, (float, np.floating)) else str(v)))
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


DIFFERENCES = """\
## Why our numbers differ from the paper's

* **The contact is a real transient impact.** The paper's simulated obstacle is a virtual ball
  whose "pressure" grows with the distance the pad moves into it, so every pad eventually fires and
  reaction times reach 0.29 s. Here a free 5.6 kg body part with a 75 N/mm spring (and the pad's own
  compliance in series) is hit and recoils, as ISO/TS 15066 assumes for transient contact. A pad set
  to a less sensitive level therefore often never fires, because the peak pressure of a short impact
  stays below its threshold: the adaptive policies react less often than in the paper, and reaction
  times are tens of milliseconds, not hundreds.
* **Pressure comes from force.** The pad's pressure is its compression (contact force over pad
  stiffness) as a fraction of its range, lagged pneumatically and read at 30 Hz with noise. The
  paper does not publish its pressure range, so the range (80 N by default) is our choice; the
  level-1 and level-2 thresholds (75 % and 95 % of the range) then sit at fixed forces.
* **Physically correct estimates by default.** Our EFFECTIVE_MASS uses the whole arm's inertia and
  the pad contact point, and fails safe (level 0) where the estimate is undefined (a pad at rest).
  The authors' code truncates the chain at the pad, zeroes implausibly large masses (giving the
  least sensitive level) and gives resting pads level 2; `--paper-compat` reproduces those quirks.
* **Task timing.** Our undisturbed task takes about 4.9 s; the paper's totals imply a longer base
  time (their ROS loop), so absolute totals are lower here while the +5 s detection penalty is the same.
* **Measured forces.** The paper could only measure forces on the real robot. The simulator measures
  every contact: with the pad's compliance in series the peak contact force is about half the ISO
  estimate, as the paper's real measurements were, except where the Khatib mass is small (the hand
  moving down): there the velocity servo keeps pushing during the impact and the peak exceeds the
  passive-robot estimate.
* **Reaction time vs estimated force.** The paper's -0.86 comes from a pressure that grows with
  penetration into a static ball, so slow (low-force) pads take long to fire. In a transient impact
  every threshold is crossed within a few milliseconds, and the 30 Hz readout (0-33 ms wait for the
  next sample) dominates the reaction time, so the correlation is near zero. The mechanism behind
  the paper's finding remains: contacts on a pad at level 0 are detected sooner than at levels 1-2.
"""


def write_report(out: pathlib.Path, df: pd.DataFrame, tables: dict[str, pd.DataFrame], meta: dict) -> str:
    from skinjax.sweeps.runner import atomic_write_text

    corr = meta["reaction_force_correlation"]
    parts = [
        "# skinjax reproduction of Rustler, Misar & Hoffmann (Humanoids 2024)\n",
        f"Command: `{meta['command']}`  \nBackend: {meta['backend']}, paper-compatible quirks: {meta['paper_compat']}, "
        f"{len(df)} rollouts ({meta['reps']} repetitions), {meta['n_nonfinite']} flagged non-finite and excluded, "
        f"wall time {meta['wall_s']:.0f} s.\n",
        "## Mean total time (s, +5 s per detection) — paper Table II\n", _md(tables["total_time"]),
        "## Contacts the robot reacted to (%) — paper Table III\n", _md(tables["reacted"], 1),
        "## Threshold level of the hit pad at impact (%) — paper Table IV\n", _md(tables["levels"], 1),
        "## Reaction time (s) — paper Fig. 4\n", _md(tables["reaction_time"], 3),
        f"Correlation of reaction time with the estimated force (dynamic policies, reacted contacts): "
        f"r = {corr:.2f} (paper: {paper.REACTION_TIME_FORCE_CORRELATION}). Longest reaction: "
        f"{tables['reaction_time']['max_s'].max():.3f} s (paper: {paper.LONGEST_REACTION_TIME_S} s).\n",
        "## AVOID travel distance of the hit pad (m) — paper Fig. 5\n", _md(tables["avoid"], 4),
        "## Estimated force during x / y motion (N) — paper Table V, with our measured peak\n",
        _md(tables["estimated_force"], 1),
        "## Measured peak contact force vs the ISO/TS 15066 estimates (N)\n", _md(tables["measured_force"], 1),
        DIFFERENCES,
    ]
    text = "\n".join(parts)
    atomic_write_text(text, out / "report.md")
    return text


# ------------------------------------------------------------------ figures
def write_figures(out: pathlib.Path, tables: dict[str, pd.DataFrame], df: pd.DataFrame, traces: dict | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from skinjax.sweeps.runner import atomic_write_bytes

    def save(fig, name):
        import io

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        atomic_write_bytes(buf.getvalue(), out / name)

    tt = tables["total_time"]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    pols = list(dict.fromkeys(tt.policy))
    x = np.arange(len(pols))
    for k, rea in enumerate(("STOP", "AVOID")):
        g = tt[tt.reaction == rea].set_index("policy").reindex(pols)
        ax.bar(x + (k - 0.5) * 0.38, g.mean_s, 0.36, yerr=g.sd_s, capsize=3, label=f"{rea} (skinjax)")
        ax.scatter(x + (k - 0.5) * 0.38, g.paper_mean_s, marker="_", s=400, color="k", zorder=3,
                   label="paper" if k == 0 else None)
    ax.set_xticks(x, pols, fontsize=8)
    ax.set_ylabel("total time (s)")
    ax.legend(fontsize=8)
    ax.set_title("Mean total time ± 1 SD (+5 s per detection)")
    save(fig, "total_time.png")

    rt = tables["reaction_time"]
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for k, rea in enumerate(("STOP", "AVOID")):
        g = rt[rt.reaction == rea].set_index("policy").reindex(pols)
        ax.bar(x + (k - 0.5) * 0.38, g.mean_s * 1e3, 0.36, yerr=g.sd_s.fillna(0) * 1e3, capsize=3, label=rea)
    ax.set_xticks(x, pols, fontsize=8)
    ax.set_ylabel("reaction time (ms)")
    ax.legend(fontsize=8)
    ax.set_title("Reaction time (first contact to detection), reacted contacts")
    save(fig, "reaction_times.png")

    av = tables["avoid"].set_index("policy").reindex(pols)
    fig, ax = plt.subplots(figsize=(7, 3.4))
    ax.bar(x, av.mean_m * 1e3, 0.5, yerr=av.sd_m.fillna(0) * 1e3, capsize=3)
    ax.set_xticks(x, pols, fontsize=8)
    ax.set_ylabel("avoid distance (mm)")
    ax.set_title("AVOID travel distance of the hit pad")
    save(fig, "avoid_distance.png")

    if traces:
        cmap = ListedColormap(["#d62728", "#ff9f1c", "#ffe66d"])  # red / orange / yellow as in the paper
        fig, axes = plt.subplots(len(traces), 1, figsize=(8, 1.6 * len(traces)), sharex=True)
        axes = np.atleast_1d(axes)
        for ax, (pol, tr) in zip(axes, traces.items()):
            t, lv = tr["t_s"], tr["levels"]
            ax.imshow(lv.T, aspect="auto", cmap=cmap, vmin=0, vmax=2, interpolation="nearest",
                      extent=(t[0], t[-1], lv.shape[1] - 0.5, -0.5))
            ax.set_ylabel(f"{paper.POLICY_LABELS[pol]}\npad", fontsize=7)
            ax.set_yticks(range(lv.shape[1]))
            ax.tick_params(labelsize=6)
        axes[-1].set_xlabel("time (s); red = level 0 (most sensitive), orange = 1, yellow = 2")
        fig.suptitle("Per-pad threshold levels over the undisturbed task (paper Fig. 1)", fontsize=9)
        save(fig, "thresholds_over_time.png")


def threshold_traces(cfg: SimConfig, policies=tuple(POLICIES)) -> dict:
    """One undisturbed run of each policy on MuJoCo C with per-tick levels."""
    from skinjax import backends

    df = P.grid(policy=list(policies), scenario="none")
    res = backends.run_mujoco(P.to_params(df), cfg, trace=True)
    return {pol: {"t_s": res.traces["t_s"][i], "levels": res.traces["levels"][i]} for i, pol in enumerate(policies)}


# ------------------------------------------------------------------ main
def _subset(text: str, allowed, field: str) -> list[str]:
    if text == "all":
        return list(allowed)
    items = [s.strip() for s in text.split(",") if s.strip()]
    for s in items:
        if s not in allowed:
            raise InputError(field, f"unknown {s!r}; choose from {', '.join(allowed)}")
    return items


def main(args) -> int:
    from skinjax import backends
    from skinjax.sweeps import runner

    if args.reps < 1:
        raise InputError("--reps", "must be >= 1")
    out = pathlib.Path(args.out) if args.out else (DEFAULT_OUT.with_name(DEFAULT_OUT.name + "-compat")
                                                   if args.paper_compat else DEFAULT_OUT)
    runner.check_writable(out)
    scenarios = _subset(args.scenarios, P.SCENARIOS, "--scenarios")
    pols = _subset(args.policies, tuple(POLICIES), "--policies")
    backend = args.backend or backends.default_backend()
    if backend not in backends.BACKENDS:
        raise InputError("--backend", f"unknown {backend!r}; choose one of {', '.join(backends.BACKENDS)}")
    cfg = SimConfig(paper_compat=args.paper_compat)
    df = experiment_grid(args.reps, scenarios, pols)
    chunk = args.chunk_size or (len(df) if backend == "mjx" else 144)
    t0 = time.time()
    res = runner.run_resumable(df, out / "rollouts", cfg, backend, chunk_size=chunk, desc="reproduce")
    runner.atomic_write_parquet(res, out / "rollouts.parquet")
    good = runner.finite_rows(res)
    tables = {
        "total_time": total_time_table(good), "reacted": reacted_table(good), "levels": level_share_table(good),
        "reaction_time": reaction_time_table(good), "avoid": avoid_distance_table(good),
        "estimated_force": estimated_force_table(good), "measured_force": measured_force_table(good),
    }
    for name, t in tables.items():
        runner.atomic_write_text(t.to_csv(index=False), out / f"{name}.csv")
    command = " ".join(["skinjax reproduce"] + ([f"--reps {args.reps}"] if args.reps != 10 else [])
                       + (["--paper-compat"] if args.paper_compat else []) + ([f"--backend {backend}"] if args.backend else [])
                       + ([f"--scenarios {args.scenarios}"] if args.scenarios != "all" else [])
                       + ([f"--policies {args.policies}"] if args.policies != "all" else [])
                       + ([f"--out {out}"] if args.out else []))
    meta = dict(command=command,
                backend=backend, paper_compat=args.paper_compat, reps=args.reps,
                n_nonfinite=int(res.nonfinite.sum()), wall_s=time.time() - t0,
                reaction_force_correlation=reaction_force_correlation(good))
    if not args.no_figures:
        write_figures(out, tables, good, threshold_traces(cfg, pols))
    write_report(out, good, tables, meta)
    print(tables["total_time"].round(2).to_string(index=False))
    print(f"wrote {out}/report.md ({len(res)} rollouts, {time.time() - t0:.0f} s)")
    return 0
