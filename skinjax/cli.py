"""Command line: skinjax model-path | robot | thresholds | params | simulate | run | serve | sweep | pareto |
verify | optimize | reproduce | check (README.md; docs/guide.md).

Bad input ends with one line "skinjax: error: <field>: <reason>" and exit code 2, before anything is
written.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading

from skinjax import defaults as D
from skinjax.errors import InputError

DASH_VALUE_OPTIONS = ("--q", "--qd", "--scenario", "--scenarios")  # values may start with a dash


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        if message.startswith("argument ") and ": " in message:
            field, reason = message[len("argument "):].split(": ", 1)
            raise InputError(field.split("/")[-1], reason)
        raise InputError("arguments", message)


def _floats(name: str, text: str, n: int | None = None) -> list[float]:
    parts = [s for s in str(text).replace(" ", "").split(",") if s != ""]
    if n is not None and len(parts) != n:
        raise InputError(name, f"expected {n} comma-separated joint values, got {len(parts)}")
    out = []
    for s in parts:
        try:
            v = float(s)
        except ValueError:
            raise InputError(name, f"{s!r} is not a number") from None
        if not math.isfinite(v):
            raise InputError(name, f"{s!r} is not finite")
        out.append(v)
    return out


def _positive(name: str, v: float | None) -> None:
    if v is not None and (not math.isfinite(v) or v <= 0):
        raise InputError(name, f"must be a positive number (got {v:g})")


def _num(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def _join_dash_values(argv: list[str]) -> list[str]:
    """Let ``--q -1.2,0.3`` and ``--scenario -x:hand`` work: argparse would read the value as an option."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in DASH_VALUE_OPTIONS and nxt.startswith("-") and not nxt.startswith("--"):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def cmd_model_path(args) -> int:
    from skinjax.model import MJCF_PATH

    print(MJCF_PATH)
    return 0


def cmd_robot(args) -> int:
    """Check a robot description (a registry key or a TOML file) against itself and its MJCF, and
    print what it holds (docs/method.md §15)."""
    import json
    import pathlib

    import mujoco
    import numpy as np

    from skinjax.model import load_model, robots

    r = robots.load_file(args.robot) if pathlib.Path(args.robot).suffix == ".toml" else robots.get(args.robot)
    m, meta = load_model(None, r)
    d = mujoco.MjData(m)
    d.qpos[meta.joint_qpos_adr] = r.start_pose_rad
    mujoco.mj_kinematics(m, d)
    out = dict(robot=r.key, title=r.title, sensing=r.sensing, mass_sets=list(r.mass_sets),
               mjcf=str(r.mjcf_path) if r.mjcf_path else None, joints=list(r.joint_names),
               links=list(r.link_names), chain_mass_kg=dict(meta.link_masses_kg),
               velocity_limit_rad_s=list(r.velocity_limit_rad_s), effort_limit_nm=list(r.effort_limit_nm),
               start_pose_rad=list(r.start_pose_rad),
               tcp_at_start_m=np.round(d.site_xpos[meta.tcp_site_id], 4).tolist(),
               pads=len(r.pads), body_parts=list(r.body_parts), sources=r.sources)
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    return 0


def cmd_thresholds(args) -> int:
    from skinjax import realtime

    _positive("--human-mass", args.human_mass)
    _positive("--stiffness", args.stiffness)
    _positive("--force-limit", args.force_limit)
    est = realtime.ThresholdEstimator(
        realtime.PolicySetting(policy=args.policy, human_mass_kg=args.human_mass, stiffness_n_m=args.stiffness,
                               force_limit_n=args.force_limit),
        system=realtime.served_system(args.robot, args.mass_set, args.paper_compat))
    q = _floats("--q", args.q, est.n_joints)  # one per joint of the robot
    qd = _floats("--qd", args.qd, est.n_joints)
    # a typed state the arm cannot be in is a typo to refuse; the live loop answers one with level 0
    fault = est.state_fault(q + qd)
    if fault is not None:
        raise InputError("--q" if fault[1].startswith("q ") else "--qd", fault[1])
    rows = est.table(q, qd)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"{'pad':>3} {'body_part':<10} {'speed_m_s':>9} {'eff_mass_kg':>11} {'force_n':>8} {'level':>5}")
        for r in rows:
            fmt = lambda v, w: f"{v:>{w}.3f}" if v is not None else f"{'-':>{w}}"
            print(f"{r['pad']:>3} {r['body_part']:<10} {fmt(r['speed_m_s'], 9)} {fmt(r['effective_mass_kg'], 11)}"
                  f" {fmt(r['force_n'], 8)} {r['level']:>5}")
    return 0


