import json
import subprocess
import sys

import pytest

from skinjax.cli import main

START = "0.143,-1.785,2.148,-0.338,0.142,-0.032"


def run_cli(capsys, *args):
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


def test_thresholds_json(capsys):
    rc, out, _ = run_cli(capsys, "thresholds", "--policy", "effective_mass", "--q", START, "--qd", "0.3,0.2,-0.3,0.2,0.1,0.1",
                         "--json")
    assert rc == 0
    rows = json.loads(out)
    assert len(rows) == 11
    assert set(rows[0]) == {"pad", "body_part", "speed_m_s", "effective_mass_kg", "force_n", "level"}
    assert [r["body_part"] for r in rows].count("upper_arm") == 4
    assert all(r["level"] in (0, 1, 2) for r in rows)


def test_thresholds_table(capsys):
    rc, out, _ = run_cli(capsys, "thresholds", "--policy", "link_velocity", "--q", START, "--qd", START)
    assert rc == 0 and len(out.strip().splitlines()) == 12


@pytest.mark.parametrize("args, field", [
    (["--policy", "effective_mass", "--q", "1,2,3", "--qd", START], "--q"),
    (["--policy", "nope", "--q", START, "--qd", START], "policy"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--human-mass", "-1"], "--human-mass"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--stiffness", "0"], "--stiffness"),
    (["--policy", "uniform", "--q", START, "--qd", "a,b,c,d,e,f"], "--qd"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--force-limit", "lots"], "--force-limit"),
])
def test_bad_input_one_line(capsys, args, field):
    rc, out, err = run_cli(capsys, "thresholds", *args)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and lines[0].startswith("skinjax: error:")


def test_no_traceback_in_a_real_process():
    p = subprocess.run([sys.executable, "-m", "skinjax.cli", "thresholds", "--policy", "x", "--q", "1", "--qd", "1"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_model_path(capsys):
    rc, out, _ = run_cli(capsys, "model-path")
    assert rc == 0 and out.strip().endswith("ur10e_airskin.xml")


def test_dash_values_are_values():
    from skinjax.cli import _join_dash_values

    assert _join_dash_values(["simulate", "--scenario", "-x:hand", "--q", "-1,2", "--reps", "2"]) == [
        "simulate", "--scenario=-x:hand", "--q=-1,2", "--reps", "2"]


@pytest.mark.parametrize("args, field", [
    (["--scenario", "-x:foot"], "scenario"),
    (["--scenario", "-x:hand", "--human-mass", "nan"], "human_mass_kg"),
    (["--scenario", "-x:hand", "--backend", "gpu"], "backend"),
    (["--scenario", "-x:hand", "--reps", "0"], "--reps"),
])
def test_simulate_bad_input_one_line(capsys, args, field):
    rc, _, err = run_cli(capsys, "simulate", "--policy", "uniform", "--reaction", "stop", *args)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and field in lines[0]
