"""``report.md``: every table as markdown under the paper's caption, then why the numbers differ.

The closing section is prose, kept beside this module as ``differences.md`` (package data).
"""
from __future__ import annotations

import importlib.resources
import pathlib

import numpy as np
import pandas as pd

from skinjax.files import atomic_write_text
from skinjax.paper import reference as ref

CONTACT_TYPE_TEXT = {
    "transient": "a free body part that recoils",
    "quasi_static": "backed by a fixed support: clamping, the paper's static obstacle",
}


def differences(name: str = "differences.md") -> str:
    """The "Why our numbers differ from the paper's" section (``differences_compat.md``: the
    paper-compatible run's remaining differences, a line each)."""
    return importlib.resources.files("skinjax.paper").joinpath(name).read_text(encoding="utf-8")


def _fmt(v, digits: int) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:.{digits}f}" if np.isfinite(v) else "–"
    return str(v)


def markdown_table(df: pd.DataFrame, digits: int = 2) -> str:
    if df.empty:
        return "_(no rows)_\n"
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(_fmt(v, digits) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_report(out: pathlib.Path, df: pd.DataFrame, tables: dict[str, pd.DataFrame], meta: dict) -> str:
    """Write ``out/report.md`` from the finite rows ``df``, the tables and the run's ``meta``; returns the text."""
    corr = meta["reaction_force_correlation"]
    types = tuple(meta.get("contact_types", ("transient",)))
    parts = [
        "# skinjax reproduction of Rustler, Misar & Hoffmann (Humanoids 2024)\n",
        (f"Command: `{meta['command']}`  \nBackend: {meta['backend']}, "
         f"paper-compatible quirks: {meta['paper_compat']}, "
         f"{meta.get('n_rollouts', len(df))} rollouts ({meta['reps']} repetitions), "
         f"{meta['n_nonfinite']} flagged non-finite and excluded, simulation wall time {meta['wall_s']:.0f} s.\n"),
        (f"Contact type of the tables below: **{types[0]}** ({CONTACT_TYPE_TEXT[types[0]]}). "
         + "".join(f"The {t} contacts follow in their own section. " for t in types[1:])
         + "See docs/method.md §3.\n"),
        *([f"`default_*` columns: the default run beside this one (`{meta['default_run']['dir']}`, its "
           f"{meta['default_run']['n_rollouts']} {types[0]} rollouts of the same policies and scenarios: our "
           f"physics, the nominal UR10e, the force-based skin; docs/method.md §14).\n"]
          if meta.get("default_run") else []),
        "## Mean total time (s, +5 s per run with a detection) — paper Table II\n",
        markdown_table(tables["total_time"]),
        "## Contacts the robot reacted to (%) — paper Table III\n", markdown_table(tables["reacted"], 1),
        "## Threshold level of the hit pad at impact (%) — paper Table IV\n", markdown_table(tables["levels"], 1),
        "## Reaction time (s) — paper Fig. 4\n", markdown_table(tables["reaction_time"], 3),
        (f"Correlation of reaction time with the estimated force (dynamic policies, reacted contacts): "
         f"r = {corr:.2f} (paper: {ref.REACTION_TIME_FORCE_CORRELATION}). Longest reaction: "
         f"{tables['reaction_time']['max_s'].max():.3f} s (paper: {ref.LONGEST_REACTION_TIME_S} s).\n"),
        "## AVOID travel distance of the hit pad (m) — paper Fig. 5\n", markdown_table(tables["avoid"], 4),
        "## Estimated force during x / y motion (N) — paper Table V, with our measured peak (tissue-spring force)\n",
        ("The paper's Table V comes from its real-robot session (5 repetitions), not from its 10-repetition "
         "simulation: `paper_estimate_n` and `paper_real_measured_n` are real-robot values.\n"),
        markdown_table(tables["estimated_force"], 1),
        "## Measured peak force (through the tissue spring, what a measuring device reads) vs the ISO/TS 15066 "
        "estimates (N)\n",
        markdown_table(tables["measured_force"], 1),
    ]
    for typ, other in meta.get("others", {}).items():
        t = other["tables"]
        parts += [
            f"## {typ}: the same experiment with the body part {CONTACT_TYPE_TEXT[typ]}\n",
            "### Mean total time (s) — Table II\n", markdown_table(t["total_time"]),
            "### Contacts the robot reacted to (%) — Table III\n", markdown_table(t["reacted"], 1),
            "### Threshold level of the hit pad at impact (%) — Table IV\n", markdown_table(t["levels"], 1),
            "### Reaction time (s) — Fig. 4\n", markdown_table(t["reaction_time"], 3),
            (f"Correlation of reaction time with the estimated force: r = {other['reaction_force_correlation']:.2f} "
             f"(paper: {ref.REACTION_TIME_FORCE_CORRELATION}).\n"),
            "### Measured peak force vs the ISO/TS 15066 estimates (N)\n", markdown_table(t["measured_force"], 1),
        ]
    if meta["paper_compat"]:
        parts.append(differences("differences_compat.md"))
    parts.append(differences())
    text = "\n".join(parts)
    atomic_write_text(text, out / "report.md")
    return text