def _subset(text: str) -> list[str] | None:
    """``all`` -> None (everything), else the comma-separated items."""
    return None if text == "all" else [s.strip() for s in text.split(",") if s.strip()]


def cmd_simulate(args) -> int:
    from skinjax import simulate

    return simulate.main(args)


def cmd_run(args) -> int:
    from skinjax import run

    return run.main(args)


def cmd_serve(args) -> int:
    from skinjax import serve

    return serve.main(args)


def cmd_reproduce(args) -> int:
    from skinjax.paper import experiment

    if args.study is not None:
        from skinjax.paper import study

        if args.study not in study.STUDIES:
            raise InputError("--study", f"unknown {args.study!r}; choose one of {', '.join(study.STUDIES)}")
        for flag, given in (("--paper-compat", args.paper_compat), ("--beside", args.beside is not None),
                            ("--scenarios", args.scenarios != "all"), ("--policies", args.policies != "all"),
                            ("--no-figures", args.no_figures)):
            if given:
                raise InputError(flag, "is a flag of the paper's experiment, not of --study")
        study.run(reps=args.reps if args.reps is not None else study.DEFAULT_REPS, backend=args.backend,
                  out=args.out, robots=_subset(args.robots), chunk_size=args.chunk_size)
        return 0
    if args.robots != "all":
        raise InputError("--robots", "needs --study (the paper's experiment is the UR10e's)")
    if args.reps is None:
        args.reps = experiment.DEFAULT_REPS

    experiment.reproduce(reps=args.reps, backend=args.backend, paper_compat=args.paper_compat, out=args.out,
                         scenarios=_subset(args.scenarios), policies=_subset(args.policies),
                         chunk_size=args.chunk_size, figures=not args.no_figures, beside=args.beside)
    return 0


def cmd_params(args) -> int:
    from skinjax import params as P
    from skinjax.rollout import SimConfig

    cols = P.columns(SimConfig(robot=args.robot, task=args.task))  # the scenarios are its task's and robot's
    if args.json:
        print(json.dumps([{"name": c.name, "unit": c.unit, "default": c.default, "valid": c.valid_range(),
                           "doc": c.doc} for c in cols.values()], indent=1, default=str))
        return 0
    print(f"{'column':<22} {'unit':<5} {'default':>10}  {'valid':<24} meaning")
    for c in cols.values():
        valid = c.valid_range() if c.choices is None or len(c.choices) <= 4 else f"{len(c.choices)} names"
        print(f"{c.name:<22} {c.unit:<5} {str(c.default):>10}  {valid:<24} {c.doc}")
    print("text columns with many names: " + "; ".join(
        f"{c.name}: {', '.join(x for x in c.choices if x)}" for c in cols.values()
        if c.choices is not None and len(c.choices) > 4))
    return 0


def _backend_arg(sp: argparse.ArgumentParser) -> None:
    """``--backend``: a registered entry's name (None: this machine's default, ``backends.default_backend``)."""
    from skinjax import backends

    sp.add_argument("--backend", default=None, help=backends.backend_help())


def _backend_flags(sp: argparse.ArgumentParser, command: str) -> None:
    """The flags of the registered backends' options that ``command`` takes (``backends.Flag``):
    a backend's entry brings its own; each defaults to None, the backend's own."""
    from skinjax import backends

    for f in backends.flags(command):
        sp.add_argument(f.flag, default=None, help=f.help(command), **({"type": f.type} if f.type else {}))


