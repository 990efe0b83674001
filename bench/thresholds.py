"""Threshold-update latency and throughput (writes results/bench/thresholds.json).

CPU: one 11-pad EFFECTIVE_MASS update for one robot, jitted, against the reference
implementation's approach (a per-pad MuJoCo C + numpy loop) in the same run.
GPU: batched pad-updates/s of the same jitted policy under vmap.

    python bench/thresholds.py            # section named after the platform (cpu / gpu)
"""
from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section

from skinjax import kinematics, policies
from skinjax.model import load_model
from skinjax.model.build import START_POSE_RAD


def _median_time(fn, n) -> float:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def reference_loop(m, d, meta, q, qd, k=75_000.0, m_h=5.6, f_lim=280.0):
    """The authors' approach in plain numpy: per pad, Jacobian + inertia + Khatib mass + ISO force."""
    d.qpos[meta.joint_qpos_adr] = q
    kinematics.mujoco_inertia(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    mm = full[np.ix_(meta.joint_dof_adr, meta.joint_dof_adr)]
    minv = np.linalg.inv(mm)
    jp = np.zeros((3, m.nv))
    levels = np.zeros(meta.n_pads, int)
    for i, sid in enumerate(meta.pad_site_ids):
        mujoco.mj_jacSite(m, d, jp, None, sid)
        j = jp[:, meta.joint_dof_adr]
        v = j @ qd
        speed = np.linalg.norm(v)
        if speed < 1e-3:
            continue
        u = v / speed
        m_u = 1.0 / (u @ j @ minv @ j.T @ u)
        f = speed * np.sqrt(k / (1 / m_u + 1 / m_h))
        levels[i] = 0 if f >= f_lim else (1 if f >= f_lim / 2 else 2)
    return levels


def cpu_section(n: int) -> dict:
    from skinjax.realtime import PolicySetting, ThresholdEstimator

    est = ThresholdEstimator(PolicySetting("effective_mass"))
    q, qd = START_POSE_RAD, np.array([0.3, 0.2, -0.3, 0.2, 0.1, 0.1])
    m, meta = est.m, est.meta
    kin = est.kinematics(q, qd)
    jac, mm = np.asarray(kin.pad_jacp, np.float32), np.asarray(kin.mass_matrix, np.float32)
    stale = np.asarray(False)
    qd32 = qd.astype(np.float32)
    pid = est.policy_id
    step = jax.jit(lambda qd, jac, mm, pp, stale: policies.evaluate(
        pid, policies.pad_inputs(qd, jac, mm, meta, stale), pp))
    jax.block_until_ready(step(qd32, jac, mm, est.params, stale))
    policy_only = _median_time(lambda: jax.block_until_ready(step(qd32, jac, mm, est.params, stale)), n)
    full_update = _median_time(lambda: est.update(q, qd), n)
    d = mujoco.MjData(m)
    ref = _median_time(lambda: reference_loop(m, d, meta, q, qd), n)
    ref_levels = reference_loop(m, d, meta, q, qd)
    ours = np.asarray(est.update(q, qd).levels)
    return {
        "policy_update_jit_s": policy_only, "full_update_s": full_update, "reference_loop_s": ref,
        "speedup_full_update_vs_reference": ref / full_update, "speedup_policy_vs_reference": ref / policy_only,
        "levels_agree_with_reference": bool(np.array_equal(ref_levels, ours)), "iterations": n,
        "note": "median of n calls; full_update = ThresholdEstimator.update (since issue 13 its numpy path, "
                "bench/serve_latency.py); policy_update_jit = the jitted policy alone on precomputed Jacobians and M",
    }


def batched_section(batches) -> dict:
    m, meta = load_model()
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(64):
        d.qpos[meta.joint_qpos_adr] = rng.uniform(-np.pi, np.pi, 6)
        d.qvel[meta.joint_dof_adr] = rng.uniform(-1, 1, 6)
        samples.append(kinematics.from_mujoco(m, d, meta))
    stack = jax.tree_util.tree_map(lambda *x: np.stack(x), *samples)
    pp = policies.policy_params()
    pid = policies.policy_id("effective_mass")
    f = jax.jit(jax.vmap(lambda k: policies.thresholds(pid, k, meta, pp).levels))
    rows = []
    for b in batches:
        idx = rng.integers(0, 64, b)
        kb = jax.tree_util.tree_map(lambda x, idx=idx: jnp.asarray(x[idx], jnp.float32), stack)
        t = time.perf_counter()
        jax.block_until_ready(f(kb))
        compile_s = time.perf_counter() - t
        dt = _median_time(lambda kb=kb: jax.block_until_ready(f(kb)), 10)
        rows.append({"batch_robots": b, "pad_updates_per_s": b * meta.n_pads / dt, "call_s": dt,
                     "first_call_s": compile_s})
        print(rows[-1], flush=True)
    best = max(r["pad_updates_per_s"] for r in rows)
    return {"policy": "effective_mass", "rows": rows, "best_pad_updates_per_s": best}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--out", default=str(RESULTS / "thresholds.json"))
    args = ap.parse_args()
    info = device_info()
    payload = {"device": info}
    if info["platform"] == "cpu":
        payload["single_robot"] = cpu_section(args.n)
        payload["batched"] = batched_section([1, 64, 1024, 8192])
    else:
        payload["batched"] = batched_section([1024, 16384, 131072, 524288, 1048576, 2097152])
    print(write_section(args.out, info["platform"], payload))
    print(payload)


if __name__ == "__main__":
    main()
