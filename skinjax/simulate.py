"""``skinjax simulate``: rollouts of one (policy, reaction, scenario), one summary line each."""
from __future__ import annotations

from skinjax import defaults as D, files, params as P
from skinjax.errors import InputError
from skinjax.rollout import SimConfig


def summary_line(r) -> str:
    react = f"reacted in {r.reaction_time_s * 1e3:5.0f} ms" if r.reacted else "no reaction      "
    flag = " NONFINITE" if r.nonfinite else (" TIMEOUT" if r.timed_out else "")
    return (f"{r.policy:<14} {r.reaction:<5} {r.scenario:<9} rep {int(r.rep):>3}  total {r.total_time_s:6.2f} s  "
            f"{react}  level {int(r.level_at_impact):>2}  F_est {r.force_est_at_impact_n:6.1f} N  "
            f"F_peak {r.peak_force_n:6.1f} N{' >LIMIT' if r.exceeded_limit else ''}{flag}")


def main(args) -> int:
    from skinjax.sweeps import runner

    if not 1 <= args.reps <= 1_000_000:
        raise InputError("--reps", f"must be in [1, 1000000] (got {args.reps})")
    if not 0 < args.max_time <= D.MAX_TIME_LIMIT_S:
        raise InputError("--max-time", f"must be in (0, {D.MAX_TIME_LIMIT_S:g}] s (got {args.max_time:g})")
    if not 0 <= args.seed < 2**31:
        raise InputError("--seed", f"must be in [0, 2^31) (got {args.seed})")
    out = files.check_file(args.out, "--out", (".parquet", ".csv")) if args.out else None
    df = P.grid(policy=args.policy, reaction=args.reaction, scenario=args.scenario, v_max_m_s=args.v_max,
                human_mass_kg=args.human_mass, stiffness_n_m=args.stiffness, pad_stiffness_n_m=args.pad_stiffness,
                force_limit_n=args.force_limit, region=args.region, contact_type=args.contact_type, seed=args.seed,
                rep=list(range(args.reps)))
    cfg = SimConfig(max_time_s=args.max_time, paper_compat=args.paper_compat, robot=args.robot, task=args.task)
    v = P.validate(df, cfg)  # once, before anything runs (the scenarios are the task's)
    res = runner.run_frame(v.frame, cfg, backend=args.backend, params=v.params)
    for r in res.itertuples():
        print(summary_line(r))
    if out is not None:
        if out.suffix.lower() == ".csv":
            files.atomic_write_csv(res, out, float_format="%.17g")
        else:
            files.atomic_write_parquet(res, out)
        print(f"wrote {len(res)} rollouts to {out}")
    return 0