def _backend_options(args, command: str) -> dict:
    """The backend options given on ``command``'s flags (``_backend_flags``), those not given left out."""
    from skinjax import backends

    return {f.option: getattr(args, f.option) for f in backends.flags(command) if getattr(args, f.option) is not None}


def cmd_sweep(args) -> int:
    from skinjax.sweeps import sweep

    sweep.run(args.spec, out=args.out, backend=args.backend, shard=args.shard, dry_run=args.dry_run,
              ray=args.ray, chunk_size=args.chunk_size, options=_backend_options(args, "sweep"))
    return 0


def cmd_pareto(args) -> int:
    from skinjax.sweeps import pareto

    by = [c.strip() for c in args.by.split(",") if c.strip()] if args.by else None
    if args.export:  # checked before any work
        from skinjax.files import check_file
        from skinjax.sweeps import setting

        check_file(args.export, "--export", (".toml",))
        setting.check_condition(args.dir, args.condition, by)
    elif args.condition:
        raise InputError("--condition", "only with --export")
    mb = args.max_bound
    if mb is not None and not (math.isfinite(mb) and 0 < mb < 1):  # before pareto.report writes anything
        raise InputError("--max-bound", f"must be a probability in (0, 1), e.g. 0.05 (got {mb:g})")
    r = pareto.analyse(args.dir, by=by, x=args.x, y=args.y, panel=args.panel, partial=args.partial,
                       max_bound=args.max_bound)
    # the export's refusals (no safe setting for the condition) also come before any file is written
    e = setting.export(r, args.export, args.condition) if args.export else None
    pareto.write(r)
    if r["progress"]:
        print(f"partial: {r['progress']} done; the summary covers those only")
    cols = [c for c in r["front"].columns if c not in ("peak_force_max_n", "reacted_pct", "timed_out")]
    print(f"front ({len(r['front'])} of {len(r['summary'])} settings; {args.x} vs {args.y}):")
    print(r["front"].sort_values(args.x)[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"wrote summary.csv, front.csv and a figure to {r['dir']}")
    if e is not None:
        c = e["claim"]
        print(f"exported {e['path']}: {e['setting'].get('policy')} / {e['setting'].get('reaction')} at "
              f"{e['setting'].get('v_max_m_s')} m/s, {c['over']} of {c['contacts']} contacts over the limit, "
              f"95 % bound {c['over_limit_bound_pct']:.2f} %; check it with `skinjax verify {e['path']}`")
    return 0


def cmd_check(args) -> int:
    """Verify the parquet files of a run directory or a tree of them (results/): each page's checksum
    and its rows' digest (docs/method.md §16.3); exit 1 if any is damaged."""
    from skinjax.sweeps import runner

    r = runner.check_tree(args.dir)
    for path, why in r.damaged:
        print(f"damaged: {path} ({why}); delete it and rerun to recompute it")
    for path in r.unverified:
        print(f"no digest: {path} (an older skinjax or another program wrote it: read through, not verified)")
    runner.say_removed(r.temps, args.dir)
    print(f"checked {r.files} parquet files in {args.dir}: {len(r.damaged)} damaged, {len(r.unverified)} without a "
          f"digest, {r.files - len(r.unverified) - sum(p.suffix == '.parquet' for p, _ in r.damaged)} verified")
    return 1 if r.damaged else 0


def cmd_verify(args) -> int:
    from skinjax.progress import bar as progress_bar
    from skinjax.sweeps import setting

    with progress_bar(max(args.contacts, 0), "verify") as bar:
        rc, r = setting.verify(args.setting, contacts=args.contacts, backend=args.backend,
                               seed=setting.VERIFY_SEED if args.seed is None else args.seed, out=args.out,
                               progress=lambda k: bar.update(k - bar.n),
                               options=_backend_options(args, "verify") or None)
        bar.chunk_done()
    print(f"{r['setting']}: {r['over']} of {r['contacts']} contacts over the limit (worst peak / limit "
          f"{r['peak_over_limit_max']:.3f}); 95 % upper bound on P(over) {100 * r['over_limit_bound']:.2f} % "
          f"against max_bound {100 * r['max_bound']:g} %: {'holds' if r['holds'] else 'DOES NOT HOLD'}")
    print(f"tasks/h {r['tasks_per_hour']:.1f} (95 %: {r['tasks_per_hour_95'][0]:.1f}-{r['tasks_per_hour_95'][1]:.1f}); "
          f"{r['nonfinite']} non-finite, {r['timed_out']} timed out; scenarios {', '.join(r['scenarios'])}")
    return rc


def cmd_optimize(args) -> int:
    from skinjax.sweeps import optimize

    opts = _backend_options(args, "optimize")
    r = optimize.run(args.spec, out=args.out, backend=args.backend, options=opts or None,
                     verify_contacts=args.verify_contacts, command="skinjax " + " ".join(sys.argv[1:]))
    for key, label in (("found", "found"), ("best_anchor", "best anchor")):
        rec, vr = r[key], r["verify"].get(key)
        if rec is None:
            print(f"{label}: no safe setting")
            continue
        vals = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rec["values"].items())
        print(f"{label}: {rec['policy']} ({vals}): {rec['over']} of {rec['contacts']} over, bound "
              f"{100 * rec['bound']:.2f} %, {rec['tasks_per_hour']:.1f} tasks/h; verify: "
              + (f"{vr['over']} of {vr['contacts']} over, bound {100 * vr['over_limit_bound']:.2f} %, "
                 f"{vr['tasks_per_hour']:.1f} tasks/h, {'holds' if vr['holds'] else 'DOES NOT HOLD'}" if vr else "-"))
    g = r["gain_after_verify"]
    noise = " (within the noise: the 95 % intervals overlap)" if r["gain_within_noise"] else ""
    print(f"{'beats' if r['beats_anchors'] else 'does not measurably beat'} the four policies"
          + (f": {g:.3f}x their best's tasks/h after verify{noise}" if g else "") + f"; wrote {r['dir']}/report.md")
    return 0


