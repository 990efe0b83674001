"""``skinjax simulate``: rollouts of one (policy, reaction, scenario), one summary line each."""
from __future__ import annotations

import argparse
import pathlib

from skinjax import params as P
from skinjax.errors import InputError
from skinjax.rollout import SimConfig


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--policy", required=True, help="uniform | body_parts | link_velocity | effective_mass")
    sp.add_argument("--reaction", required=True, help="stop | avoid")
    sp.add_argument("--scenario", required=True, help="PHASE:PART, PHASE in +y,-z,-x; PART in upper,lower,hand; or none")
    sp.add_argument("--reps", type=int, default=1)
    sp.add_argument("--backend", default=None, help="mujoco (CPU default) | mjx (GPU default)")
    sp.add_argument("--out", default=None, help="write every rollout to this parquet file")
    sp.add_argument("--v-max", type=float, default=0.5, help="TCP speed, m/s")
    sp.add_argument("--human-mass", type=float, default=5.6, help="kg")
    sp.add_argument("--stiffness", type=float, default=75_000.0, help="body-part spring, N/m")
    sp.add_argument("--pad-stiffness", type=float, default=P.DEFAULTS["pad_stiffness_n_m"], help="pad, N/m")
    sp.add_argument("--force-limit", type=float, default=280.0, help="policy force limit, N")
    sp.add_argument("--region", default="", help="ISO/TS 15066 body region (sets k and the limits)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--max-time", type=float, default=20.0, help="s of simulated time per rollout")
    sp.add_argument("--paper-compat", action="store_true")
    sp.set_defaults(fn=main)


def summary_line(r) -> str:
    react = f"reacted in {r.reaction_time_s * 1e3:5.0f} ms" if r.reacted else "no reaction      "
    flag = " NONFINITE" if r.nonfinite else (" TIMEOUT" if r.timed_out else "")
    return (f"{r.policy:<14} {r.reaction:<5} {r.scenario:<9} rep {int(r.rep):>3}  total {r.total_time_s:6.2f} s  "
            f"{react}  level {int(r.level_at_impact):>2}  F_est {r.force_est_at_impact_n:6.1f} N  "
            f"F_peak {r.peak_force_n:6.1f} N{' >LIMIT' if r.exceeded_limit else ''}{flag}")


def main(args) -> int:
    from skinjax.sweeps import runner

    if args.reps < 1:
        raise InputError("--reps", "must be >= 1")
    if not args.max_time > 0:
        raise InputError("--max-time", "must be > 0")
    out = pathlib.Path(args.out) if args.out else None
    if out is not None:
        runner.check_writable(out.parent if str(out.parent) else pathlib.Path("."))
    df = P.grid(policy=args.policy, reaction=args.reaction, scenario=args.scenario, v_max_m_s=args.v_max,
                human_mass_kg=args.human_mass, stiffness_n_m=args.stiffness, pad_stiffness_n_m=args.pad_stiffness,
                force_limit_n=args.force_limit, region=args.region, seed=args.seed, rep=list(range(args.reps)))
    P.to_params(df)
    cfg = SimConfig(max_time_s=args.max_time, paper_compat=args.paper_compat)
    res = runner.run_frame(df, cfg, backend=args.backend)
    for r in res.itertuples():
        print(summary_line(r))
    if out is not None:
        runner.atomic_write_parquet(res, out)
        print(f"wrote {len(res)} rollouts to {out}")
    return 0
