"""The report's figures, one function each; PNGs written atomically into the output directory.

Figures are built on ``matplotlib.figure.Figure`` (no pyplot), so no global backend is set.
"""
from __future__ import annotations

import io
import pathlib

import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from skinjax.files import atomic_write_bytes
from skinjax.paper.reference import POLICY_LABELS

LEVEL_COLOURS = ListedColormap(["#d62728", "#ff9f1c", "#ffe66d"])  # red / orange / yellow as in the paper
_BAR_W = 0.36
_OFFSET = 0.38  # STOP left of the policy's tick, AVOID right


def _save(fig: Figure, path: pathlib.Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(buf.getvalue(), path)


def total_time(out: pathlib.Path, tt: pd.DataFrame, policies: list[str]) -> None:
    """``total_time.png``: our mean total time ± 1 SD per reaction, the paper's as black ticks."""
    fig = Figure(figsize=(7, 3.6))
    ax = fig.subplots()
    x = np.arange(len(policies))
    for k, rea in enumerate(("STOP", "AVOID")):
        g = tt[tt.reaction == rea].set_index("policy").reindex(policies)
        ax.bar(x + (k - 0.5) * _OFFSET, g.mean_s, _BAR_W, yerr=g.sd_s, capsize=3, label=f"{rea} (skinjax)")
        ax.scatter(x + (k - 0.5) * _OFFSET, g.paper_mean_s, marker="_", s=400, color="k", zorder=3,
                   label="paper" if k == 0 else None)
    ax.set_xticks(x, policies, fontsize=8)
    ax.set_ylabel("total time (s)")
    ax.legend(fontsize=8)
    ax.set_title("Mean total time ± 1 SD (+5 s per run with a detection)")
    _save(fig, out / "total_time.png")


def reaction_times(out: pathlib.Path, rt: pd.DataFrame, policies: list[str]) -> None:
    """``reaction_times.png``: mean reaction time ± 1 SD of the reacted contacts."""
    fig = Figure(figsize=(7, 3.4))
    ax = fig.subplots()
    x = np.arange(len(policies))
    for k, rea in enumerate(("STOP", "AVOID")):
        g = rt[rt.reaction == rea].set_index("policy").reindex(policies)
        ax.bar(x + (k - 0.5) * _OFFSET, g.mean_s * 1e3, _BAR_W, yerr=g.sd_s.fillna(0) * 1e3, capsize=3, label=rea)
    ax.set_xticks(x, policies, fontsize=8)
    ax.set_ylabel("reaction time (ms)")
    ax.legend(fontsize=8)
    ax.set_title("Reaction time (first contact to detection), reacted contacts")
    _save(fig, out / "reaction_times.png")


def avoid_distance(out: pathlib.Path, av: pd.DataFrame, policies: list[str]) -> None:
    """``avoid_distance.png``: mean AVOID travel of the hit pad ± 1 SD."""
    g = av.set_index("policy").reindex(policies)
    fig = Figure(figsize=(7, 3.4))
    ax = fig.subplots()
    x = np.arange(len(policies))
    ax.bar(x, g.mean_m * 1e3, 0.5, yerr=g.sd_m.fillna(0) * 1e3, capsize=3)
    ax.set_xticks(x, policies, fontsize=8)
    ax.set_ylabel("avoid distance (mm)")
    ax.set_title("AVOID travel distance of the hit pad")
    _save(fig, out / "avoid_distance.png")


def thresholds_over_time(out: pathlib.Path, traces: dict) -> None:
    """``thresholds_over_time.png``: per-pad levels over one undisturbed run of each policy (paper Fig. 1)."""
    fig = Figure(figsize=(8, 1.6 * len(traces)))
    axes = np.atleast_1d(fig.subplots(len(traces), 1, sharex=True))
    for ax, (pol, tr) in zip(axes, traces.items()):
        t, lv = tr["t_s"], tr["levels"]
        ax.imshow(lv.T, aspect="auto", cmap=LEVEL_COLOURS, vmin=0, vmax=2, interpolation="nearest",
                  extent=(t[0], t[-1], lv.shape[1] - 0.5, -0.5))
        ax.set_ylabel(f"{POLICY_LABELS[pol]}\npad", fontsize=7)
        ax.set_yticks(range(lv.shape[1]))
        ax.tick_params(labelsize=6)
    axes[-1].set_xlabel("time (s); red = level 0 (most sensitive), orange = 1, yellow = 2")
    fig.suptitle("Per-pad threshold levels over the undisturbed task (paper Fig. 1)", fontsize=9)
    _save(fig, out / "thresholds_over_time.png")


def write_figures(out: pathlib.Path, tables: dict[str, pd.DataFrame], traces: dict | None) -> None:
    """Every figure; the bar charts share the total-time table's policies as their x axis."""
    policies = list(dict.fromkeys(tables["total_time"].policy))
    total_time(out, tables["total_time"], policies)
    reaction_times(out, tables["reaction_time"], policies)
    avoid_distance(out, tables["avoid"], policies)
    if traces:
        thresholds_over_time(out, traces)