def _simulate_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--policy", required=True, help="uniform | body_parts | link_velocity | effective_mass")
    sp.add_argument("--reaction", required=True, help="stop | avoid | decide (docs/method.md §15.4)")
    sp.add_argument("--scenario", required=True,
                    help="PHASE:PART, PHASE a segment of the task (the UR10e's: +y,-z,-x); PART upper,lower,hand; "
                    "or none")
    sp.add_argument("--reps", type=int, default=1, help="repetitions of the scenario (default 1)")
    _backend_arg(sp)
    sp.add_argument("--out", default=None, help="write every rollout to FILE.parquet or FILE.csv")
    sp.add_argument("--v-max", type=float, default=D.V_MAX_M_S, help="TCP speed, m/s")
    sp.add_argument("--human-mass", type=float, default=D.HUMAN_MASS_KG, help="kg")
    sp.add_argument("--stiffness", type=float, default=D.STIFFNESS_N_M, help="body-part spring, N/m")
    sp.add_argument("--pad-stiffness", type=float, default=D.PAD_STIFFNESS_N_M, help="pad, N/m")
    sp.add_argument("--force-limit", type=float, default=D.FORCE_LIMIT_N, help="policy force limit, N")
    sp.add_argument("--region", default="", help="ISO/TS 15066 body region (sets k, m_H and the limits)")
    sp.add_argument("--contact-type", default=D.CONTACT_TYPE,
                    help="transient (a free body part) | quasi_static (clamped against a fixed support)")
    sp.add_argument("--seed", type=int, default=0, help="first seed (trigger point, skin noise; default 0)")
    sp.add_argument("--max-time", type=float, default=D.MAX_TIME_S, help="s of simulated time per rollout")
    sp.add_argument("--paper-compat", action="store_true", help="the authors' UR10e and quirks (docs/method.md §14)")
    sp.add_argument("--robot", default="nominal", help="nominal (the UR10e, default) | iiwa14 (KUKA LBR iiwa 14, "
                    "joint-torque sensing: docs/method.md §15.5) | FILE.toml (a robot description)")
    sp.add_argument("--task", default="", help="FILE.toml: the task's waypoints (default: the robot's own; "
                    "docs/method.md §2); the scenarios' phases are its segments")
    sp.set_defaults(fn=cmd_simulate)


