"""Productivity-safety Pareto fronts over sweep results."""
from __future__ import annotations

import numpy as np
import pandas as pd

from skinjax.params import REGION_SET  # the columns a region sets (params.apply_regions)
from skinjax.sweeps.runner import finite_rows


def summarize(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Per setting (the ``by`` columns): mean total time, worst and mean peak force, share of
    contacts over the limit and share reacted. Non-finite rollouts are counted, never averaged."""
    good = finite_rows(rows)
    g = good.groupby(by, sort=False)
    out = g.agg(total_time_s=("total_time_s", "mean"), peak_force_max_n=("peak_force_n", "max"),
                peak_force_mean_n=("peak_force_n", "mean"), exceeded_pct=("exceeded_limit", lambda s: 100 * s.mean()),
                reacted_pct=("reacted", lambda s: 100 * s.mean()), n=("total_time_s", "size")).reset_index()
    flagged = rows[rows["nonfinite"].astype(bool)].groupby(by, sort=False).size().rename("n_nonfinite")
    # a setting whose every rollout is non-finite stays in the summary, with n = 0
    out = out.merge(flagged.reset_index(), on=by, how="outer").fillna({"n_nonfinite": 0, "n": 0})
    return out.astype({"n": int, "n_nonfinite": int})


def pareto_mask(costs: np.ndarray) -> np.ndarray:
    """(N, K) costs to minimise -> (N,) bool, True where no other row is <= in all and < in one."""
    c = np.asarray(costs, float)
    keep = np.ones(len(c), bool)
    for i in range(len(c)):
        if not keep[i]:
            continue
        dominated = np.all(c <= c[i], axis=1) & np.any(c < c[i], axis=1)
        if dominated.any():
            keep[i] = False
    return keep


def pareto_front(summary: pd.DataFrame, costs=("total_time_s", "peak_force_max_n")) -> pd.DataFrame:
    """Rows of ``summary`` on the front of the given costs (all minimised), sorted by the first."""
    mask = pareto_mask(summary[list(costs)].to_numpy())
    return summary[mask].sort_values(list(costs)[0]).reset_index(drop=True)


# ----------------------------------------------------------------------------- `skinjax pareto`
# Each measure: (column, label with unit, True if larger is better).
MEASURES = {
    "tasks_per_hour": ("tasks per hour (with detection penalties)", True),
    "total_time_s": ("mean total time, s", False),
    "over_limit_pct": ("contacts over the limit, %", False),
    "over_limit_bound_pct": ("95 % upper bound on P(contact over the limit), %", False),
    "peak_over_limit_p95": ("p95 peak force / limit", False),
    "peak_over_limit_max": ("worst peak force / limit", False),
}
# What a user chooses (a setting) and what the person brings (a condition); scenarios and
# repetitions are the disturbances a setting's numbers are averaged over.
DESIGN = ("policy", "reaction", "v_max_m_s", "level0", "level1", "level2", "upper_arm_level", "lower_arm_level",
          "hand_level", "pressure_range_n", "pressure_tau_s", "noise_std", "force_limit_n", "upper_arm_force_limit_n",
          "lower_arm_force_limit_n", "hand_force_limit_n")
CONDITIONS = ("region", "contact_type", "human_mass_kg", "stiffness_n_m", "pad_stiffness_n_m", "region_force_limit_n")


CONFIDENCE = 0.95  # of the bound on the over-limit probability and of the tasks/h interval


def over_limit_bound(over, contacts, confidence: float = CONFIDENCE) -> np.ndarray:
    """One-sided Clopper-Pearson upper bound on the probability that a contact exceeds its limit,
    from ``over`` of ``contacts`` seen (docs/method.md §16.1): the ``confidence`` quantile of
    Beta(k + 1, n - k); 1 where every contact was over, NaN with no contact. With 0 of n it is
    1 - (1 - confidence)^(1/n), about 3/n at 95 %."""
    from scipy import stats

    shape = np.broadcast(np.asarray(over), np.asarray(contacts)).shape
    k, n = (np.atleast_1d(x).astype(float) for x in np.broadcast_arrays(over, contacts))
    some = (n > 0) & (k < n)
    ub = np.full(k.shape, np.nan)
    ub[some] = stats.beta.ppf(confidence, k[some] + 1, n[some] - k[some])
    ub[(n > 0) & (k >= n)] = 1.0
    return ub.reshape(shape)


def tasks_per_hour_interval(mean_s, std_s, n, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """The two-sided ``confidence`` interval of tasks/h = 3600 / mean total time, from Student's t
    interval of the mean over the setting's rollouts (its scenarios and repetitions); NaN for n < 2."""
    from scipy import stats

    mean_s, std_s, n = (np.asarray(x, float) for x in (mean_s, std_s, n))
    with np.errstate(invalid="ignore", divide="ignore"):
        half = stats.t.ppf(0.5 + confidence / 2, np.maximum(n - 1, 1)) * std_s / np.sqrt(n)
        lo = np.where(n >= 2, 3600.0 / (mean_s + half), np.nan)
        hi = np.where(n >= 2, np.where(mean_s - half > 0, 3600.0 / (mean_s - half), np.inf), np.nan)
    return lo, hi


def setting_columns(rows: pd.DataFrame) -> list[str]:
    """The design and condition columns that vary across the sweep; with a varying region, the
    columns the region sets are left to it."""
    vary = lambda c: c in rows and rows[c].nunique(dropna=False) > 1
    skip = REGION_SET if vary("region") else ()
    return [c for c in DESIGN + CONDITIONS if vary(c) and c not in skip]


def productivity_safety(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Per setting: productivity (tasks per hour = 3600 / mean total time, detection penalties
    included) and safety (share of contacts whose peak force exceeds the row's limit, p95 and worst
    peak force over that limit). Non-finite rollouts are counted apart, never averaged in."""
    good = finite_rows(rows).copy()
    lim = good["region_force_limit_n"].where(good["region_force_limit_n"] > 0)
    good["_ratio"] = (good["peak_force_n"] / lim).where(good["contact"].astype(bool))
    good["_over"] = (good["exceeded_limit"].astype(bool) & good["contact"].astype(bool)).astype(float)
    good["_contact"] = good["contact"].astype(bool)
    g = good.groupby(by, sort=True, dropna=False)
    out = g.agg(total_time_s=("total_time_s", "mean"), total_time_std_s=("total_time_s", "std"),
                n=("total_time_s", "size"), contacts=("_contact", "sum"),
                over=("_over", "sum"), peak_over_limit_p95=("_ratio", lambda s: s.quantile(0.95)),
                peak_over_limit_max=("_ratio", "max"), peak_force_max_n=("peak_force_n", "max"),
                reacted_pct=("reacted", lambda s: 100 * s.astype(bool).mean()),
                timed_out=("timed_out", "sum")).reset_index()
    out["tasks_per_hour"] = 3600.0 / out["total_time_s"]
    out["over_limit_pct"] = 100.0 * out["over"] / out["contacts"].where(out["contacts"] > 0)
    out["over_limit_bound_pct"] = 100.0 * over_limit_bound(out["over"].to_numpy(), out["contacts"].to_numpy())
    out["tasks_per_hour_lo"], out["tasks_per_hour_hi"] = tasks_per_hour_interval(
        out["total_time_s"], out["total_time_std_s"], out["n"])
    flagged = rows[rows["nonfinite"].astype(bool)].groupby(by, dropna=False).size().rename("n_nonfinite")
    # a setting whose every rollout is non-finite stays, with n = 0 and no measure (NaN, never on a front)
    out = out.merge(flagged.reset_index(), on=by, how="outer").fillna(
        {"n_nonfinite": 0, "n": 0, "contacts": 0, "over": 0, "timed_out": 0})
    cols = by + ["tasks_per_hour", "tasks_per_hour_lo", "tasks_per_hour_hi", "total_time_s", "over_limit_pct",
                 "over_limit_bound_pct", "over", "peak_over_limit_p95", "peak_over_limit_max",
                 "peak_force_max_n", "reacted_pct", "contacts", "n", "n_nonfinite", "timed_out"]
    return out[cols].astype({"n": int, "n_nonfinite": int, "contacts": int, "over": int, "timed_out": int})


def front(summary: pd.DataFrame, x: str, y: str) -> np.ndarray:
    """Non-dominated mask of ``summary`` over measures ``x`` and ``y`` (each in its better direction)."""
    costs = np.stack([summary[m].to_numpy(float) * (-1.0 if MEASURES[m][1] else 1.0) for m in (x, y)], axis=1)
    ok = np.all(np.isfinite(costs), axis=1)
    mask = np.zeros(len(summary), bool)
    mask[ok] = pareto_mask(costs[ok])
    return mask


def plot(summary: pd.DataFrame, mask: np.ndarray, x: str, y: str, panel: str | None, path) -> None:
    """All settings faint, the front highlighted and joined; one panel per value of ``panel``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(summary[panel].astype(str).unique()) if panel else [None]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False, sharey=True)
    for ax, key in zip(axes[0], keys):
        sel = (summary[panel].astype(str) == key).to_numpy() if panel else np.ones(len(summary), bool)
        sub = summary[sel]
        m = front(sub, x, y) if panel else mask  # each panel's own front
        ax.scatter(sub[x], sub[y], s=10, color="0.7", label="settings")
        f = sub[m].sort_values(x)
        ax.plot(f[x], f[y], "o-", color="C3", ms=4, label="front")
        ax.set_xlabel(MEASURES[x][0])
        ax.set_title(f"{panel} = {key}" if panel else "all settings", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(MEASURES[y][0])
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# the result columns ``productivity_safety`` reads (the grid gives region_force_limit_n)
NEEDS = ("total_time_s", "peak_force_n", "contact", "exceeded_limit", "reacted", "timed_out", "nonfinite")


def report(out_dir, by: list[str] | None = None, x: str = "tasks_per_hour", y: str = "over_limit_pct",
           panel: str | None = None, partial: bool = False, max_bound: float | None = None) -> dict:
    """``skinjax pareto``: summaries, the front and figures for a sweep directory (into ``DIR/pareto``).
    A run with chunks still missing is refused unless ``partial``; then the report says how much of
    it it covers (``progress``: chunks and rows done / in all). Every chunk is checked first
    (``runner.read_run``: damaged, foreign or short of a column ``NEEDS`` is refused), and nothing is
    written before all of it is accepted."""
    import pathlib

    from skinjax.errors import InputError
    from skinjax.sweeps import runner

    for name, m in (("--x", x), ("--y", y)):
        if m not in MEASURES:
            raise InputError(name, f"unknown measure {m!r}; choose from {', '.join(MEASURES)}")
    out_dir = pathlib.Path(out_dir)
    run = runner.read_run(out_dir, needs=NEEDS)
    if not run.complete and not partial:
        first = ", ".join(f"{c:05d}" for c in run.missing[:3]) + (" ..." if len(run.missing) > 3 else "")
        raise InputError("DIR", f"{str(out_dir)!r} is unfinished ({run.progress()} done; missing chunks {first}); "
                                "finish it (`skinjax sweep FILE.toml --out DIR` resumes it) or pass --partial "
                                "to summarize what is done")
    rows = run.rows
    by = by or setting_columns(rows)
    missing = [c for c in by if c not in rows]
    if missing:
        raise InputError("--by", f"no column {missing[0]!r} in the results")
    if not by:
        raise InputError("--by", "nothing varies in this sweep; name the columns to group by")
    if panel is not None and panel not in by:
        raise InputError("--panel", f"{panel!r} is not one of the --by columns ({', '.join(by)})")
    summary = productivity_safety(rows, by)
    mask = front(summary, x, y)
    dest = runner.check_writable(out_dir / "pareto", "DIR")
    runner.atomic_write_text(summary.to_csv(index=False), dest / "summary.csv")
    runner.atomic_write_text(summary[mask].sort_values(x).to_csv(index=False), dest / "front.csv")
    plot(summary, mask, x, y, panel, dest / f"front_{x}_{y}.png")
    if max_bound is not None and not (isinstance(max_bound, (int, float)) and 0 < max_bound < 1):
        raise InputError("--max-bound", f"must be a probability in (0, 1) (got {max_bound!r})")
    ans = answer(summary, [c for c in by if c in CONDITIONS], max_bound)
    runner.atomic_write_text(ans.to_csv(index=False), dest / "answer.csv")
    progress = None if run.complete else run.progress()
    runner.atomic_write_text(answer_markdown(out_dir, ans, len(rows), x, y, progress, max_bound), dest / "answer.md")
    return {"summary": summary, "front": summary[mask], "answer": ans, "chunks_done": run.chunks_done,
            "chunks_total": run.chunks_total, "rows_done": run.rows_done, "rows_total": run.rows_total,
            "progress": progress, "dir": dest, "rows": rows, "by": by, "max_bound": max_bound}


def safe_settings(summary: pd.DataFrame, max_bound: float | None = None) -> pd.DataFrame:
    """The settings counted safe: no contact over the limit seen (``max_bound`` None), or the 95 %
    upper bound on the over-limit probability at most ``max_bound`` (a setting with no contact has
    no bound and is not safe by it)."""
    if max_bound is None:
        return summary[(summary["over_limit_pct"].fillna(0) == 0) & (summary["n"] > 0)]
    return summary[(summary["over_limit_bound_pct"] <= 100.0 * max_bound) & (summary["n"] > 0)]


def answer(summary: pd.DataFrame, conditions: list[str], max_bound: float | None = None) -> pd.DataFrame:
    """Per condition (e.g. body region): the most productive safe setting (``safe_settings``),
    beside the most productive such UNIFORM setting and the ratio of their tasks per hour; with
    the contacts behind each verdict and the bound."""
    safe = safe_settings(summary, max_bound)
    groups = safe.groupby(conditions, sort=True) if conditions else [((), safe)]
    out = []
    for key, g in groups:
        if g.empty:  # no safe setting (and no condition to group by): nothing to answer
            continue
        key = key if isinstance(key, tuple) else (key,)
        best = g.loc[g["tasks_per_hour"].idxmax()]
        uni = g[g["policy"] == "uniform"] if "policy" in g else g.iloc[:0]
        ub = uni.loc[uni["tasks_per_hour"].idxmax()] if len(uni) else None
        row = dict(zip(conditions, key))
        row.update({f"best_{c}": best[c] for c in ("policy", "reaction", "v_max_m_s") if c in best})
        row.update(best_tasks_per_hour=best["tasks_per_hour"], best_tasks_per_hour_lo=best["tasks_per_hour_lo"],
                   best_contacts=int(best["contacts"]), best_over=int(best["over"]),
                   best_over_limit_bound_pct=best["over_limit_bound_pct"],
                   best_peak_over_limit_max=best["peak_over_limit_max"],
                   uniform_v_max_m_s=ub["v_max_m_s"] if ub is not None and "v_max_m_s" in ub else np.nan,
                   uniform_tasks_per_hour=ub["tasks_per_hour"] if ub is not None else np.nan)
        row["gain_over_uniform"] = row["best_tasks_per_hour"] / row["uniform_tasks_per_hour"]
        out.append(row)
    return pd.DataFrame(out)


def answer_markdown(out_dir, ans: pd.DataFrame, n_rows: int, x: str, y: str, progress: str | None = None,
                    max_bound: float | None = None) -> str:
    """The answer table with what produced it (spec, command, wall time, device) from provenance;
    ``progress``: how much of an unfinished run it covers (``Run.progress``)."""
    import glob
    import json
    import pathlib

    paths = sorted(glob.glob(str(pathlib.Path(out_dir) / "provenance*.json")))
    provs = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    lines = [f"# {pathlib.Path(out_dir).name}: the most productive safe setting per condition", ""]
    for p in provs:
        dev = p.get("device", {})
        lines.append(f"- `{p.get('command', 'skinjax sweep')}`: {p.get('rows')} rollouts, shard {p.get('shard')},"
                     f" wall {p.get('wall_s', '?')} s on {dev.get('kind')} ({dev.get('platform')}, "
                     f"{dev.get('cpu_count')} CPU cores), {p.get('backend')} backend,"
                     f" git {str(p.get('git_revision'))[:10]}")
    if progress:
        lines.append(f"- **Partial run**: {progress} done; the answer covers those only.")
    lines += [f"- {n_rows} rollouts read; settings compared on {x} vs {y}; scenarios and repetitions averaged.",
              ("- Safe: no contact with a peak tissue-spring force over the row's ISO/TS 15066 limit."
               if max_bound is None else
               f"- Safe: the 95 % upper bound (Clopper-Pearson) on the probability that a contact's peak "
               f"tissue-spring force exceeds its ISO/TS 15066 limit is at most {100 * max_bound:g} %."),
              "- `best_contacts`: the contacts behind the verdict; `best_over_limit_bound_pct`: the 95 % upper "
              "bound on P(over the limit) from them (0 of n gives about 300/n %).", ""]
    if len(ans):
        lines.append("| " + " | ".join(ans.columns) + " |")
        lines.append("|" + "---|" * len(ans.columns))
        fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
        lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in ans.itertuples(index=False)]
    else:
        lines.append("No setting kept every contact under its limit.")
    return "\n".join(lines) + "\n"
