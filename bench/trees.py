"""Two source trees' speed on one benchmark, interleaved in one run (writes results/bench/trees.json).

A refactor must leave the speed alone: this runs one bench script of each tree in turn (ABBA order,
so a drift in the machine's load falls on both alike), each a fresh process on its own package
(``PYTHONPATH`` = the tree), reads the metrics named by ``--metric`` from the JSON each run writes, and
records every run, each tree's median and the median ratio after / before.

    git worktree add /tmp/before <commit>
    python bench/trees.py --before /tmp/before --after . --reps 3 --section refactor_cpu \\
        --metric cpu.mujoco_c_backend.rollouts_per_s -- bench/sweep.py --cpu --c-rows 192 --c-slots 64
    python bench/trees.py --before /tmp/before --after . --reps 2 --section refactor_stepping \\
        --metric cpu_stepping.uniform.rollouts_per_s --metric cpu_stepping.adaptive.rollouts_per_s \\
        -- bench/sweep.py --skip a,b,c,d --stepping uniform,adaptive --c-rows 512 --c-slots 128

The bench script's own ``--out`` is set here (a temporary file per run); it runs from each tree's
root with that tree's copy of the script.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, cpu_model, write_section


def _get(data: dict, dotted: str):
    for key in dotted.split("."):
        data = data[key]
    return float(data)


def _commit(tree: pathlib.Path) -> str:
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return out.stdout.strip() + ("+changes" if dirty else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="the baseline tree (a worktree of the old commit)")
    ap.add_argument("--after", default=".", help="the changed tree (default: this one)")
    ap.add_argument("--reps", type=int, default=2, help="runs of each tree (ABBA order)")
    ap.add_argument("--metric", action="append", required=True, help="dotted key into the script's JSON")
    ap.add_argument("--section", default="trees", help="the section of --out this comparison fills")
    ap.add_argument("--out", default=str(RESULTS / "trees.json"))
    ap.add_argument("script", nargs=argparse.REMAINDER, help="-- SCRIPT ARGS (run from each tree's root)")
    args = ap.parse_args()
    script = [a for a in args.script if a != "--"]
    trees = {"before": pathlib.Path(args.before).resolve(), "after": pathlib.Path(args.after).resolve()}
    order = [name for r in range(args.reps) for name in (("before", "after") if r % 2 == 0 else ("after", "before"))]
    runs = {name: [] for name in trees}
    for name in order:
        tree = trees[name]
        with tempfile.TemporaryDirectory() as tmp:
            out = pathlib.Path(tmp) / "out.json"
            env = dict(os.environ, PYTHONPATH=str(tree))
            t = time.perf_counter()
            subprocess.run([sys.executable, *script, "--out", str(out)], cwd=tree, env=env, check=True,
                           stdout=subprocess.DEVNULL)
            data = json.loads(out.read_text())
        row = {m: _get(data, m) for m in args.metric} | {"wall_s": time.perf_counter() - t}
        runs[name].append(row)
        print(name, row, flush=True)
    med = {name: {m: statistics.median(r[m] for r in rs) for m in args.metric} for name, rs in runs.items()}
    payload = {"command": "python bench/trees.py " + " ".join(sys.argv[1:]), "order": order,
               "trees": {name: {"path": str(p), "commit": _commit(p)} for name, p in trees.items()},
               "device": {"device": "cpu", "cpu": cpu_model(), "cpu_count": os.cpu_count(),
                          "date": datetime.date.today().isoformat()}, "load_avg_1m_end": os.getloadavg()[0],
               "runs": runs, "median": med,
               "after_over_before": {m: med["after"][m] / med["before"][m] for m in args.metric}}
    print(json.dumps(payload["after_over_before"]))
    write_section(pathlib.Path(args.out), args.section, payload)


if __name__ == "__main__":
    main()
