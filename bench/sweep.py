"""Sweep-engine benchmark on a user's workload (writes results/bench/sweep.json), baselines in the same run:

(a) the slot-refill MJX engine on the paper grid (4 policies x 2 reactions x 9 scenarios) with
    v_max ~ U(0.1, 1.0) m/s, m_H ~ U(0.6, 40) kg, k ~ U(10, 150) N/mm: mixed lengths, contacts and
    reactions; useful env-steps/s = simulated physics steps of rollouts still running / wall time;
(b) the lock-step MJX pipeline's per-step rate (equal 50-tick rollouts, bench/throughput.py);
(c) raw ``mujoco.rollout`` of the same model on all host cores, no controller;
(d) the MuJoCo C backend (with slots) on a slice of the same workload;
(e) ``--stepping uniform,adaptive``: (d) per stepping (docs/method.md §12.1), interleaved ``--reps``
    times, its rollouts/s and simulated s per wall s against uniform's in the same run, and the rows
    of the two compared (``agreement``); at the size of a sweep's chunk (1,024 rows, 256 slots);
(f) ``--mjx-stepping uniform,adaptive``: (a) per stepping, simulated s per wall s against uniform's,
    the rows compared, the contact pool's share.
Compile time is measured apart (JAX's compile events). An env-step is one 0.5 ms physics step.

    python bench/sweep.py                       # sizes chosen by platform
    python bench/sweep.py --rows 65536 --skip b,c,d
    python bench/sweep.py --cpu --reps 3        # (c) and (d) only, (c) around each (d), 3 times
    JAX_PLATFORMS=cpu python bench/sweep.py --cpu --c-rows 768 --c-slots 256 --c-groups 4,2,1  # (d) per group count
    python bench/sweep.py --cpu --c-rows 1536 --c-slots 512 --c-workers 1,4,8  # (d) per worker-process count
    python bench/sweep.py --rows 32768 --slots 16384 --solvers 1/4,2/4 --skip b,d --out results/bench/sweep_solvers.json
        # (a) again per MJX solver cap (Newton / line-search iterations), its rows against (a)'s
    python bench/sweep.py --impl warp ...       # (a) on MJX-Warp physics (needs warp-lang)
    python bench/sweep.py --skip a,b,c,d --stepping uniform,adaptive --c-rows 1024 --c-slots 256 --reps 2  # (e)
    python bench/sweep.py --skip a,b,c,d --mjx-stepping uniform,adaptive --rows 65536 --slots 16384  # (f), a GPU
    # (f) at a sweep's adaptive size (the 3x check, docs/method.md §12.1): each half its own call on one
    # warm machine (uniform ~9 min at 3 rows per slot; at 4, ~11 min, over a 10 min call), then merged
    python bench/sweep.py --skip a,b,c,d --mjx-stepping adaptive --rows 196608 --slots 65536 --out $OUT/a.json
    python bench/sweep.py --skip a,b,c,d --mjx-stepping uniform --rows 196608 --slots 65536 --out $OUT/u.json
    python bench/sweep.py --rows 65536 --slots 16384 --impl warp,jax --skip b,d  # (a) per impl, rows compared
    # issue 43's check at a sweep chunk's size (262,144 rows on its 65,536 adaptive slots): adaptive over
    # uniform >= 3x including compile. One call where a call may run ~20 min (uniform ~12-14 min at 4
    # rows per slot, adaptive ~4 min); else each half its own call on one warm machine, then merged
    python bench/sweep.py --skip a,b,c,d --mjx-stepping uniform,adaptive --rows 262144 --slots 65536
    python bench/sweep.py --skip a,b,c,d --mjx-stepping adaptive --rows 262144 --slots 65536 --out $OUT/a.json
    python bench/sweep.py --skip a,b,c,d --mjx-stepping uniform --rows 262144 --slots 65536 --out $OUT/u.json
    # a sweep chunk's split (compile, device, host) before and after padding its last chunk, same card,
    # each a fresh process and compile cache (bench/chunk_shapes.py; ~9 min each on an H100)
    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --workload sweep --rows 393216 \
        --chunk 262144 --max-time 20 --stepping adaptive --pad 0 --out $OUT/before
    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --workload sweep --rows 393216 \
        --chunk 262144 --max-time 20 --stepping adaptive --pad 1 --out $OUT/after
    # and the sweep itself: its provenance.json's ``chunks`` holds each chunk's split
    skinjax sweep examples/sampled_gpu.toml --backend mjx --chunk-size 126720
Each (a)-(f) section's ``split`` is where its wall went as a sweep chunk records it
(``runner.chunk_timing``: compile, device, host setup, record transfer, result frame; None each
where the backend cannot split, MuJoCo C).
"""
from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import jax
import mujoco
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, peak_gpu_bytes, write_section

