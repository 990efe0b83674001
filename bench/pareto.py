"""`skinjax pareto` at scale: wall time and peak memory on synthetic run directories (not a test).

Two runs are written as a sweep leaves them (spec, grid, chunks of 262,144 rows with every result
column; the physics replaced by seeded random outcomes, so the numbers are about the reduction and
the front, not the robot):

* ``sampled_442k``: the design the GPU sampled sweep had before it got its coverage (1,024 Sobol
  points x 4 policies x 3 reactions x 4 regions = 49,152 settings x 9 scenarios = 442,368 rows);
* ``sampled_2m``: 200,016 settings (8,334 points x 4 x 3 x 2 regions) x 10 contacts = 2,000,160 rows.

Each is written by a child process and answered by `skinjax pareto DIR` in another (wall time, and
peak RSS from that child's own rusage: the parent stays small, so a forked child's RSS before its exec
is no part of it); the smaller one also by the code of before this change (``--baseline``, default
4201abe: its ``pareto.report``, taken from git and run in the same way), in the same run.

    python bench/pareto.py                    # both runs, the baseline on the smaller: results/bench/pareto.json
    python bench/pareto.py --skip-baseline    # the new code only
"""
from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import textwrap
import time

import numpy as np
import pandas as pd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHUNK = 262_144

SPECS = {
    "sampled_442k": """
name = "sampled_442k"
[axes]
policy = "all"
reaction = "all"
scenario = "all"
region = ["hand_fingers", "lower_arm_wrist", "upper_arm_elbow", "chest"]
v_max_m_s = {start = 0.1, stop = 1.2}
level0 = {start = 0.02, stop = 0.1}
level1 = {start = 0.3, stop = 0.6}
level2 = {start = 0.7, stop = 0.95}
[sample]
method = "sobol"
n = 1024
seed = 0
""",
    "sampled_2m": """
name = "sampled_2m"
[axes]
policy = "all"
reaction = "all"
region = ["hand_fingers", "lower_arm_wrist"]
v_max_m_s = {start = 0.25, stop = 1.5}
level0 = {start = 0.02, stop = 0.1}
level1 = {start = 0.3, stop = 0.6}
level2 = {start = 0.7, stop = 0.95}
[sample]
method = "lhs"
n = 8334
seed = 0
[coverage]
trigger_progress = {start = 0.1, stop = 0.9, num = 10}
[fixed]
scenario = "+y:hand"
""",
}


def fake_outcomes(df: pd.DataFrame, seed: int) -> pd.DataFrame:
    """Every result column in its dtype: a contact in 97 % of rows, a peak force that grows with the
    speed and falls with the first level (some over the limit), a total time from the speed, a few
    time-outs and non-finite rows."""
    from skinjax import rollout

    r = np.random.default_rng(seed)
    n = len(df)
    v = df["v_max_m_s"].to_numpy(float)
    m = {c: np.full(n, 0.5) for c in rollout.METRIC_COLUMNS}
    for c in ("n_detections", "n_interruptions", "n_continued", "contact_pad", "target_pad", "level_at_impact"):
        m[c] = r.integers(0, 3, n).astype(np.int32)
    contact = r.random(n) < 0.97
    peak = np.where(contact, 60 + 120 * v * (0.5 + df["level0"].to_numpy(float) * 10) * r.lognormal(0, 0.3, n), 0.0)
    lim = df["region_force_limit_n"].to_numpy(float)
    m.update(contact=contact, peak_force_n=peak, exceeded_limit=contact & (peak > lim),
             reacted=contact & (r.random(n) < 0.9), timed_out=r.random(n) < 0.002, nonfinite=r.random(n) < 0.0005)
    m["total_time_s"] = 2.05 / v + 1.5 + r.exponential(0.8, n)
    out = pd.concat([df.reset_index(drop=True), pd.DataFrame(m)], axis=1)
    out.loc[out["nonfinite"], ["total_time_s", "peak_force_n"]] = np.nan
    return out