def _run_arguments(sp: argparse.ArgumentParser) -> None:
    # a flag a setting file also sets defaults to None (not given): beside --config it is refused
    sp.add_argument("--policy", default=None, help="uniform | body_parts | link_velocity | effective_mass "
                    "(default effective_mass)")
    sp.add_argument("--reaction", default=None, help="stop (default) | avoid | decide (docs/method.md §15.4)")
    sp.add_argument("--scenario", default="-x:hand", help="PHASE:PART, PHASE in +y,-z,-x; PART in upper,lower,hand; "
                    "or none (default -x:hand)")
    sp.add_argument("--speed", type=_num, default=D.RUN_SPEED,
                    help=f"simulated s per wall-clock s (default {D.RUN_SPEED:g}; 0: as fast as possible)")
    sp.add_argument("--viewer", action="store_true", help="the MuJoCo viewer (a status line without a display)")
    sp.add_argument("--trace", default=None, help="write every tick to FILE.parquet or .csv (serve --replay reads it)")
    sp.add_argument("--record", default=None, help="render offscreen to FILE.gif (or FILE.mp4 with imageio)")
    sp.add_argument("--record-fps", type=_num, default=D.RECORD_FPS, help=f"frames per simulated s "
                    f"(default {D.RECORD_FPS:g})")
    sp.add_argument("--record-size", default="{}x{}".format(*D.RECORD_SIZE_PX), help="WIDTHxHEIGHT in pixels")
    sp.add_argument("--quiet", action="store_true", help="no status line")
    sp.add_argument("--rep", type=int, default=0, help="repetition (seeds the trigger point and the skin noise)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the rollout (default 0)")
    sp.add_argument("--v-max", type=_num, default=None, help=f"TCP speed, m/s (default {D.V_MAX_M_S:g})")
    sp.add_argument("--human-mass", type=_num, default=None, help=f"kg (default {D.HUMAN_MASS_KG:g})")
    sp.add_argument("--stiffness", type=_num, default=None, help=f"body-part spring, N/m (default {D.STIFFNESS_N_M:g})")
    sp.add_argument("--force-limit", type=_num, default=None,
                    help=f"policy force limit, N (default {D.FORCE_LIMIT_N:g})")
    sp.add_argument("--region", default=None,
                    help="ISO/TS 15066 body region (sets k, m_H and the limits; default none)")
    sp.add_argument("--max-time", type=_num, default=D.MAX_TIME_S, help="s of simulated time")
    sp.add_argument("--paper-compat", action="store_true", default=None,
                    help="the authors' UR10e and quirks (docs/method.md §14)")
    sp.add_argument("--config", default=None,
                    help="SETTING.toml (skinjax pareto --export): the rollout runs that setting (policy, reaction, "
                    "speed, levels, thresholds, region, robot); the trace adds each pad's pressure threshold")
    sp.set_defaults(fn=cmd_run)


