"""Productivity-safety Pareto fronts over sweep results (``skinjax pareto``, docs/method.md §16.3).

Built for a million rows: the per-setting statistics are reduced chunk by chunk (``Reducer``: a
pandas group-by per chunk, partial sums merged at the end), so memory grows with the settings, not
the rows; the front is found by a sort (``pareto_mask``), not by comparing every pair.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from skinjax.params import REGION_SET  # the columns a region sets (params.apply_regions)


def pareto_mask(costs: np.ndarray) -> np.ndarray:
    """(N, K) costs to minimise -> (N,) bool, True where no other row is <= in all and < in one
    (equal rows are kept together). A row with a non-finite cost is never on the front.

    K = 2: sorted by the first cost (ties by the second), a row is on the front when it is the
    best of its first cost's ties in the second and strictly better there than every row with a
    smaller first cost (a running minimum): O(N log N). K > 2: the sort-filter-skyline algorithm
    (Chomicki et al., ICDE 2003): rows in lexicographic order, where a dominating row always comes
    first, each compared with the front kept so far only (a dominated row's dominators include a
    front row): O(N log N + N F) for a front of F rows. K = 1: the rows at the minimum."""
    c = np.asarray(costs, float)
    if c.ndim != 2:
        raise ValueError(f"costs must be (N, K), got shape {c.shape}")
    n, k = c.shape
    keep = np.zeros(n, bool)
    ok = np.flatnonzero(np.all(np.isfinite(c), axis=1))
    if len(ok) == 0 or k == 0:
        keep[ok] = True
        return keep
    f = c[ok]
    if k == 1:
        keep[ok[f[:, 0] == f[:, 0].min()]] = True
        return keep
    order = np.lexsort(f.T[::-1])  # by the first cost, then the second, ...
    s = f[order]
    if k == 2:
        x, y = s[:, 0], s[:, 1]
        start = np.r_[True, x[1:] != x[:-1]]  # the first (smallest second cost) of each first-cost tie
        gid = np.cumsum(start) - 1
        gmin = y[start]  # each tie group's best second cost
        before = np.r_[np.inf, np.minimum.accumulate(gmin)[:-1]]  # best of every smaller first cost
        on = (y == gmin[gid]) & (gmin[gid] < before[gid])
        keep[ok[order[on]]] = True
        return keep
    front: list[int] = []
    for i in range(len(s)):
        if front:
            fr = s[front]
            if np.any(np.all(fr <= s[i], axis=1) & np.any(fr < s[i], axis=1)):
                continue
        front.append(i)
    keep[ok[order[front]]] = True
    return keep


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
QUANTILE = 0.95  # of peak force / limit per setting (``peak_over_limit_p95``)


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


def best_bound(contacts, confidence: float = CONFIDENCE) -> np.ndarray:
    """The smallest bound ``contacts`` can give: none of them over, 1 - (1 - confidence)^(1/n)."""
    return over_limit_bound(0, contacts, confidence)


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


def setting_columns(rows) -> list[str]:
    """The design and condition columns that vary across the sweep (``rows``: a frame, or an
    iterable of frames, e.g. a run's chunks); with a varying region, the columns the region sets
    are left to it."""
    frames = [rows] if isinstance(rows, pd.DataFrame) else rows
    seen: dict[str, set] = {}
    for df in frames:
        for c in DESIGN + CONDITIONS:
            if c in df and len(seen.setdefault(c, set())) < 2:  # NaN counts as one value
                seen[c].update(None if isinstance(v, float) and v != v else v for v in pd.unique(df[c]))
    vary = {c for c, v in seen.items() if len(v) > 1}
    skip = REGION_SET if "region" in vary else ()
    return [c for c in DESIGN + CONDITIONS if c in vary and c not in skip]


# the result columns ``productivity_safety`` reads (the grid gives region_force_limit_n)
NEEDS = ("total_time_s", "peak_force_n", "contact", "exceeded_limit", "reacted", "timed_out", "nonfinite")
READS = NEEDS + ("region_force_limit_n",)
SUMMARY = ["tasks_per_hour", "tasks_per_hour_lo", "tasks_per_hour_hi", "total_time_s", "over_limit_pct",
           "over_limit_bound_pct", "over", "peak_over_limit_p95", "peak_over_limit_max", "peak_force_max_n",
           "reacted_pct", "contacts", "n", "n_nonfinite", "timed_out"]


class Reducer:
    """Per-setting statistics over rows given a chunk at a time (``add``), in memory that grows
    with the settings: each chunk is reduced by one group-by to partial sums (count, sum, sum of
    squared deviations, maxima), merged in ``result`` (Chan et al.'s pairwise variance update).
    The p95 of peak force / limit is exact: it keeps each contact row's ratio with its setting's
    chunk-local code (12 bytes a contact row), sorted once at the end."""

    def __init__(self, by: list[str]):
        self.by = list(by)
        self.parts: list[pd.DataFrame] = []
        self.keys: list[pd.DataFrame] = []  # per chunk: its settings' by-values, in its codes' order
        self.codes: list[np.ndarray] = []
        self.ratios: list[np.ndarray] = []

    def add(self, rows: pd.DataFrame) -> Reducer:
        by = self.by
        fin = ~rows["nonfinite"].to_numpy(bool)
        contact = rows["contact"].to_numpy(bool) & fin
        lim = rows["region_force_limit_n"].to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(contact & (lim > 0), rows["peak_force_n"].to_numpy(float) / lim, np.nan)
        t = np.where(fin, rows["total_time_s"].to_numpy(float), np.nan)
        # local setting codes; groupby's codes are in sorted key order, so the keys table below matches
        g = rows.groupby(by, sort=True, dropna=False)
        code = g.ngroup().to_numpy(np.int64)
        keys = g.size().index.to_frame(index=False)
        n_g = len(keys)
        cnt = np.bincount(code, weights=fin, minlength=n_g)
        tsum = np.bincount(code, weights=np.where(fin, t, 0.0), minlength=n_g)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = tsum / cnt
        dev = np.where(fin, t - mean[code], 0.0)
        part = pd.DataFrame({
            "n": cnt, "mean": mean, "m2": np.bincount(code, weights=dev * dev, minlength=n_g),
            "contacts": np.bincount(code, weights=contact, minlength=n_g),
            "over": np.bincount(code, weights=contact & rows["exceeded_limit"].to_numpy(bool), minlength=n_g),
            "reacted": np.bincount(code, weights=fin & rows["reacted"].to_numpy(bool), minlength=n_g),
            "timed_out": np.bincount(code, weights=fin & rows["timed_out"].to_numpy(bool), minlength=n_g),
            "n_nonfinite": np.bincount(code, weights=~fin, minlength=n_g),
            "ratio_max": _group_max(code, ratio, n_g),
            "peak_force_max_n": _group_max(code, np.where(fin, rows["peak_force_n"].to_numpy(float), np.nan), n_g),
        })
        self.keys.append(keys)
        self.parts.append(part)
        has = ~np.isnan(ratio)
        self.codes.append(code[has].astype(np.int32))
        self.ratios.append(ratio[has])
        return self

    def result(self) -> pd.DataFrame:
        """The per-setting summary (``SUMMARY`` columns after the ``by`` ones), sorted by them."""
        by = self.by
        if not self.parts:
            return pd.DataFrame(columns=by + SUMMARY)
        keys = pd.concat(self.keys, ignore_index=True)
        parts = pd.concat(self.parts, ignore_index=True)
        # each chunk's settings -> one global id (sorted by the by-values), vectorised
        g = keys.groupby(by, sort=True, dropna=False)
        ids, uniq = g.ngroup().to_numpy(np.int64), g.size().index.to_frame(index=False)
        m = len(uniq)
        add = lambda col: np.bincount(ids, weights=parts[col].to_numpy(float), minlength=m)
        n = add("n")
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.bincount(ids, weights=np.nan_to_num(parts["mean"].to_numpy() * parts["n"].to_numpy()),
                               minlength=m) / n
            d = np.where(parts["n"].to_numpy() > 0, parts["mean"].to_numpy() - mean[ids], 0.0)
            m2 = add("m2") + np.bincount(ids, weights=parts["n"].to_numpy() * d * d, minlength=m)
            std = np.where(n >= 2, np.sqrt(m2 / (n - 1)), np.nan)
        contacts, over = add("contacts"), add("over")
        out = uniq.copy()
        out["total_time_s"] = np.where(n > 0, mean, np.nan)
        out["tasks_per_hour"] = 3600.0 / out["total_time_s"]
        out["tasks_per_hour_lo"], out["tasks_per_hour_hi"] = tasks_per_hour_interval(out["total_time_s"], std, n)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["over_limit_pct"] = np.where(contacts > 0, 100.0 * over / contacts, np.nan)
            out["reacted_pct"] = np.where(n > 0, 100.0 * add("reacted") / n, np.nan)
        out["over_limit_bound_pct"] = 100.0 * over_limit_bound(over, contacts)
        out["over"] = over
        out["peak_over_limit_p95"] = self._quantile(ids, m)
        out["peak_over_limit_max"] = _group_max(ids, parts["ratio_max"].to_numpy(float), m)
        out["peak_force_max_n"] = _group_max(ids, parts["peak_force_max_n"].to_numpy(float), m)
        out["contacts"], out["n"] = contacts, n
        out["n_nonfinite"], out["timed_out"] = add("n_nonfinite"), add("timed_out")
        out = out[by + SUMMARY]
        return out.astype({c: np.int64 for c in ("n", "n_nonfinite", "contacts", "over", "timed_out")})

    def _quantile(self, ids: np.ndarray, m: int) -> np.ndarray:
        """Each setting's ``QUANTILE`` of its contacts' peak / limit, linear between order statistics
        (numpy's and pandas' default); NaN for a setting without one."""
        offsets = np.cumsum([0] + [len(k) for k in self.keys[:-1]])
        gid = np.concatenate([ids[o + c] for o, c in zip(offsets, self.codes)]) if self.codes else np.zeros(0, int)
        r = np.concatenate(self.ratios) if self.ratios else np.zeros(0)
        out = np.full(m, np.nan)
        if not len(r):
            return out
        order = np.lexsort((r, gid))
        gid, r = gid[order], r[order]
        count = np.bincount(gid, minlength=m)
        start = np.cumsum(count) - count
        has = count > 0
        pos = QUANTILE * (count[has] - 1)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, count[has] - 1)
        a, b = r[start[has] + lo], r[start[has] + hi]
        out[has] = a + (b - a) * (pos - lo)
        return out


def _group_max(code: np.ndarray, v: np.ndarray, m: int) -> np.ndarray:
    """Per group of ``code`` the largest non-NaN ``v`` (NaN where none), vectorised."""
    out = np.full(m, -np.inf)
    ok = ~np.isnan(v)
    np.maximum.at(out, code[ok], v[ok])
    out[np.bincount(code[ok], minlength=m) == 0] = np.nan
    return out


def productivity_safety(rows, by: list[str]) -> pd.DataFrame:
    """Per setting (the ``by`` columns): productivity (tasks per hour = 3600 / mean total time,
    detection penalties included, with its 95 % interval) and safety (the share of contacts whose
    peak force exceeds the row's limit and its 95 % bound, p95 and worst peak force over that
    limit). ``rows``: a frame or an iterable of frames (chunks). Non-finite rollouts are counted
    apart (``n_nonfinite``), never averaged in; a setting whose every rollout is non-finite stays,
    with n = 0 and no measure (NaN, never on a front)."""
    red = Reducer(by)
    for df in [rows] if isinstance(rows, pd.DataFrame) else rows:
        red.add(df)
    return red.result()


def front(summary: pd.DataFrame, x: str, y: str) -> np.ndarray:
    """Non-dominated mask of ``summary`` over measures ``x`` and ``y`` (each in its better direction);
    a setting without both measures is never on it."""
    costs = np.stack([summary[m].to_numpy(float) * (-1.0 if MEASURES[m][1] else 1.0) for m in (x, y)], axis=1)
    return pareto_mask(costs)


def panel_fronts(summary: pd.DataFrame, x: str, y: str, panel: str | None) -> dict:
    """Each panel's settings (a mask of ``summary``) and its own front, computed once: {key: (sel, mask)}."""
    if panel is None:
        return {None: (np.ones(len(summary), bool), front(summary, x, y))}
    col = summary[panel].astype(str).to_numpy()
    out = {}
    for key in sorted(set(col)):
        sel = col == key
        m = np.zeros(len(summary), bool)
        m[sel] = front(summary[sel], x, y)
        out[key] = (sel, m)
    return out


DENSE = 5_000  # settings per panel above which they are drawn as a density, not as points


def plot(summary: pd.DataFrame, fronts: dict, x: str, y: str, panel: str | None, path) -> None:
    """One panel per value of ``panel`` (``panel_fronts``): the settings faint (as points, or as a
    hexagonal density above ``DENSE`` of them: readable at 200,000), the front drawn on top and
    joined. Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from skinjax.files import atomic_write

    fig, axes = plt.subplots(1, len(fronts), figsize=(4.2 * len(fronts), 3.6), squeeze=False, sharey=True)
    for ax, (key, (sel, m)) in zip(axes[0], fronts.items()):
        sub = summary[sel]
        xs, ys = sub[x].to_numpy(float), sub[y].to_numpy(float)
        ok = np.isfinite(xs) & np.isfinite(ys)
        if ok.sum() > DENSE:
            hb = ax.hexbin(xs[ok], ys[ok], gridsize=80, bins="log", cmap="Greys", mincnt=1, rasterized=True,
                           linewidths=0)
            fig.colorbar(hb, ax=ax, label="settings")
        else:
            ax.scatter(xs[ok], ys[ok], s=10, color="0.7", label="settings", rasterized=True)
        f = summary[m].sort_values(x)
        ax.plot(f[x], f[y], "o-", color="C3", ms=4, label=f"front ({len(f)})", zorder=3)
        ax.set_xlabel(MEASURES[x][0])
        ax.set_title(f"{panel} = {key} ({int(sel.sum())} settings)" if panel else f"all {len(sub)} settings",
                     fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(MEASURES[y][0])
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)


def analyse(out_dir, by: list[str] | None = None, x: str = "tasks_per_hour", y: str = "over_limit_pct",
            panel: str | None = None, partial: bool = False, max_bound: float | None = None) -> dict:
    """Everything ``skinjax pareto`` reports on a sweep directory, computed and checked, nothing
    written (``write`` does that): every refusal comes before any file is touched. A run with chunks
    still missing is refused unless ``partial``; then the report says how much of it it covers
    (``progress``). Every chunk is checked first (``runner.read_run``: damaged, foreign or short of a
    column ``NEEDS`` is refused), then read one at a time into the per-setting statistics."""
    import pathlib

    from skinjax.errors import InputError
    from skinjax.sweeps import runner

    for name, m in (("--x", x), ("--y", y)):
        if m not in MEASURES:
            raise InputError(name, f"unknown measure {m!r}; choose from {', '.join(MEASURES)}")
    if max_bound is not None and not (isinstance(max_bound, (int, float)) and not isinstance(max_bound, bool)
                                      and 0 < max_bound < 1):
        raise InputError("--max-bound", f"must be a probability in (0, 1), e.g. 0.05 for 5 % (got {max_bound!r})")
    out_dir = pathlib.Path(out_dir)
    run = runner.read_run(out_dir, needs=NEEDS, lazy=True)
    if not run.complete and not partial:
        first = ", ".join(f"{c:05d}" for c in run.missing[:3]) + (" ..." if len(run.missing) > 3 else "")
        raise InputError("DIR", f"{str(out_dir)!r} is unfinished ({run.progress()} done; missing chunks {first}); "
                                "finish it (`skinjax sweep FILE.toml --out DIR` resumes it) or pass --partial "
                                "to summarize what is done")
    by = by or grid_setting_columns(out_dir / "grid.parquet")
    have = set(runner._schema(out_dir / "grid.parquet"))
    missing = [c for c in by if c not in have]
    if missing:
        raise InputError("--by", f"no column {missing[0]!r} in the results")
    if not by:
        raise InputError("--by", "nothing varies in this sweep; name the columns to group by")
    if panel is not None and panel not in by:
        raise InputError("--panel", f"{panel!r} is not one of the --by columns ({', '.join(by)})")
    red = Reducer(by)
    for rows in run.frames():
        red.add(rows[[c for c in dict.fromkeys(by + list(READS)) if c in rows]])
    summary = red.result()
    fronts = panel_fronts(summary, x, y, panel)
    mask = fronts[None][1] if panel is None else front(summary, x, y)
    conditions = [c for c in by if c in CONDITIONS]
    ans = answer(summary, conditions, max_bound)
    progress = None if run.complete else run.progress()
    return {"summary": summary, "front": summary[mask], "mask": mask, "fronts": fronts, "answer": ans,
            "chunks_done": run.chunks_done, "chunks_total": run.chunks_total, "rows_done": run.rows_done,
            "rows_total": run.rows_total, "progress": progress, "dir": out_dir / "pareto", "run_dir": out_dir,
            "run": run, "by": by, "conditions": conditions, "max_bound": max_bound, "x": x, "y": y, "panel": panel}


def write(r: dict) -> dict:
    """Write ``analyse``'s report into ``DIR/pareto``: ``summary.csv``, ``front.csv``, the figure,
    ``answer.csv`` and ``answer.md``, each atomically."""
    from skinjax.files import atomic_write_text
    from skinjax.sweeps import runner

    dest = runner.check_writable(r["dir"], "DIR")
    x, y = r["x"], r["y"]
    atomic_write_text(r["summary"].to_csv(index=False), dest / "summary.csv")
    atomic_write_text(r["front"].sort_values(x).to_csv(index=False), dest / "front.csv")
    plot(r["summary"], r["fronts"], x, y, r["panel"], dest / f"front_{x}_{y}.png")
    atomic_write_text(r["answer"].to_csv(index=False), dest / "answer.csv")
    atomic_write_text(answer_markdown(r["run_dir"], r["answer"], r["rows_done"], x, y, r["progress"],
                                      r["max_bound"]), dest / "answer.md")
    return r


def report(out_dir, **kw) -> dict:
    """``skinjax pareto``: ``analyse`` (every check), then ``write``."""
    return write(analyse(out_dir, **kw))


def setting_rows(r: dict, key: dict) -> pd.DataFrame:
    """The rows of one setting of ``analyse``'s run (``key``: column -> value), read a chunk at a time."""
    parts = []
    for rows in r["run"].frames():
        sel = np.ones(len(rows), bool)
        for c, v in key.items():
            sel &= (rows[c] == v).to_numpy()
        parts.append(rows[sel])
    return pd.concat(parts, ignore_index=True)


def grid_setting_columns(path) -> list[str]:
    """``setting_columns`` of a run from its grid, a column at a time in arrow (its memory one
    column's, no Python object per row); NaN counts as one value, as a null does."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    f = pq.ParquetFile(path, page_checksum_verification=True)
    vary = set()
    for c in DESIGN + CONDITIONS:
        if c not in f.schema_arrow.names:
            continue
        col = f.read(columns=[c]).column(0)
        n = 1 if col.null_count else 0
        if pa.types.is_floating(col.type):
            nan = pc.is_nan(col)
            n += 1 if pc.any(nan).as_py() else 0
            col = pc.filter(col, pc.invert(nan))
        n += len(pc.unique(col.drop_null()))
        if n > 1:
            vary.add(c)
    skip = REGION_SET if "region" in vary else ()
    return [c for c in DESIGN + CONDITIONS if c in vary and c not in skip]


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
    the contacts behind each verdict and the bound. One group-by, no Python per setting."""
    safe = safe_settings(summary, max_bound)
    if safe.empty:
        return pd.DataFrame()
    key = conditions or None
    pick = lambda s: s.loc[s.groupby(conditions, sort=True)["tasks_per_hour"].idxmax()] if key else \
        s.loc[[s["tasks_per_hour"].idxmax()]]
    best = pick(safe)
    uni = safe[safe["policy"] == "uniform"] if "policy" in safe else safe.iloc[:0]
    out = best[conditions].reset_index(drop=True)
    for c in ("policy", "reaction", "v_max_m_s"):
        if c in best:
            out[f"best_{c}"] = best[c].to_numpy()
    out["best_tasks_per_hour"] = best["tasks_per_hour"].to_numpy()
    out["best_tasks_per_hour_lo"] = best["tasks_per_hour_lo"].to_numpy()
    out["best_contacts"] = best["contacts"].to_numpy(np.int64)
    out["best_over"] = best["over"].to_numpy(np.int64)
    out["best_over_limit_bound_pct"] = best["over_limit_bound_pct"].to_numpy()
    out["best_peak_over_limit_max"] = best["peak_over_limit_max"].to_numpy()
    ub = pick(uni) if len(uni) else uni
    if conditions:
        ub = out[conditions].merge(ub, on=conditions, how="left")
    else:
        ub = ub.reset_index(drop=True).reindex(range(len(out)))
    out["uniform_v_max_m_s"] = ub["v_max_m_s"].to_numpy() if "v_max_m_s" in ub else np.nan
    out["uniform_tasks_per_hour"] = ub["tasks_per_hour"].to_numpy() if "tasks_per_hour" in ub else np.nan
    out["gain_over_uniform"] = out["best_tasks_per_hour"] / out["uniform_tasks_per_hour"]
    return out


def answer_markdown(out_dir, ans: pd.DataFrame, n_rows: int, x: str, y: str, progress: str | None = None,
                    max_bound: float | None = None) -> str:
    """The answer table with what produced it (spec, command, wall time, device) from provenance,
    and per choice the contacts it rests on and the best bound they allow; ``progress``: how much of
    an unfinished run it covers (``Run.progress``)."""
    import glob
    import json
    import pathlib

    paths = sorted(glob.glob(str(pathlib.Path(out_dir) / "provenance*.json")))
    provs = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    lines = [f"# {pathlib.Path(out_dir).name}: the most productive safe setting per condition", ""]
    for p in provs:
        dev = p.get("device", {})
        st = (p.get("backend_options") or {}).get("stepping")
        lines.append(f"- `{p.get('command', 'skinjax sweep')}`: {p.get('rows')} rollouts, shard {p.get('shard')},"
                     f" wall {p.get('wall_s', '?')} s on {dev.get('kind')} ({dev.get('platform')}, "
                     f"{dev.get('cpu_count')} CPU cores), {p.get('backend')} backend"
                     + (f", {st} stepping" if st else "") + f", git {str(p.get('git_revision'))[:10]}")
    if progress:
        lines.append(f"- **Partial run**: {progress} done; the answer covers those only.")
    lines += [f"- {n_rows} rollouts read; settings compared on {x} vs {y}; scenarios and repetitions averaged.",
              ("- Safe: no contact with a peak tissue-spring force over the row's ISO/TS 15066 limit."
               if max_bound is None else
               f"- Safe: the 95 % upper bound (Clopper-Pearson) on the probability that a contact's peak "
               f"tissue-spring force exceeds its ISO/TS 15066 limit is at most {100 * max_bound:g} %."),
              "- `best_contacts`: the contacts behind the verdict; `best_over_limit_bound_pct`: the 95 % upper "
              "bound on P(over the limit) from them (0 of n gives 1 - 0.05^(1/n), about 300/n %).", ""]
    if len(ans):
        conds = [c for c in ans.columns if not c.startswith(("best_", "uniform_", "gain_"))]
        for r in ans.itertuples(index=False):
            d = r._asdict()
            what = ", ".join(f"{c} = {d[c]}" for c in conds) or "all settings"
            n = int(d["best_contacts"])
            lines.append(f"- {what}: the choice rests on {n} contacts, {int(d['best_over'])} over the limit; "
                         f"95 % bound {d['best_over_limit_bound_pct']:.3g} % (the best {n} contacts allow: "
                         f"{100 * float(best_bound(n)):.3g} %)" + (" - fewer than 30 contacts: not a safety "
                                                                   "claim" if n < 30 else ""))
        lines.append("")
        lines.append("| " + " | ".join(ans.columns) + " |")
        lines.append("|" + "---|" * len(ans.columns))
        fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
        lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in ans.itertuples(index=False)]
    else:
        lines.append("No setting kept every contact under its limit.")
    return "\n".join(lines) + "\n"