def make_run(name: str, root: pathlib.Path) -> tuple[pathlib.Path, int, int]:
    """The run directory of ``SPECS[name]`` under ``root`` (rows, settings)."""
    from skinjax import files
    from skinjax.sweeps import runner, spec as S

    out = root / name
    sp = S.parse(SPECS[name], source=f"{name}.toml")
    frame = sp.frame
    (out / "chunks").mkdir(parents=True)
    files.atomic_write_text(sp.text, out / "spec.toml")
    files.atomic_write_parquet(frame.assign(grid_hash="bench", chunk_size=CHUNK, backend="mujoco"),
                                out / "grid.parquet")
    for c in range(-(-len(frame) // CHUNK)):
        runner.write_chunk(fake_outcomes(frame.iloc[c * CHUNK:(c + 1) * CHUNK], c), out / "chunks" / f"{c:05d}.parquet")
    return out, len(frame), sp.plan.n_settings


def timed(argv: list[str], env=None) -> dict:
    """Run ``argv`` as a child; its wall time and peak RSS (its own rusage, ``os.wait4``)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    out, err = p.stdout.read(), p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({rc}): {err.decode()[-2000:]}")
    return {"wall_s": round(wall, 2), "peak_rss_mb": round(ru.ru_maxrss / 1024, 1), "stdout_tail": out.decode()[-300:]}


def baseline_script(rev: str, tmp: pathlib.Path) -> pathlib.Path:
    """A script that runs ``rev``'s ``pareto.report`` (its module from git) on a run directory."""
    src = subprocess.run(["git", "show", f"{rev}:skinjax/sweeps/pareto.py"], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    (tmp / "pareto_baseline.py").write_text(src)
    script = tmp / "run_baseline.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(tmp)!r})
        import pareto_baseline
        r = pareto_baseline.report(sys.argv[1])
        print(len(r["summary"]), "settings,", int(r["front"].shape[0]), "on the front")
    """))
    return script


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="4201abe", help="the git revision of the code of before")
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "pareto.json"))
    ap.add_argument("--make", nargs=2, metavar=("NAME", "DIR"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make:  # in a child: the parent stays small, so a timed child's peak RSS is its own
        out, rows, settings = make_run(args.make[0], pathlib.Path(args.make[1]))
        print(rows, settings)
        return
    exe = [sys.executable, "-m", "skinjax.cli"]
    res = {"device": device_info(), "command": "python bench/pareto.py" + (" --skip-baseline" if args.skip_baseline
                                                                           else f" --baseline {args.baseline}"),
           "chunk_rows": CHUNK, "runs": {}}
    with tempfile.TemporaryDirectory(prefix="skinjax-bench-pareto-") as tmp:
        tmp = pathlib.Path(tmp)
        for name in SPECS:
            t0 = time.perf_counter()
            made = subprocess.run([sys.executable, __file__, "--make", name, str(tmp)], capture_output=True, text=True,
                                  check=True).stdout.split()
            out, rows, settings = tmp / name, int(made[-2]), int(made[-1])
            made = time.perf_counter() - t0
            print(f"{name}: {rows} rows, {settings} settings (written in {made:.0f} s)", flush=True)
            new = timed(exe + ["pareto", str(out)])
            entry = {"rows": rows, "settings": settings, "wall_s": new["wall_s"], "peak_rss_mb": new["peak_rss_mb"]}
            print(f"  new:      {new['wall_s']} s, {new['peak_rss_mb']} MB", flush=True)
            if name == "sampled_442k" and not args.skip_baseline:
                base = timed([sys.executable, str(baseline_script(args.baseline, tmp)), str(out)])
                entry.update(baseline_revision=args.baseline, baseline_wall_s=base["wall_s"],
                             baseline_peak_rss_mb=base["peak_rss_mb"],
                             speedup=round(base["wall_s"] / new["wall_s"], 1))
                print(f"  baseline: {base['wall_s']} s, {base['peak_rss_mb']} MB ({entry['speedup']}x)", flush=True)
            res["runs"][name] = entry
            import shutil

            shutil.rmtree(out)
    res["goal"] = "the 2 M-row run in <= 30 s on 2 cores"
    res["goal_met"] = res["runs"]["sampled_2m"]["wall_s"] <= 30
    section = "cpu" if res["device"]["platform"] == "cpu" else "gpu_host"
    print(f"wrote {write_section(pathlib.Path(args.out), section, res)}")


if __name__ == "__main__":
    main()