def _serve_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--stdin", action="store_true", help='JSON lines {"t": s, "name": [n], "q": [n], "qd": [n]} '
                    '(n joints: 6 on the UR10e)')
    sp.add_argument("--udp", default=None, help="[HOST:]PORT: the same JSON, one datagram per message")
    sp.add_argument("--rtde", default=None, help="HOST: a UR controller through ur_rtde (pip install 'skinjax[ur]')")
    sp.add_argument("--replay", default=None, help="a trace of skinjax run --trace (parquet or CSV)")
    sp.add_argument("--bind", default=None, help=f"listen on this host (default {D.SERVE_BIND_HOST}, loopback)")
    sp.add_argument("--reply", default=None, help="HOST:PORT: send the JSON lines there by UDP (default stdout)")
    sp.add_argument("--rate", type=_num, default=D.SERVE_RATE_HZ,
                    help=f"output rate, Hz (default {D.SERVE_RATE_HZ:g}); the watchdog allows "
                         f"{D.WATCHDOG_PERIODS} periods")
    sp.add_argument("--per-message", action="store_true", help="also answer every fresh message at once")
    # a flag a setting file also sets defaults to None (not given): beside --config it is refused
    sp.add_argument("--policy", default=None, help="a registered policy (docs/method.md §5): uniform | "
                    "body_parts | link_velocity | effective_mass (default) | one a module registers")
    sp.add_argument("--robot", default=None, help="nominal (the UR10e, default) | iiwa14 | FILE.toml "
                    "(a robot description, docs/method.md §15.1)")
    sp.add_argument("--human-mass", type=_num, default=None, help=f"kg (default {D.HUMAN_MASS_KG})")
    sp.add_argument("--stiffness", type=_num, default=None, help=f"N/m (default {D.STIFFNESS_N_M:g})")
    sp.add_argument("--force-limit", type=_num, default=None, help=f"N (default {D.FORCE_LIMIT_N:g})")
    sp.add_argument("--mass-set", default=None, help="one of the robot's mass sets (default its first: the "
                    "UR10e's paper; or ur)")
    sp.add_argument("--paper-compat", action="store_true", default=None,
                    help="the authors' UR10e and quirks (robot nominal)")
    sp.add_argument("--stamp-max-age", type=_num, default=None,
                    help="s: also refuse messages whose epoch stamp (ROS) is older than this on the host clock")
    sp.add_argument("--max-bytes", type=int, default=D.MAX_MESSAGE_BYTES, help="largest datagram or line")
    sp.add_argument("--speed", type=_num, default=1.0, help="--replay pace (default 1; 0: as fast as possible)")
    sp.add_argument("--rtde-frequency", type=_num, default=D.RTDE_FREQUENCY_HZ, help="Hz (default -1: the robot's)")
    sp.add_argument("--config", default=None,
                    help="SETTING.toml (skinjax pareto --export): its policy, mass, stiffness, limit, robot and "
                    "per-part levels; each reply adds the pads' pressure thresholds (threshold_n)")
    sp.set_defaults(fn=cmd_serve)


