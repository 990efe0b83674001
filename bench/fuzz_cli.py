"""Fuzz every command with bad input: each case must end with one line ``skinjax: error: <field>:
<reason>``, exit 2, and leave the files it was given (and the directory it ran in) unchanged.

    python bench/fuzz_cli.py [--only CMD] [--out results/bench/fuzz.json]

Cases run in this process (``skinjax.cli.main``) in a scratch directory holding the fixtures (a
binary file, an empty file, a directory, a damaged parquet, robot, task and sweep files with one
bad field each), every case with an alarm so that a case that is wrongly accepted and runs cannot
hang the fuzz. The live loop's messages go through one ``skinjax serve --stdin`` process: every bad
line must be answered at level 0, not fresh, and the loop must not exit. Writes a JSON summary:
counts per command and every case that was not clean, with what happened.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from skinjax.files import atomic_write_text  # noqa: E402

NUMS_POS = ["0", "-1", "nan", "inf", "-inf", "1e300", "abc", ""]  # never a valid positive quantity
Q6 = "0.1,-1.7,2.1,-0.3,0.1,0.0"


class Hung(Exception):
    pass


def fixtures(d: pathlib.Path) -> dict[str, str]:
    """Bad files and directories, made fresh in ``d``; returns their names."""
    (d / "bin.dat").write_bytes(bytes(range(256)) * 8)
    (d / "bin.toml").write_bytes(b"\xff\xfe\x00\x01" * 64)
    (d / "empty.toml").write_text("")
    (d / "garbage.toml").write_text("this is [not toml = \n")
    (d / "adir.toml").mkdir()
    (d / "adir.parquet").mkdir()
    (d / "adir.csv").mkdir()
    (d / "garbage.parquet").write_bytes(b"PAR1 not really" * 10)
    (d / "empty.parquet").write_bytes(b"")
    (d / "afile").write_text("x")
    arm = ROOT / "examples" / "robots" / "arm3"
    for f in arm.iterdir():
        if f.is_file():
            shutil.copy(f, d / f.name)
    base = (d / "arm3.toml").read_text()

    def robot(name: str, key: str, value: str) -> None:
        lines = [ln for ln in base.splitlines() if not ln.startswith(f"{key} ")]
        i = next(k for k, ln in enumerate(lines) if ln.startswith("["))
        lines.insert(i, f"{key} = {value}")
        (d / name).write_text("\n".join(lines) + "\n")

    robots = {
        "r_ragged.toml": ("policy_com_local_m", "[[0, 0, 0], [0, 0], [0, 0, 0, 0]]"),
        "r_binmjcf.toml": ("mjcf", '"bin.dat"'),
        "r_nomjcf.toml": ("mjcf", '"missing.xml"'),
        "r_dirmjcf.toml": ("mjcf", '"adir.toml"'),
        "r_unknown.toml": ("wheels", "4"),
        "r_vel.toml": ("velocity_limit_rad_s", "[-1, 1, 1]"),
        "r_velnan.toml": ("velocity_limit_rad_s", '["a", 1, 1]'),
        "r_count.toml": ("velocity_limit_rad_s", "[1, 1]"),
        "r_pose.toml": ("start_pose_rad", "[100, 0, 0]"),
        "r_sensing.toml": ("sensing", '"telepathy"'),
        "r_key.toml": ("key", '"not a key"'),
        "r_task.toml": ("task", '"missing_task.toml"'),
        "r_tcp.toml": ("tcp_offset_m", "-1"),
        "r_parts.toml": ("body_parts", '["tentacle"]'),
    }
    for name, (k, v) in robots.items():
        robot(name, k, v)
    tasks = {
        "t_empty.toml": "",
        "t_speed.toml": '[[segments]]\nname = "a"\nmove_m = [0.1, 0, 0]\nspeed = -1\n',
        "t_short.toml": '[[segments]]\nname = "a"\nmove_m = [0, 0, 0]\n',
        "t_both.toml": '[[segments]]\nname = "a"\nmove_m = [0.1, 0, 0]\nto_m = [0.1, 0, 0]\n',
        "t_nan.toml": '[[segments]]\nname = "a"\nmove_m = [nan, 0, 0]\n',
        "t_orient.toml": '[[segments]]\nname = "a"\nmove_m = [0.1, 0, 0]\nrpy = [0, 0, 1]\n',
        "t_dwell.toml": '[[segments]]\nname = "a"\nmove_m = [0.1, 0, 0]\ndwell_s = -2\n',
    }
    for name, text in tasks.items():
        (d / name).write_text(text)
    spec = (ROOT / "examples" / "tiny.toml").read_text()
    specs = {
        "s_axis.toml": spec + '\n[axes.extra]\n',
        "s_unknown.toml": 'name = "x"\n[axes]\nbogus_column = [1, 2]\n',
        "s_huge.toml": 'name = "x"\n[axes]\nv_max_m_s = {start = 0.1, stop = 1.0, num = 1e9}\n',
        "s_num0.toml": 'name = "x"\n[axes]\nv_max_m_s = {start = 0.1, stop = 1.0, num = 0}\n',
        "s_range.toml": 'name = "x"\n[axes]\nv_max_m_s = [0.1, 99]\n',
        "s_mass.toml": 'name = "x"\n[axes]\nhuman_mass_kg = [1e300]\n',
        "s_pressure.toml": 'name = "x"\n[axes]\npressure_range_n = [1e300]\n',
        "s_policy.toml": 'name = "x"\n[axes]\npolicy = ["bogus"]\n',
        "s_scen.toml": 'name = "x"\n[axes]\nscenario = ["+y:foot"]\n',
        "s_reps.toml": 'name = "x"\nreps = -3\n[axes]\npolicy = "all"\n',
        "s_sim.toml": 'name = "x"\n[axes]\npolicy = "all"\n[sim]\nmax_time_s = -1\n',
        "s_simkey.toml": 'name = "x"\n[axes]\npolicy = "all"\n[sim]\nwarp_drive = true\n',
        "s_robot.toml": 'name = "x"\n[axes]\npolicy = "all"\n[sim]\nrobot = "nowhere.toml"\n',
        "s_name.toml": 'name = 5\n[axes]\npolicy = "all"\n',
        "s_levels.toml": 'name = "x"\n[axes]\nlevel0 = [0.9]\nlevel1 = [0.5]\n',
        "s_big.toml": 'name = "x"\nreps = 100000\n[axes]\nv_max_m_s = {start = 0.1, stop = 1.0, num = 1000}\n',
    }
    for name, text in specs.items():
        (d / name).write_text(text)
    # sweep directories: a grid that is garbage, and a run whose chunk lacks columns
    (d / "run_garbage").mkdir()
    (d / "run_garbage" / "grid.parquet").write_bytes(b"garbage")
    (d / "run_empty").mkdir()
    return {**robots, **tasks, **specs}


def cases(fx: dict) -> list[tuple[str, list[str]]]:
    """(command, argv) pairs, every one bad."""
    out: list[tuple[str, list[str]]] = []
    add = lambda cmd, argv: out.append((cmd, argv))
    bad_files = ["missing.toml", "bin.toml", "empty.toml", "garbage.toml", "adir.toml"]
    robot_files = [k for k in fx if k.startswith("r_")]
    task_files = [k for k in fx if k.startswith("t_")]
    spec_files = [k for k in fx if k.startswith("s_")]

    # thresholds
    th = ["thresholds", "--policy", "effective_mass", "--q", Q6, "--qd", "0,0,0,0,0,0"]
    for flag in ("--human-mass", "--stiffness", "--force-limit"):
        for v in NUMS_POS:
            add("thresholds", th + [flag, v])
    for flag in ("--q", "--qd"):
        for v in ("", "1,2,3", "a,b,c,d,e,f", "nan,0,0,0,0,0", "inf,0,0,0,0,0", "1,2,3,4,5,6,7"):
            add("thresholds", [x if x != flag else x for x in th[:1]] + th[1:3]
                + (["--q", v, "--qd", "0,0,0,0,0,0"] if flag == "--q" else ["--q", Q6, "--qd", v]))
    for v in ("1e308,1e308,1e308,1e308,1e308,1e308", "1e6,0,0,0,0,0"):
        add("thresholds", th[:3] + ["--q", v, "--qd", "0,0,0,0,0,0"])
    add("thresholds", th[:5] + ["--qd", "1e6,0,0,0,0,0"])
    for v in ("bogus", ""):
        add("thresholds", ["thresholds", "--policy", v, "--q", Q6, "--qd", "0,0,0,0,0,0"])
    add("thresholds", th + ["--mass-set", "bogus"])
    for f in bad_files + ["bogus"]:
        add("thresholds", th + ["--robot", f])

    # robot
    for f in bad_files + robot_files + ["bogus"]:
        add("robot", ["robot", f])

    # params
    for f in bad_files + ["bogus"]:
        add("params", ["params", "--robot", f])
    for f in bad_files + task_files:
        add("params", ["params", "--task", f])

    # simulate (the accepted base runs 0.05 s of simulated time)
    sim = ["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "none", "--max-time", "0.05"]
    for flag, vals in (("--policy", ["bogus", ""]), ("--reaction", ["bogus", "STOPP"]),
                       ("--scenario", ["+y:foot", "bogus", "", "+q:hand", "+y:"]),
                       ("--reps", ["0", "-1", "1e9", "abc", "2000000"]), ("--backend", ["bogus"]),
                       ("--out", ["adir.parquet", "newdir/", "r.txt", "afile/r.parquet", "/proc/r.parquet"]),
                       ("--v-max", NUMS_POS + ["10"]), ("--human-mass", NUMS_POS + ["501"]),
                       ("--stiffness", NUMS_POS), ("--pad-stiffness", NUMS_POS), ("--force-limit", NUMS_POS),
                       ("--region", ["bogus"]), ("--contact-type", ["bogus"]),
                       ("--seed", ["-1", str(2**31), "abc"]), ("--max-time", ["0", "-1", "nan", "1e9", "abc"]),
                       ("--robot", bad_files + robot_files[:4] + ["bogus"]), ("--task", bad_files + task_files)):
        for v in vals:
            add("simulate", [*sim, flag, v])
    add("simulate", [*sim[:6], "+y:hand", "--contact-type", "quasi_static", "--scenario", "none", "--max-time", "0.05"])

    # run
    run = ["run", "--scenario", "none", "--max-time", "0.05", "--speed", "0", "--quiet"]
    for flag, vals in (("--policy", ["bogus"]), ("--reaction", ["bogus"]), ("--scenario", ["+y:foot", "bogus"]),
                       ("--speed", ["-1", "nan", "1e9", "abc"]), ("--trace", ["adir.parquet", "adir.csv", "t.txt",
                                                                             "newdir/", "/proc/t.csv"]),
                       ("--record", ["v.avi", "adir.parquet", "newdir/"]),
                       ("--record-fps", ["0", "-1", "nan", "1e6"]),
                       ("--record-size", ["", "0x0", "axb", "100000x10", "10"]),
                       ("--rep", ["-1", str(2**31)]), ("--seed", ["-1"]), ("--v-max", NUMS_POS),
                       ("--human-mass", NUMS_POS), ("--stiffness", ["0", "-1", "nan"]),
                       ("--force-limit", ["0", "nan", "1e300"]), ("--region", ["bogus"]),
                       ("--max-time", ["0", "-1", "nan", "1e9"])):
        for v in vals:
            add("run", [*run, flag, v])

    # serve (every case refused before the loop starts)
    sv = ["serve", "--stdin"]
    add("serve", ["serve"])
    add("serve", ["serve", "--stdin", "--udp", "9999"])
    for v in ("bogus", "99999", "-1", "localhost:abc", "0.0.0.0:9999", ":"):
        add("serve", ["serve", "--udp", v])
    for v in ("bogus", "1.2.3.4:99999", "host:"):
        add("serve", [*sv, "--reply", v])
    for flag, vals in (("--rate", ["0", "-1", "nan", "1e9"]), ("--policy", ["bogus"]),
                       ("--robot", bad_files + ["bogus"]), ("--human-mass", NUMS_POS),
                       ("--stiffness", ["0", "-1", "nan", "1e300"]), ("--force-limit", NUMS_POS),
                       ("--mass-set", ["bogus"]), ("--stamp-max-age", ["-1", "nan"]),
                       ("--max-bytes", ["0", "-1", "abc"])):
        for v in vals:
            add("serve", [*sv, flag, v])
    for f in ("missing.parquet", "garbage.parquet", "empty.parquet", "adir.parquet", "bin.dat"):
        add("serve", ["serve", "--replay", f])
    add("serve", ["serve", "--replay", "missing.parquet", "--speed", "-1"])

    # reproduce (always with an --out in the scratch directory)
    rp = ["reproduce", "--out", "rp_out", "--reps", "1", "--no-figures"]
    for flag, vals in (("--reps", ["0", "-1", "100000", "abc"]), ("--backend", ["bogus"]),
                       ("--scenarios", ["+y:foot", ",", "bogus"]), ("--policies", ["bogus", ","]),
                       ("--chunk-size", ["-1", "abc", "10000000"]), ("--beside", ["nowhere", "afile"]),
                       ("--study", ["bogus"]), ("--robots", ["nominal"])):
        for v in vals:
            add("reproduce", [*rp, flag, v])
    add("reproduce", [*rp, "--paper-compat", "--beside", "nowhere"])
    add("reproduce", [*rp, "--study", "sensitivity", "--paper-compat"])
    add("reproduce", [*rp, "--study", "sensitivity", "--robots", "bogus"])
    add("reproduce", [*rp, "--study", "sensitivity", "--robots", ","])
    add("reproduce", ["reproduce", "--out", "afile", "--reps", "1"])
    add("reproduce", ["reproduce", "--out", "/proc/rp", "--reps", "1"])

    # sweep
    for f in bad_files + spec_files:
        add("sweep", ["sweep", f, "--out", "sw_out", "--dry-run"])
    for f in ("s_unknown.toml", "s_huge.toml", "s_pressure.toml", "s_policy.toml", "s_sim.toml"):
        add("sweep", ["sweep", f, "--out", "sw_out"])
    tiny = str(ROOT / "examples" / "tiny.toml")
    for flag, vals in (("--shard", ["bogus", "0/0", "3/2", "-1/2", "1/"]), ("--chunk-size", ["0", "-1", "abc"]),
                       ("--workers", ["0", "-1", "100000"]), ("--backend", ["bogus"]), ("--impl", ["bogus"]),
                       ("--solver-iterations", ["-1", "0"]), ("--ls-iterations", ["-1"]),
                       ("--out", ["afile", "/proc/sw"])):
        for v in vals:
            add("sweep", ["sweep", tiny, "--out", "sw_out", flag, v] if flag != "--out" else ["sweep", tiny, flag, v])

    # pareto
    for d in ("missing_dir", "afile", "run_empty", "run_garbage"):
        add("pareto", ["pareto", d])
    # top level
    for argv in (["bogus"], [], ["model-path", "extra"], ["simulate"], ["--nope"]):
        add("cli", argv)
    return out


def classify(rc, err: str, exc: BaseException | None, before: dict, after: dict) -> str | None:
    """None when clean, else what went wrong."""
    if isinstance(exc, Hung):
        return "accepted: still running at the alarm"
    if exc is not None:
        return f"traceback: {type(exc).__name__}: {str(exc)[:160]}"
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    if rc == 0:
        return "accepted: exit 0"
    if rc != 2:
        return f"exit {rc}: {err.strip()[-200:]}"
    errs = [ln for ln in lines if ln.startswith("skinjax: error: ")]
    if len(errs) != 1 or ": " not in errs[0][len("skinjax: error: "):]:
        return f"not one error line: {err.strip()[-200:]!r}"
    if before != after:
        changed = sorted(set(before.items()) ^ set(after.items()))
        return f"refused but wrote: {changed[:3]}"
    return None


def snapshot(d: pathlib.Path) -> dict:
    return {str(p.relative_to(d)): (p.stat().st_size, p.stat().st_mtime_ns) for p in d.rglob("*")
            if "__pycache__" not in p.parts}


def run_case(argv: list[str], alarm_s: int) -> tuple[int | None, str, BaseException | None]:
    from skinjax.cli import main

    def on_alarm(*_):
        raise Hung()

    err = io.StringIO()
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(alarm_s)
    rc, exc = None, None
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(list(argv))
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    except BaseException as e:  # what the fuzz is looking for
        exc = e
        if not isinstance(e, Hung):
            traceback.print_exc(file=err)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return rc, err.getvalue(), exc


BAD_MESSAGES = [
    "", "{", "[]", "null", "42", '"text"', "{}", '{"q": []}', '{"q": "abc"}',
    '{"t": 0, "q": [0,0,0,0,0,0]}', '{"t": 0, "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": [0,0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [NaN,0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": [Infinity,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [1e308,1e308,1e308,1e308,1e308,1e308], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [1e6,0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": [0,0,0,0,0,0], "qd": [1e6,0,0,0,0,0]}',
    '{"t": 0, "q": [0,0,0,0,0,0], "qd": [100,0,0,0,0,0]}', '{"t": 0, "q": ["a",0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [[0],0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": [true,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": "x", "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": null, "qd": null}',
    '{"t": 0, "name": ["a","b","c","d","e","f"], "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "name": [1,2,3,4,5,6], "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    "\x00\x01\x02", "\xff\xfe", "x" * 100_000, '{"q": [' + "0," * 10_000 + "0]}",
    '{"t": 0, "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]' + "}" * 50, "[" * 10_000, '{"a": 1e400}',
    '{"t": 1e400, "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": -1e308, "q": [0,0,0,0,0,0], "qd": [0,0,0,0,0,0]}',
    '{"t": 0, "q": [-1e308,0,0,0,0,0], "qd": [0,0,0,0,0,0]}', '{"t": 0, "q": [0,0,0,0,0,0], "qd": [-1e308,0,0,0,0,0]}',
        '{"t": 0, "q": {"0": 1}, "qd": [0,0,0,0,0,0]}',
]


def fuzz_messages(scratch: pathlib.Path) -> list[tuple[str, str | None]]:
    """Each bad message, after one good one, through its own ``serve --stdin --per-message``: no
    reply after the good one's may be fresh or above level 0, and the loop runs to the end of its
    input (exit 0, no traceback)."""
    good = json.dumps({"t": 1, "q": [float(v) for v in Q6.split(",")], "qd": [0.0] * 6})
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = []
    for m in BAD_MESSAGES:
        # the good message's reply is awaited before the bad one is sent: sent together, one read
        # would take both, and a bad state after a good one in one read supersedes it (level 0 at once)
        p = subprocess.Popen([sys.executable, "-m", "skinjax.cli", "serve", "--stdin", "--per-message"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=scratch,
                             env=env)
        p.stdin.write((good + "\n").encode())
        p.stdin.flush()
        first = []
        while not first or not first[-1].startswith(b"{") or b'"fresh":true' not in first[-1]:
            line = p.stdout.readline()
            if not line:
                break
            first.append(line)
        try:
            rest, errb = p.communicate((m.replace("\n", " ") + "\n").encode("utf-8", "surrogateescape"), timeout=300)
        except BrokenPipeError:
            rest, errb = p.communicate(timeout=300)
        err = errb.decode(errors="replace")
        lines = b"".join(first + [rest]).decode(errors="replace").splitlines()
        replies = [json.loads(ln) for ln in lines if ln.startswith("{")]
        fresh = [i for i, r in enumerate(replies) if r.get("fresh")]
        after = replies[fresh[0] + 1:] if fresh else replies
        problem = None
        if p.returncode != 0:
            problem = f"exit {p.returncode}: {err[-200:]}"
        elif "Traceback" in err:
            problem = f"traceback: {err[-200:]}"
        elif len(fresh) != 1:
            problem = f"{len(fresh)} fresh replies (1 expected: the good message's)"
        elif any(r.get("fresh") or any(v != 0 for v in r.get("levels", [0])) for r in after[1:]):
            problem = "a reply after the bad message is fresh or above level 0"
        out.append((m[:60], problem))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None, help="one command's cases")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench" / "fuzz.json"))
    ap.add_argument("--alarm-s", type=int, default=120)
    args = ap.parse_args()
    from tqdm.auto import tqdm

    scratch = pathlib.Path(tempfile.mkdtemp(prefix="skinjax-fuzz-"))
    fx = fixtures(scratch)
    todo = [(c, a) for c, a in cases(fx) if args.only in (None, c)]
    cwd = os.getcwd()
    os.chdir(scratch)
    results, t0 = [], time.time()
    try:
        for cmd, argv in tqdm(todo, desc="fuzz", unit="case"):
            before = snapshot(scratch)
            rc, err, exc = run_case(argv, args.alarm_s)
            problem = classify(rc, err, exc, before, snapshot(scratch))
            results.append(dict(command=cmd, argv=argv, problem=problem))
            for name in ("rp_out", "sw_out", "newdir", "runs"):  # what an accepted case made
                shutil.rmtree(scratch / name, ignore_errors=True)
        if args.only in (None, "messages"):
            for msg, problem in fuzz_messages(scratch):
                results.append(dict(command="serve message", argv=[msg], problem=problem))
    finally:
        os.chdir(cwd)
        shutil.rmtree(scratch, ignore_errors=True)
    by: dict = {}
    for r in results:
        b = by.setdefault(r["command"], {"cases": 0, "clean": 0})
        b["cases"] += 1
        b["clean"] += r["problem"] is None
    unclean = [r for r in results if r["problem"] is not None]
    summary = dict(command="python bench/fuzz_cli.py", cases=len(results), clean=len(results) - len(unclean),
                   wall_s=round(time.time() - t0, 1), by_command=by, unclean=unclean)
    atomic_write_text(json.dumps(summary, indent=1), pathlib.Path(args.out))
    print(f"{summary['clean']} of {summary['cases']} cases clean ({summary['wall_s']} s); wrote {args.out}")
    for r in unclean:
        print(f"  {r['command']}: {' '.join(r['argv'])[:100]} -> {r['problem']}")


if __name__ == "__main__":
    main()
