"""Where an MJX tick's time goes (writes results/bench/tick_split.json): each stage of ``tick_one``
timed alone under ``vmap`` at a pool's size, on states from the sweep workload 1.5 s into their task.

Stages: the full model's physics tick (``cfg.substeps`` substeps of 0.5 ms, contacts on), the
contact-free model's (``--coarse-substeps`` of 2 ms, docs/method.md §12.1), MJX's kinematics for the
controller (``kinematics.refresh_mjx`` + ``from_mjx``), the controller (``rollout.step``), and the
policy alone (``policies.make_inputs`` + ``thresholds.update`` with the estimate due, all four
policies evaluated under ``vmap``). Each is a jitted ``lax.scan`` of ``--ticks`` repetitions whose
carry depends on the stage's output, so nothing is hoisted out of the loop; the time per tick is the
best of ``--reps`` calls after a warm-up. This is the measurement that sizes docs/method.md §12.1's
"the controller at its own rates".

    python bench/tick_split.py                               # GPU: the two pools of 16,384 slots
    JAX_PLATFORMS=cpu python bench/tick_split.py --sizes 8 --ticks 5 --reps 1 --out /tmp/ts.json
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section
from sweep import workload

from skinjax import defaults, kinematics, params as P, policies, rollout, system
from skinjax.backends import mjx as B
from skinjax.rollout import thresholds


def states(n: int, warm_ticks: int):
    """``n`` slots of the workload (full model) after ``warm_ticks`` lock-step ticks, with their params."""
    cfg = rollout.SimConfig()
    prm = jax.tree_util.tree_map(jnp.asarray, P.to_params(workload(n, seed=1)))
    stages = B._stages(cfg, "jax")
    mx, meta, tick_one, initial = stages.model, stages.meta, stages.tick, stages.initial
    mxb, axes = B.batched_model(mx, meta, prm)
    d, cs = jax.jit(jax.vmap(lambda m: initial(m, n_worlds=n), in_axes=(axes,)))(mxb)
    limit = rollout.time_limit(cfg)
    vtick = jax.vmap(tick_one, in_axes=(axes, 0, 0, 0, None))

    @jax.jit
    def run(d, cs):
        def tick(c, _):
            out = vtick(mxb, c[0], c[1], prm, limit)
            return (out.data, out.state), None

        (d, cs), _ = jax.lax.scan(tick, (d, cs), None, length=warm_ticks)
        return d, cs

    d, cs = run(d, cs)
    return cfg, meta, mxb, axes, prm, d, cs, limit


def timed(f, x, reps: int) -> float:
    """Best wall time of ``reps`` calls of jitted ``f`` on ``x`` after one warm-up call."""
    jax.block_until_ready(f(x))
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(x))
        best = min(best, time.perf_counter() - t)
    return best


def split(n: int, ticks: int, reps: int, coarse: int, warm_ticks: int) -> dict:
    cfg, meta, mxb, axes, prm, d, cs, limit = states(n, warm_ticks)
    sys_ = system.build(cfg)
    coarse_stages = B._stages(cfg, "jax", coarse_substeps=coarse)
    mxc, initial_c = coarse_stages.model, coarse_stages.initial
    mxc_b, axes_c = B.batched_model(mxc, meta, prm)
    # the contact-free pool's own data (its buffers) with these slots' state, as a migration does
    d_c, _ = jax.jit(jax.vmap(lambda m: initial_c(m, n_worlds=n), in_axes=(axes_c,)))(mxc_b)
    d_c = B._select_state(jnp.ones(n, bool), d, d_c)
    kin_of = lambda m, dd: kinematics.from_mjx(m, kinematics.refresh_mjx(m, dd), meta)
    vkin = jax.vmap(kin_of, in_axes=(axes, 0))
    kin = jax.jit(vkin)(mxb, d)
    _, sens = jax.jit(jax.vmap(lambda m, dd, c: B.physics_tick(m, dd, c.qd_cmd, cfg, meta), in_axes=(axes, 0, 0)))(
        mxb, d, cs)
    scan = lambda body: jax.jit(lambda x: jax.lax.scan(lambda c, _: (body(c), None), x, None, length=ticks)[0])

    def phys(model, model_axes, nstep):
        one = jax.vmap(lambda m, dd, q: B.physics_tick(m, dd, q, cfg, meta, 0, nstep)[0], in_axes=(model_axes, 0, 0))
        return scan(lambda dd: one(model, dd, cs.qd_cmd))

    def kin_body(dd):  # the output feeds the carry: 0 * x is not folded for floats
        k = vkin(mxb, dd)
        return dd.replace(qvel=dd.qvel + 0.0 * k.mass_matrix.sum(axis=(1, 2))[:, None])

    vstep = jax.vmap(lambda c, k, s, p: rollout.step(c, k, s, p, sys_, limit))

    def policy_body(ts):
        def one(t, k, p):
            pads = policies.make_inputs(k, meta, sys_.estimation)
            return thresholds.update(t, thresholds.Inputs(pads=pads, due=jnp.asarray(True)), p, sys_)[0]
        return jax.vmap(one)(ts, kin, prm)

    out = {}
    for name, f, x in (("physics_full", phys(mxb, axes, cfg.substeps), d),
                       ("physics_contact_free", phys(mxc_b, axes_c, coarse), d_c),
                       ("kinematics", scan(kin_body), d),
                       ("controller", scan(lambda c: vstep(c, kin, sens, prm)), cs),
                       ("policy", scan(policy_body), cs.thresholds)):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        out[name + "_compile_s"] = time.perf_counter() - t0
        out[name + "_ms_per_tick"] = 1e3 * timed(f, x, reps) / ticks
        print(f"  {n} slots  {name:22s} {out[name + '_ms_per_tick']:8.3f} ms/tick", flush=True)
    return out


def prediction(sec: dict) -> dict:
    """Per slot count whose two pools (``CONTACT_POOL_SHARE``) were both timed: the adaptive tick as
    the sum of its stages against uniform's (the contact-free pool's full-model physics and
    controller scaled to all slots). No migration, holds or refills: a ceiling, not a run."""
    out = {}
    sizes = {int(k) for k in sec if k.isdigit()}
    ctrl = lambda x: x["kinematics_ms_per_tick"] + x["controller_ms_per_tick"]
    for n_full in sorted(sizes):
        n_free = round(n_full * (1 / defaults.CONTACT_POOL_SHARE - 1))
        if n_free not in sizes:
            continue
        f, c, s = sec[str(n_full)], sec[str(n_free)], n_full + n_free
        adaptive = f["physics_full_ms_per_tick"] + c["physics_contact_free_ms_per_tick"] + ctrl(f) + ctrl(c)
        uniform = (c["physics_full_ms_per_tick"] + ctrl(c)) * s / n_free
        out[str(s)] = {"slots": s, "contact_slots": n_full, "adaptive_ms_per_tick": adaptive,
                       "uniform_ms_per_tick_scaled": uniform, "predicted_ratio": uniform / adaptive,
                       "controller_kinematics_share_of_adaptive": (ctrl(f) + ctrl(c)) / adaptive}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1024,15360", help="comma list of slot counts")
    ap.add_argument("--ticks", type=int, default=25, help="ticks per timed call (a chunk)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--coarse-substeps", type=int, default=defaults.COARSE_SUBSTEPS)
    ap.add_argument("--warm-ticks", type=int, default=150, help="lock-step ticks before timing (1.5 s)")
    ap.add_argument("--out", default=str(RESULTS / "tick_split.json"))
    ap.add_argument("--section", default=None, help="the JSON section (default: the platform, e.g. gpu)")
    a = ap.parse_args()
    dev = device_info()
    out = pathlib.Path(a.out)
    section = a.section or dev["platform"]
    # a second call (other sizes) adds its sizes to the section; its command beside the first's
    old = json.loads(out.read_text()).get(section, {}) if out.exists() else {}
    cmd = "python bench/tick_split.py " + " ".join(sys.argv[1:])
    res = {"commands": [*old.get("commands", []), cmd], "device": dev,
           "coarse_substeps": a.coarse_substeps, "ticks": a.ticks, "reps": a.reps}
    for n in (int(s) for s in a.sizes.split(",")):
        res[str(n)] = split(n, a.ticks, a.reps, a.coarse_substeps, a.warm_ticks)
        merged = {**old, **res}
        merged["prediction"] = prediction(merged)
        write_section(out, section, merged)  # each size as it ends, beside the section's others
    print("wrote", a.out)


if __name__ == "__main__":
    main()