def _reproduce_arguments(sp: argparse.ArgumentParser) -> None:
    from skinjax.paper.experiment import DEFAULT_OUT, DEFAULT_REPS

    sp.add_argument("--reps", type=int, default=None,
                    help=f"repetitions per scenario (paper: {DEFAULT_REPS}; --study sensitivity: 100 per mode)")
    _backend_arg(sp)
    sp.add_argument("--paper-compat", action="store_true", help="reproduce the authors' code's quirks")
    from skinjax.paper.study import DEFAULT_OUT as STUDY_OUT

    sp.add_argument("--out", default=None, help=f"output directory (default {DEFAULT_OUT}, {DEFAULT_OUT}-compat or, "
                    f"with --study, {STUDY_OUT}; the committed results/ is written only when --out names it)")
    sp.add_argument("--scenarios", default="all", help="comma-separated PHASE:PART subset (default all 9)")
    sp.add_argument("--policies", default="all", help="comma-separated subset (default all 4)")
    sp.add_argument("--chunk-size", type=int, default=0, help="rollouts per resumable chunk (default: backend's)")
    sp.add_argument("--no-figures", action="store_true", help="write the tables and report, no figures")
    sp.add_argument("--beside", default=None, help=f"with --paper-compat: a default run whose tables join the report "
                    f"(default: a finished paper run beside --out, else {DEFAULT_OUT})")
    sp.add_argument("--study", default=None, help="sensitivity: the successor paper's stop-or-continue study "
                    "(docs/method.md §15.6), both robots")
    sp.add_argument("--robots", default="all", help="with --study: comma-separated nominal,iiwa14 (default all)")
    sp.set_defaults(fn=cmd_reproduce)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="skinjax", description=__doc__)
    sub = p.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True

    mp = sub.add_parser("model-path", help="print the MJCF path")
    mp.set_defaults(fn=cmd_model_path)

    rb = sub.add_parser("robot", help="check a robot description (built-in key or TOML file) and print it")
    rb.add_argument("robot", nargs="?", default="nominal", help="nominal (UR10e) | authors | iiwa14 | FILE.toml")
    rb.add_argument("--json", action="store_true", help="one JSON object instead of lines")
    rb.set_defaults(fn=cmd_robot)

    th = sub.add_parser("thresholds", help="per-pad thresholds for one robot state")
    th.add_argument("--policy", required=True,
                    help="uniform | body_parts | link_velocity | effective_mass | one a module registers")
    th.add_argument("--q", required=True, help="joint angles, rad, comma-separated (6 on the UR10e)")
    th.add_argument("--qd", required=True, help="joint velocities, rad/s, comma-separated")
    th.add_argument("--human-mass", type=_num, default=D.HUMAN_MASS_KG, help=f"kg (default {D.HUMAN_MASS_KG})")
    th.add_argument("--stiffness", type=_num, default=D.STIFFNESS_N_M, help=f"N/m (default {D.STIFFNESS_N_M:g})")
    th.add_argument("--force-limit", type=_num, default=D.FORCE_LIMIT_N, help=f"N (default {D.FORCE_LIMIT_N:g})")
    th.add_argument("--mass-set", default=None, help="one of the robot's mass sets (default its first; the UR10e: "
                    "paper | ur)")
    th.add_argument("--robot", default="nominal", help="nominal (the UR10e) | iiwa14 | FILE.toml")
    th.add_argument("--paper-compat", action="store_true", help="reproduce the authors' code's quirks")
    th.add_argument("--json", action="store_true", help="a JSON list of the pads instead of a table")
    th.set_defaults(fn=cmd_thresholds)

    pa = sub.add_parser("params", help="the parameter columns a sweep can vary: units, defaults, ranges")
    pa.add_argument("--json", action="store_true", help="a JSON list of the columns instead of a table")
    pa.add_argument("--robot", default="nominal", help="the robot whose scenarios to list: a name or FILE.toml")
    pa.add_argument("--task", default="", help="FILE.toml: another task (default: the robot's own)")
    pa.set_defaults(fn=cmd_params)

    _simulate_arguments(sub.add_parser("simulate", help="run rollouts of one scenario"))
    _run_arguments(sub.add_parser("run", help="one rollout on MuJoCo C in wall-clock time: viewer, trace, video"))
    _serve_arguments(sub.add_parser("serve", help="the live, fail-safe threshold loop for one robot"))

    sw = sub.add_parser("sweep", help="run a TOML sweep spec (resumable, shardable)")
    sw.add_argument("spec", help="the sweep spec (TOML); see examples/")
    sw.add_argument("--out", default=None, help="directory (default runs/<spec name>)")
    _backend_arg(sw)
    sw.add_argument("--shard", default=None, help="i/N: run chunk i, i+N, ... (N processes split one sweep)")
    sw.add_argument("--chunk-size", type=int, default=None,
                    help="rollouts per resumable chunk, >= 1 (default: the run's, the spec's, the backend's)")
    sw.add_argument("--ray", default=None, help="run the chunks as Ray tasks: local | auto | ADDRESS")
    sw.add_argument("--dry-run", action="store_true",
                    help="print the row count, an estimated time and memory (counted from the axes; no frame built)")
    _backend_flags(sw, "sweep")  # --workers, --stepping, --impl, ...: the backends' (``backends.Flag``)
    sw.set_defaults(fn=cmd_sweep)

    pr = sub.add_parser("pareto", help="productivity-safety summaries and fronts of a sweep directory")
    pr.add_argument("dir", help="a sweep's output directory (skinjax sweep; default runs/<spec name>); "
                    "the report goes to DIR/pareto")
    pr.add_argument("--by", default=None, help="comma-separated setting columns (default: those that vary)")
    pr.add_argument("--x", default="tasks_per_hour", help="productivity measure (default tasks_per_hour)")
    pr.add_argument("--y", default="over_limit_pct", help="safety measure (default over_limit_pct)")
    pr.add_argument("--panel", default=None, help="one panel per value of this --by column")
    pr.add_argument("--max-bound", type=float, default=None,
                    help="safe = the 95 %% upper bound on P(contact over the limit) at most this (e.g. 0.05) "
                    "instead of none seen")
    pr.add_argument("--export", default=None, help="write the most productive safe setting to SETTING.toml")
    pr.add_argument("--condition", default=None,
                    help="with --export: which condition's setting, COLUMN=VALUE[,...], e.g. region=hand_fingers; "
                    "needed when the run has several conditions")
    pr.add_argument("--partial", action="store_true",
                    help="summarize a run whose chunks are not all done (refused without it); says how partial")
    pr.set_defaults(fn=cmd_pareto)
    vf = sub.add_parser("verify", help="re-simulate an exported setting over fresh contacts; exit 0 if its bound holds")
    vf.add_argument("setting", help="SETTING.toml (skinjax pareto --export)")
    vf.add_argument("--contacts", type=int, default=200, help="rollouts, one contact each (default 200)")
    _backend_arg(vf)
    vf.add_argument("--seed", type=int, default=None, help="first seed (default: one no sweep uses)")
    vf.add_argument("--out", default=None, help="also write the report to FILE.json")
    _backend_flags(vf, "verify")
    vf.set_defaults(fn=cmd_verify)
    op = sub.add_parser("optimize", help="search a policy's parameters for the most tasks/h whose bound holds "
                        "(CMA-ES over the sweep engine; resumable)")
    op.add_argument("spec", help="the optimize spec (TOML); see examples/optimize_hand.toml")
    op.add_argument("--out", default=None, help="directory (default runs/<spec name>)")
    _backend_arg(op)
    _backend_flags(op, "optimize")
    op.add_argument("--verify-contacts", type=int, default=None,
                    help="fresh contacts each of the found and the best anchor setting is verified on "
                    "(default twice the coverage set)")
    op.set_defaults(fn=cmd_optimize)
    ck = sub.add_parser("check", help="verify a run directory's (or results/'s) parquet files: page checksums and "
                        "row digests; exit 1 if any is damaged")
    ck.add_argument("dir", help="a run directory, a tree of them (results/) or one .parquet file")
    ck.set_defaults(fn=cmd_check)
    _reproduce_arguments(sub.add_parser("reproduce", help="the paper's experiment, side by side"))
    return p


