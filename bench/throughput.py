"""Simulation throughput (writes results/bench/throughput.json), all in one run on one machine:

(a) raw ``mjx.step`` of the same model (vmap + scan, no controller),
(b) the full pipeline on MJX (physics + kinematics + skin + policy + reactions),
(c) the MuJoCo C backend on all cores.
env-steps/s = rollouts x physics steps / wall time (compile excluded, reported separately).

    python bench/throughput.py                      # batches chosen by platform
    python bench/throughput.py --batches 1024,65536 --ticks 50
"""
from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, peak_gpu_bytes, write_section

from skinjax import backends, params as P
from skinjax._mjx import mjx as _mjx
from skinjax.model import load_model
from skinjax.model.build import START_POSE_RAD
from skinjax.rollout import SimConfig


def raw_step(batch: int, steps: int, impl: str) -> dict:
    mjx = _mjx()
    m, meta = load_model()
    mx = mjx.put_model(m, impl=impl)
    d = mjx.make_data(mx)
    d = d.replace(qpos=d.qpos.at[jnp.asarray(meta.joint_qpos_adr)].set(jnp.asarray(START_POSE_RAD, jnp.float32)),
                  ctrl=jnp.full(m.nu, 0.1, jnp.float32))
    db = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), d)
    f = jax.jit(lambda db: jax.lax.scan(lambda c, _: (jax.vmap(lambda x: mjx.step(mx, x))(c), None), db, None,
                                        length=steps)[0])
    t = time.perf_counter()
    jax.block_until_ready(f(db))
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(f(db))
    dt = time.perf_counter() - t
    return {"batch": batch, "env_steps_per_s": batch * steps / dt, "compile_s": compile_s - dt, "run_s": dt}


def grid_for(batch: int):
    scen = list(P.SCENARIOS)
    df = P.grid(policy=["uniform", "body_parts", "link_velocity", "effective_mass"], reaction=["stop", "avoid"],
                scenario=scen)
    reps = -(-batch // len(df))
    df = df.loc[df.index.repeat(reps)].iloc[:batch].reset_index(drop=True)
    df["rep"] = np.arange(batch)
    return P.to_params(df)


def pipeline_mjx(batch: int, ticks: int, impl: str) -> dict:
    cfg = SimConfig(max_time_s=ticks / 100.0)
    prm = grid_for(batch)
    t = time.perf_counter()
    backends.run_mjx(prm, cfg, impl=impl, chunk_ticks=ticks)
    first = time.perf_counter() - t
    t = time.perf_counter()
    res = backends.run_mjx(prm, cfg, impl=impl, chunk_ticks=ticks)
    dt = time.perf_counter() - t
    steps = batch * ticks * cfg.substeps
    return {"batch": batch, "env_steps_per_s": steps / dt, "compile_s": first - dt, "run_s": dt,
            "peak_gpu_bytes": peak_gpu_bytes(), "nonfinite": int(np.asarray(res.state.nonfinite).sum())}


def pipeline_c(batch: int, ticks: int) -> dict:
    cfg = SimConfig(max_time_s=ticks / 100.0)
    prm = grid_for(batch)
    backends.run_mujoco(prm, SimConfig(max_time_s=ticks / 100.0), nthread=None)  # jit the controller for this batch
    t = time.perf_counter()
    backends.run_mujoco(prm, cfg)
    dt = time.perf_counter() - t
    return {"batch": batch, "env_steps_per_s": batch * ticks * cfg.substeps / dt, "run_s": dt}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", default=None)
    ap.add_argument("--ticks", type=int, default=None, help="control ticks per rollout (20 physics steps each)")
    ap.add_argument("--c-batch", type=int, default=None)
    ap.add_argument("--impl", default="jax")
    ap.add_argument("--skip", default="", help="comma list of a,b,c to skip")
    ap.add_argument("--out", default=str(RESULTS / "throughput.json"))
    args = ap.parse_args()
    info = device_info()
    gpu = info["platform"] == "gpu"
    batches = [int(b) for b in (args.batches or ("1024,8192,32768,65536,131072" if gpu else "8,32")).split(",")]
    ticks = args.ticks or (50 if gpu else 5)
    c_batch = args.c_batch or (2048 if gpu else 256)
    skip = set(args.skip.split(","))
    out = {"device": info, "ticks_per_rollout": ticks, "substeps_per_tick": SimConfig().substeps, "impl": args.impl}
    if "a" not in skip:
        out["raw_mjx_step"] = []
        for b in batches:
            out["raw_mjx_step"].append(raw_step(b, ticks * SimConfig().substeps, args.impl))
            print("raw", out["raw_mjx_step"][-1], flush=True)
    if "b" not in skip:
        out["pipeline_mjx"] = []
        for b in batches:
            out["pipeline_mjx"].append(pipeline_mjx(b, ticks, args.impl))
            print("pipeline", out["pipeline_mjx"][-1], flush=True)
    if "c" not in skip:
        out["mujoco_c_backend"] = pipeline_c(c_batch, max(ticks, 50))
        print("mujoco C", out["mujoco_c_backend"], flush=True)
    if "raw_mjx_step" in out and "pipeline_mjx" in out:
        out["pipeline_over_raw"] = [p["env_steps_per_s"] / r["env_steps_per_s"]
                                    for p, r in zip(out["pipeline_mjx"], out["raw_mjx_step"])]
    if "pipeline_mjx" in out and "mujoco_c_backend" in out:
        out["pipeline_mjx_best_over_c"] = (max(p["env_steps_per_s"] for p in out["pipeline_mjx"])
                                          / out["mujoco_c_backend"]["env_steps_per_s"])
    print(write_section(args.out, info["platform"], out))


if __name__ == "__main__":
    main()