from skinjax import backends, params as P, rollout
from skinjax.model import load_model
from skinjax.policies import POLICIES
from skinjax.sweeps.runner import chunk_timing

COMPILE_S = [0.0]


def _on_duration(event: str, seconds: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        COMPILE_S[0] += seconds


jax.monitoring.register_event_duration_secs_listener(_on_duration)


# the workload's time limit (--max-time): 20 s, SimConfig's, in every committed number; its slowest
# tasks (0.1 m/s) take 22 s undisturbed, so at 20 s they end timed out (bench/stalls.py), at 30 s none
MAX_TIME_S = [20.0]


def workload(rows: int, seed: int = 0):
    """The paper grid repeated to ``rows`` rows, each with a random speed, body mass and stiffness."""
    df = P.grid(policy=list(POLICIES), reaction=["stop", "avoid"], scenario=list(P.SCENARIOS))
    df = df.loc[np.resize(df.index.to_numpy(), rows)].reset_index(drop=True)
    rng = np.random.default_rng(seed)
    df["v_max_m_s"] = rng.uniform(0.1, 1.0, rows)
    df["human_mass_kg"] = rng.uniform(0.6, 40.0, rows)
    df["stiffness_n_m"] = rng.uniform(10e3, 150e3, rows)
    df["rep"] = np.arange(rows)
    return df


def summarize(res, prm, cfg: rollout.SimConfig, wall_s: float, compile_s: float) -> dict:
    m = rollout.results(res.state, prm)
    ticks = np.asarray(res.state.ticks).astype(np.int64)
    useful = int(ticks.sum()) * cfg.substeps
    run_s = wall_s - compile_s
    task = m["task_time_s"][~m["nonfinite"]]
    return {"rows": len(ticks), "wall_s": wall_s, "compile_s": compile_s, "run_s": run_s,
            "rollouts_per_s": len(ticks) / wall_s, "rollouts_per_s_excl_compile": len(ticks) / run_s,
            "useful_env_steps": useful, "useful_env_steps_per_s": useful / run_s,
            "mean_task_time_s": float(np.nanmean(task)), "max_task_time_s": float(np.nanmax(task)),
            "timed_out": int(m["timed_out"].sum()), "nonfinite": int(m["nonfinite"].sum())}


def split(res, wall_s: float, prm) -> dict:
    """Where the run's wall went, as a sweep chunk records it (``runner.chunk_timing``: compile, device,
    host setup and record transfer, the result frame; None where the backend cannot split, MuJoCo C)."""
    t = time.perf_counter()
    rollout.results(res.state, prm)
    out = chunk_timing(res.timing, wall_s, time.perf_counter() - t)
    print("split", {k: v for k, v in out.items() if v is not None}, flush=True)
    return out


def refill_mjx(rows: int, slots: int | None, chunk_ticks: int, impl: str = "jax", solver: str | None = None,
               keep: list | None = None, stepping: str = "uniform", contact_slots: int | None = None,
               coarse_substeps: int | None = None) -> dict:
    """(a); ``solver`` "it/ls": with those Newton / line-search iteration caps instead of the model's
    (``mjx.run``'s solver_iterations / ls_iterations; docs/method.md §12); ``stepping`` "adaptive":
    the two slot pools (docs/method.md §12.1), ``contact_slots`` the contact pool's size."""
    cfg = rollout.SimConfig(max_time_s=MAX_TIME_S[0])
    prm = P.to_params(workload(rows))
    opts = {}
    if solver:
        opts["solver_iterations"], opts["ls_iterations"] = (int(x) for x in solver.split("/"))
    if stepping != "uniform":
        opts.update(stepping=stepping, contact_slots=contact_slots, coarse_substeps=coarse_substeps)
    COMPILE_S[0] = 0.0
    t = time.perf_counter()
    res = backends.run(prm, cfg, backend="mjx", slots=slots, chunk_ticks=chunk_ticks, impl=impl, **opts)
    out = summarize(res, prm, cfg, time.perf_counter() - t, COMPILE_S[0])
    out["split"] = split(res, out["wall_s"], prm)
    out.update(slots=slots or min(rows, 65_536), chunk_ticks=chunk_ticks, devices=len(jax.local_devices()),
               peak_gpu_bytes=peak_gpu_bytes(), impl=impl, solver=solver or "model", stepping=stepping)
    # simulated seconds of the rollouts per wall second, compile included and not
    sim_s = float(np.asarray(res.state.ticks).astype(np.int64).sum() * cfg.dt_s)
    out.update(sim_s_per_wall_s=sim_s / out["wall_s"], sim_s_per_wall_s_excl_compile=sim_s / out["run_s"])
    if res.stage_s:  # adaptive: the pools' slot-ticks; the body part's share of the running ones
        out.update(res.stage_s, coarse_substeps=coarse_substeps or 5)
        run = res.stage_s["full_slot_ticks"] + res.stage_s["free_slot_ticks"]
        out["contact_phase_share"] = res.stage_s["present_slot_ticks"] / max(run, 1)
    if keep is not None:
        keep.append(rollout.results(res.state, prm))
    return out


def agreement(ref: dict, other: dict) -> dict:
    """How far a what-if run's rows are from the reference run's (same rows)."""
    a, b = ({k: np.asarray(v) for k, v in r.items()} for r in (ref, other))
    ok = ~(a["nonfinite"] | b["nonfinite"])

    def rel(k):  # relative to max(|ref|, 1): a 0 N peak (no contact) compares in newtons
        d = np.abs(b[k][ok] - a[k][ok]) / np.maximum(np.abs(a[k][ok]), 1.0)
        return [float(np.percentile(d, 50)), float(np.percentile(d, 99)), float(d.max())]

    exact = [k for k in a if a[k].dtype.kind in "biu"]  # every integer and boolean outcome
    out = {f"same_{k}": float(np.mean(a[k] == b[k])) for k in exact}
    return {**out, "peak_force_rel_diff_p50_p99_max": rel("peak_force_n"),
            "total_time_rel_diff_p50_p99_max": rel("total_time_s")}


def raw_mujoco(batch: int, steps: int, nthread: int) -> dict:
    from mujoco import rollout as mj_rollout

    from skinjax.backends.mujoco_c import start_state

    m, meta = load_model()
    _, s0 = start_state(m, meta)
    state = np.tile(s0, (batch, 1))
    ctrl = np.full((batch, steps, m.nu), 0.1)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with mj_rollout.Rollout(nthread=nthread) as r:
        r.rollout([m] * batch, datas, state, ctrl[:, :10], nstep=10)  # warm up the threads
        t = time.perf_counter()
        r.rollout([m] * batch, datas, state, ctrl, nstep=steps)
        dt = time.perf_counter() - t
    return {"batch": batch, "steps": steps, "nthread": nthread, "env_steps_per_s": batch * steps / dt}


def c_backend(rows: int, slots: int, nthread: int, groups: int | None = None, workers: int | None = None,
              stepping: str = "uniform", keep_rows: bool = False) -> dict:
    """(d); ``workers`` > 1: worker processes, whose compile time (not seen here) counts as run time."""
    from skinjax.backends.mujoco_c import default_groups, default_workers, worker_share

    cfg = rollout.SimConfig(max_time_s=MAX_TIME_S[0])
    prm = P.to_params(workload(rows, seed=1))
    workers = workers or default_workers(rows, nthread)
    groups = groups or default_groups(*worker_share(slots, nthread, workers))
    COMPILE_S[0] = 0.0
    t = time.perf_counter()
    res = backends.run(prm, cfg, backend="mujoco", slots=slots, nthread=nthread, groups=groups, workers=workers,
                       stepping=stepping)
    out = summarize(res, prm, cfg, time.perf_counter() - t, COMPILE_S[0])
    out["split"] = split(res, out["wall_s"], prm)
    st = dict(res.stage_s)
    out["stepping"] = stepping
    out["sim_s_per_wall_s"] = float(np.asarray(res.state.ticks).astype(np.int64).sum() * cfg.dt_s / out["run_s"])
    if "full_slot_ticks" in st:  # adaptive: the share of slot-ticks on the full (contact) model
        full, free = st.pop("full_slot_ticks"), st.pop("free_slot_ticks")
        out.update(full_slot_ticks=full, free_slot_ticks=free, contact_phase_share=full / max(full + free, 1))
    if keep_rows:
        out["_rows"] = rollout.results(res.state, prm)
    # per group tick: physics (MuJoCo threads), post (sensors, kinematics, controller), refill
    out.update(slots=slots, nthread=nthread, groups=groups, workers=workers, group_ticks=int(st["ticks"]),
               stage_ms_per_group_tick={k: 1e3 * v / max(st["ticks"], 1) for k, v in st.items() if k != "ticks"})
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=None, help="rollouts of the workload on MJX")
    ap.add_argument("--slots", type=int, default=None, help="MJX slots per device (default min(rows, 65536))")
    ap.add_argument("--chunk-ticks", type=int, default=25)
    ap.add_argument("--impl", default="jax",
                    help="MJX implementation of (a), jax or warp; a comma list: (a) once each, every later "
                         "one with its rate and its rows' distance from the first's")
    ap.add_argument("--solvers", default="",
                    help="comma list of it/ls (Newton / line-search iterations): one more (a) run each, "
                         "with its rate and its rows' distance from (a)'s")
    ap.add_argument("--lockstep-batches", default="",
                    help="comma list of (b) batch sizes (default: the refill's slot count); the ratio is "
                         "against the one equal to the slots and against the fastest")
    ap.add_argument("--c-rows", type=int, default=None)
    ap.add_argument("--c-slots", type=int, default=None, help="C backend slots (default min(c-rows, 256))")
    ap.add_argument("--c-workers", default="",
                    help="comma list of C backend worker-process counts, one (d) run each (default: default_workers)")
    ap.add_argument("--c-groups", default="",
                    help="comma list of C backend slot groups, one (d) run each (default: mujoco_c.default_groups)")
    ap.add_argument("--skip", default="", help="comma list of a,b,c,d to skip")
    ap.add_argument("--stepping", default="", help="(e): comma list of C backend steppings, e.g. uniform,adaptive")
    ap.add_argument("--mjx-stepping", default="",
                    help="(f): comma list of MJX steppings, (a) once each, e.g. uniform,adaptive; the ratio of "
                         "simulated s per wall s and the rows against the first's")
    ap.add_argument("--contact-slots", type=int, default=None, help="(f): the adaptive contact pool's slots")
    ap.add_argument("--coarse-substeps", type=int, default=None,
                    help="(f): the contact-free pool's physics steps per tick (default 5); several runs of it "
                         "split a tick's cost into physics and the rest")
    ap.add_argument("--cpu", action="store_true", help="only the CPU parts (c, d): the same as --skip a,b")
    ap.add_argument("--reps", type=int, default=1,
                    help="repeat (c) and (d) alternately; each ratio against the raw runs before and after it")
    ap.add_argument("--nthread", "--c-threads", type=int, default=None,
                    help="MuJoCo threads for (c) and (d) (default all cores)")
    ap.add_argument("--out", default=str(RESULTS / "sweep.json"))
    ap.add_argument("--max-time", type=float, default=MAX_TIME_S[0],
                    help="the time limit, s (default 20: the committed runs'; 30 lets the slowest tasks end)")
    args = ap.parse_args()
    MAX_TIME_S[0] = args.max_time
    info = device_info()
    gpu = info["platform"] == "gpu"
    skip = set(args.skip.split(",")) | ({"a", "b"} if args.cpu else set())
    impls = [x for x in args.impl.split(",") if x] or ["jax"]
    nthread = args.nthread or os.cpu_count() or 1
    out = {"device": info, "command": " ".join(["python bench/sweep.py"] + sys.argv[1:])}
    if "a" not in skip:
        kept: list = []
        rows = args.rows or (65_536 if gpu else 16)
        impl, *other_impls = impls
        out["refill_mjx"] = refill_mjx(rows, args.slots, args.chunk_ticks, impl, keep=kept)
        print("refill mjx", out["refill_mjx"], flush=True)
        write_section(args.out, info["platform"], out)  # each part as it ends: a time limit keeps what ran
        # what-if runs of (a): each with its rate over (a)'s and its rows against (a)'s
        what_ifs = [("impls", "first_impl", f"impl {x}", dict(impl=x)) for x in other_impls]
        what_ifs += [("solvers", "model_solver", f"solver {x}", dict(impl=impl, solver=x))
                     for x in args.solvers.split(",") if x]
        for section, vs, label, kw in what_ifs:
            r = refill_mjx(rows, args.slots, args.chunk_ticks, keep=kept, **kw)
            r[f"over_{vs}"] = r["useful_env_steps_per_s"] / out["refill_mjx"]["useful_env_steps_per_s"]
            r[f"rows_vs_{vs}"] = agreement(kept[0], kept[-1])
            out.setdefault(f"refill_mjx_{section}", []).append(r)
            print("refill mjx,", label, r, flush=True)
            write_section(args.out, info["platform"], out)
    if "b" not in skip:
        from throughput import pipeline_mjx

        slots = out.get("refill_mjx", {}).get("slots") or (65_536 if gpu else 8)  # the refill's slot count
        batches = [int(x) for x in args.lockstep_batches.split(",") if x] or [slots]
        runs = []
        for batch in batches:
            runs.append(pipeline_mjx(batch, 50 if gpu else 5, impls[0]))
            print("lock-step pipeline", runs[-1], flush=True)
        same = next((r for r in runs if r["batch"] == slots), runs[0])
        out["lockstep_pipeline_mjx"] = same if len(runs) == 1 else {**same, "runs": runs}
        out["lockstep_best_env_steps_per_s"] = max(r["env_steps_per_s"] for r in runs)
        write_section(args.out, info["platform"], out)
    mjx_steppings = [x for x in args.mjx_stepping.split(",") if x]
    if mjx_steppings:  # (f)
        rows = args.rows or (65_536 if gpu else 16)
        kept, runs = {}, {}
        sec = {"command": "python bench/sweep.py " + " ".join(sys.argv[1:]), "rows": rows, "device": info}
        base = "uniform" if "uniform" in mjx_steppings else mjx_steppings[0]
        for st in mjx_steppings:  # the section written after each run: a time limit keeps what ran
            keep: list = []
            runs[st] = sec[st] = refill_mjx(rows, args.slots, args.chunk_ticks, impls[0], keep=keep, stepping=st,
                                            contact_slots=args.contact_slots, coarse_substeps=args.coarse_substeps)
            kept[st] = keep[0]
            print("refill mjx, stepping", st, runs[st], flush=True)
            for other in runs:
                if other != base and base in runs:
                    for k in ("sim_s_per_wall_s", "sim_s_per_wall_s_excl_compile"):
                        sec[f"{other}_over_{base}_{k}"] = runs[other][k] / runs[base][k]
                    sec[f"{other}_vs_{base}_rows"] = agreement(kept[base], kept[other])
            write_section(args.out, f"{info['platform']}_mjx_stepping", sec)
        print({k: v for k, v in sec.items() if "_over_" in k})
        if skip >= {"a", "b", "c", "d"} and not args.stepping:
            return
    raws, cs = [], []
    # rows several times the slots: refill keeps the slots full, the last rows' drain is a small share
    c_rows = args.c_rows or (2048 if gpu else 256)
    c_groups = [int(x) for x in args.c_groups.split(",") if x] or [None]
    c_workers = [int(x) for x in args.c_workers.split(",") if x] or [None]
    # c d c d ... c: every d between two raw runs
    for _, groups, workers in itertools.product(range(max(1, args.reps)), c_groups, c_workers):
        if "c" not in skip and (not raws or "d" not in skip):
            raws.append(raw_mujoco(4 * nthread * 32, 1000, nthread))
            print("raw mujoco.rollout", raws[-1], flush=True)
        if "d" not in skip:
            cs.append(c_backend(c_rows, args.c_slots or min(c_rows, 256 if gpu else 64), nthread, groups, workers))
            print("mujoco C backend", cs[-1], flush=True)
    if "c" not in skip and "d" not in skip:
        raws.append(raw_mujoco(4 * nthread * 32, 1000, nthread))
        print("raw mujoco.rollout", raws[-1], flush=True)
    if raws:
        out["raw_mujoco_rollout"] = raws[0] if len(raws) == 1 else {**raws[0], "runs": raws}
    if cs:
        out["mujoco_c_backend"] = cs[0] if len(cs) == 1 else {**cs[0], "runs": cs}
    a, b = out.get("refill_mjx"), out.get("lockstep_pipeline_mjx")
    raw = out.get("raw_mujoco_rollout")
    if a and b:
        out["refill_useful_over_lockstep_step_rate"] = a["useful_env_steps_per_s"] / b["env_steps_per_s"]
        out["refill_useful_over_best_lockstep_step_rate"] = (a["useful_env_steps_per_s"]
                                                             / out["lockstep_best_env_steps_per_s"])
    if a and raw:
        out["refill_useful_over_raw_mujoco"] = a["useful_env_steps_per_s"] / raw["env_steps_per_s"]
        for r in out.get("refill_mjx_impls", []) + out.get("refill_mjx_solvers", []):
            r["useful_over_raw_mujoco"] = r["useful_env_steps_per_s"] / raw["env_steps_per_s"]
    if cs and raws:
        # each C run against the mean of the raw runs either side of it (other load on the host drifts)
        around = [raws[0]["env_steps_per_s"] if len(raws) == 1 else
                  (raws[i]["env_steps_per_s"] + raws[i + 1]["env_steps_per_s"]) / 2 for i in range(len(cs))]
        ratios = [c["useful_env_steps_per_s"] / r for c, r in zip(cs, around)]
        out["c_backend_over_raw_mujoco"] = float(np.median(ratios))
        if len(ratios) > 1:
            out["c_backend_over_raw_mujoco_runs"] = ratios
        for c, r in zip(cs, ratios):
            print(f"C backend slots {c['slots']} groups {c['groups']} workers {c['workers']} nthread {c['nthread']}: "
                  f"{c['useful_env_steps_per_s']:.0f} useful env-steps/s = {r:.3f} of raw mujoco.rollout", flush=True)
    steppings = [x for x in args.stepping.split(",") if x]
    if steppings:
        runs = {k: [] for k in steppings}
        for _, st in itertools.product(range(max(1, args.reps)), steppings):  # interleaved: drift hits both
            runs[st].append(c_backend(c_rows, args.c_slots or min(c_rows, 256 if gpu else 64), nthread,
                                      c_groups[0], c_workers[0], stepping=st, keep_rows=True))
            print("C backend", st, {k: v for k, v in runs[st][-1].items() if k != "_rows"}, flush=True)
        base = steppings[0]
        sec = {"command": "python bench/sweep.py " + " ".join(sys.argv[1:]), "rows": c_rows,
               "workload": "bench/sweep.py's mixed workload (seed 1): paper grid, v ~ U(0.1, 1) m/s, "
                           "m_H ~ U(0.6, 40) kg, k ~ U(10, 150) N/mm"}
        for st in steppings:
            best = max(runs[st][1:] or runs[st], key=lambda r: r["rollouts_per_s_excl_compile"])  # warm runs
            sec[st] = {**{k: v for k, v in best.items() if k != "_rows"},
                       "rollouts_per_s_runs": [r["rollouts_per_s_excl_compile"] for r in runs[st]]}
        for st in steppings[1:]:
            pairs = list(zip(runs[base], runs[st]))[1:] or list(zip(runs[base], runs[st]))
            sec[f"{st}_over_{base}_rollouts_per_s"] = [
                b["rollouts_per_s_excl_compile"] / a["rollouts_per_s_excl_compile"] for a, b in pairs]
            sec[f"{st}_vs_{base}_rows"] = agreement(runs[base][0]["_rows"], runs[st][0]["_rows"])
        sec["device"] = info
        print({k: v for k, v in sec.items() if "_over_" in k})
        # its own section: a stepping-only run leaves the platform's other measurements as they are
        print(write_section(args.out, f"{info['platform']}_stepping", sec))
        if skip >= {"a", "b", "c", "d"}:
            return
    print({k: v for k, v in out.items() if k.endswith(("_over_lockstep_step_rate", "_over_raw_mujoco"))})
    print(write_section(args.out, info["platform"], out))


if __name__ == "__main__":
    main()