class _Terminated(KeyboardInterrupt):
    """SIGTERM (a batch system's time limit, `timeout`) during long work: unwound as an interrupt,
    so a sweep's provenance records the part it ran and its lock and scratch are released."""


def _on_sigterm(signum, frame):
    raise _Terminated


LONG_WORK = ("sweep", "optimize", "reproduce", "verify")  # serve and run keep their own SIGTERM handling


def main(argv: list[str] | None = None) -> int:
    argv = _join_dash_values(list(sys.argv[1:] if argv is None else argv))
    if argv[:1] and argv[0] in LONG_WORK and threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            return _main(argv)
        finally:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return _main(argv)


def _main(argv: list[str]) -> int:
    if argv[:1] == ["run"] and any(a.startswith("--record") for a in argv) and not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is imported: offscreen without a display
    try:
        args = build_parser().parse_args(argv)
        return int(args.fn(args) or 0)
    except InputError as e:
        print(f"skinjax: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as e:  # a disk that fills or a file removed mid-run: the machine's failure, not the input's
        print(f"skinjax: error: {e.filename or 'io'}: {e.strerror or e}; finished results are kept", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        how = "terminated" if isinstance(e, _Terminated) else "interrupted"
        print(f"skinjax: {how}; finished results are kept", file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130


if __name__ == "__main__":
    sys.exit(main())
