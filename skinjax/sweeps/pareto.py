"""Productivity-safety Pareto fronts over sweep results."""
from __future__ import annotations

import numpy as np
import pandas as pd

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
