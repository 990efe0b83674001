import json
import subprocess
import sys

import numpy as np
import pytest

from skinjax import iso
from skinjax.cli import main

START = "0.143,-1.785,2.148,-0.338,0.142,-0.032"


def run_cli(capsys, *args):
    rc = main(list(args))
    out, err = capsys.readouterr()
    return rc, out, err


# At START with this fast motion the pads' forces spread over all three levels (nearest level
# boundary 8.8 % away with the defaults, 4.0 % with the lower-arm body model below).
QD_MIXED = "0.4,1.2,-1.6,0.8,0.6,0.4"
BODY_PARTS_BY_PAD = ["upper_arm"] * 4 + ["lower_arm"] * 6 + ["hand"]


def reference_kinematics():
    """Float64 pad velocities and M from MuJoCo C at START, QD_MIXED (independent of the CLI)."""
    import mujoco

    from skinjax import kinematics
    from skinjax.model import load_model

    m, meta = load_model()
    d = mujoco.MjData(m)
    qd = np.array([float(x) for x in QD_MIXED.split(",")])
    d.qpos[meta.joint_qpos_adr] = [float(x) for x in START.split(",")]
    d.qvel[meta.joint_dof_adr] = qd
    kin = kinematics.from_mujoco(m, d, meta)
    return kin, np.einsum("pij,j->pi", kin.pad_jacp, qd)


@pytest.mark.parametrize("extra, human_mass, stiffness, limit, levels", [
    ([], 5.6, 75_000.0, 280.0, [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]),
    (["--human-mass", "2", "--stiffness", "40000", "--force-limit", "320"], 2.0, 40_000.0, 320.0,
     [2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 2]),
])
def test_thresholds_json(capsys, extra, human_mass, stiffness, limit, levels):
    args = ["thresholds", "--policy", "effective_mass", "--q", START, "--qd", QD_MIXED, *extra]
    rc, out, _ = run_cli(capsys, *args, "--json")
    assert rc == 0
    rows = json.loads(out)
    assert [r["pad"] for r in rows] == list(range(11))
    assert set(rows[0]) == {"pad", "body_part", "speed_m_s", "effective_mass_kg", "force_n", "level"}
    assert [r["body_part"] for r in rows] == BODY_PARTS_BY_PAD
    assert [r["level"] for r in rows] == levels  # a CLI stuck at "stale" would give all 0
    speed = np.array([r["speed_m_s"] for r in rows])
    mass = np.array([r["effective_mass_kg"] for r in rows])
    force = np.array([r["force_n"] for r in rows])
    np.testing.assert_allclose(force, np.asarray(iso.transient_force_n(speed, mass, human_mass, stiffness)), rtol=1e-6)
    assert [r["level"] for r in rows] == np.where(force >= limit, 0, np.where(force >= limit / 2, 1, 2)).tolist()
    # speed and Khatib mass against float64 numpy (explicit inverse): measured 1.6e-7 and 2.4e-7 relative
    kin, vel = reference_kinematics()
    np.testing.assert_allclose(speed, np.linalg.norm(vel, axis=-1), rtol=1e-5)
    m_inv = np.linalg.inv(kin.mass_matrix)
    u = vel / np.linalg.norm(vel, axis=-1, keepdims=True)
    ref_mass = 1.0 / np.einsum("pi,pij,jk,plk,pl->p", u, kin.pad_jacp, m_inv, kin.pad_jacp, u)
    np.testing.assert_allclose(mass, ref_mass, rtol=1e-5)
    # the table prints the same rows, 3 decimals
    rc, table, _ = run_cli(capsys, *args)
    assert rc == 0
    assert_table_matches_json(table, rows)


def assert_table_matches_json(table, rows):
    lines = table.strip().splitlines()
    assert lines[0].split() == ["pad", "body_part", "speed_m_s", "eff_mass_kg", "force_n", "level"]
    assert len(lines) == 1 + len(rows)
    for line, r in zip(lines[1:], rows):
        pad, part, speed, mass, force, level = line.split()
        assert (int(pad), part, int(level)) == (r["pad"], r["body_part"], r["level"])
        for text, key in ((speed, "speed_m_s"), (mass, "effective_mass_kg"), (force, "force_n")):
            if r[key] is None:
                assert text == "-"
            else:
                assert float(text) == pytest.approx(r[key], abs=5e-4 + 1e-9 * abs(r[key])), key


@pytest.mark.parametrize("policy", ["uniform", "body_parts", "link_velocity"])
def test_thresholds_table(capsys, policy):
    args = ["thresholds", "--policy", policy, "--q", START, "--qd", QD_MIXED]
    rc, table, _ = run_cli(capsys, *args)
    rc_json, out, _ = run_cli(capsys, *args, "--json")
    assert rc == rc_json == 0
    rows = json.loads(out)
    assert_table_matches_json(table, rows)
    expected = {"uniform": [0] * 11, "body_parts": [1] * 4 + [0] * 7, "link_velocity": [2, 1, 1] + [0] * 8}[policy]
    assert [r["level"] for r in rows] == expected
    if policy == "link_velocity":  # half the moving mass up to each pad (see test_iso_policies)
        expected_kg = [10.354] * 4 + [12.289] * 4 + [13.269, 14.249, 14.975]
        assert [r["effective_mass_kg"] for r in rows] == pytest.approx(expected_kg, rel=1e-6)
    else:
        assert all(r["effective_mass_kg"] is None and r["force_n"] is None for r in rows)


@pytest.mark.parametrize("args, field", [
    (["--policy", "effective_mass", "--q", "1,2,3", "--qd", START], "--q"),
    (["--policy", "nope", "--q", START, "--qd", START], "policy"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--human-mass", "-1"], "--human-mass"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--stiffness", "0"], "--stiffness"),
    (["--policy", "uniform", "--q", START, "--qd", "a,b,c,d,e,f"], "--qd"),
    (["--policy", "uniform", "--q", START, "--qd", START, "--force-limit", "lots"], "--force-limit"),
])
def test_bad_input_one_line(capsys, args, field):
    rc, _, err = run_cli(capsys, "thresholds", *args)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and lines[0].startswith("skinjax: error:")


def test_no_traceback_in_a_real_process():
    p = subprocess.run([sys.executable, "-m", "skinjax.cli", "thresholds", "--policy", "x", "--q", "1", "--qd", "1"],
                       capture_output=True, text=True, check=False)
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
    (["--scenario", "-x:hand", "--contact-type", "clamped"], "contact_type"),
    (["--scenario", "none", "--contact-type", "quasi_static"], "contact_type"),  # nothing to clamp
])
def test_simulate_bad_input_one_line(capsys, args, field):
    rc, _, err = run_cli(capsys, "simulate", "--policy", "uniform", "--reaction", "stop", *args)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and field in lines[0]


def test_thresholds_paper_compat_at_rest(capsys):
    """At rest every pad's estimate is undefined: the default fails safe (level 0), the authors'
    code gives level 2 (docs/method.md §5); the flag must reach the policy."""
    base = ["thresholds", "--policy", "effective_mass", "--q", START, "--qd", "0,0,0,0,0,0", "--json"]
    rc, out, _ = run_cli(capsys, *base)
    rc_c, out_c, _ = run_cli(capsys, *base, "--paper-compat")
    assert rc == rc_c == 0
    assert [r["level"] for r in json.loads(out)] == [0] * 11
    assert [r["level"] for r in json.loads(out_c)] == [2] * 11


def test_simulate_out_writes_what_it_prints(capsys, tmp_path):
    import pandas as pd

    out = tmp_path / "runs.parquet"
    rc, text, err = run_cli(capsys, "simulate", "--policy", "link_velocity", "--reaction", "stop", "--scenario",
                            "-x:hand", "--reps", "2", "--max-time", "6", "--out", str(out))
    assert rc == 0, err
    rows = pd.read_parquet(out)
    assert len(rows) == 2 and rows.rep.tolist() == [0, 1] and set(rows.policy) == {"link_velocity"}
    assert rows.contact.all() and not rows.nonfinite.any()
    lines = [ln for ln in text.splitlines() if ln.startswith("link_velocity")]
    assert len(lines) == 2 and f"wrote 2 rollouts to {out}" in text
    for ln, r in zip(lines, rows.itertuples()):
        assert f"total {r.total_time_s:6.2f} s" in ln and f"F_peak {r.peak_force_n:6.1f} N" in ln


def test_reproduce_paper_compat_through_the_cli(capsys, tmp_path):
    """--paper-compat reaches the simulation: the rows equal a direct paper-compatible run (the
    authors' skin model and their static obstacle, a quasi-static contact, too) and differ from the
    default one."""
    import pandas as pd

    from skinjax import params as P, rollout
    from skinjax.sweeps import runner

    out = tmp_path / "compat"
    rc, _, err = run_cli(capsys, "reproduce", "--paper-compat", "--reps", "1", "--scenarios", "-x:hand",
                         "--policies", "effective_mass", "--no-figures", "--out", str(out))
    assert rc == 0, err
    got = pd.read_parquet(out / "rollouts.parquet")
    df = P.grid(policy="effective_mass", reaction=["stop", "avoid"], scenario="-x:hand", rep=[0])
    want = runner.run_frame(df.assign(skin_model="distance", contact_type="quasi_static", region_force_limit_n=140.0),
                            rollout.SimConfig(paper_compat=True), backend="mujoco")
    assert (got["skin_model"] == "distance").all() and (got["contact_type"] == "quasi_static").all()
    cols = ["reaction", "total_time_s", "level_at_impact", "force_est_at_impact_n", "mass_est_at_impact_kg"]
    pd.testing.assert_frame_equal(got[cols].reset_index(drop=True), want[cols].reset_index(drop=True))
    default = runner.run_frame(df, rollout.SimConfig(), backend="mujoco")
    assert not np.allclose(default["mass_est_at_impact_kg"], got["mass_est_at_impact_kg"])
    assert "paper-compat" in (out / "report.md").read_text()


def test_a_sweep_dry_run_reads_each_file_once_and_builds_one_system(tmp_path, monkeypatch, capsys):
    """``skinjax sweep SPEC --dry-run`` of a user's robot (examples/robots/arm3, copied so no cache
    of this process knows its files): the spec, the robot description, its MJCF and its task file
    are each read once (``tasks.read_text``/``load_toml`` keep a file's text per version), and the
    spec's ``System`` is built once and handed down (``spec.Plan.system``)."""
    import collections
    import pathlib
    import shutil

    from skinjax import system

    src = pathlib.Path(__file__).resolve().parents[1] / "examples" / "robots" / "arm3"
    for name in ("arm3.toml", "arm3.xml", "task.toml", "sweep.toml"):
        shutil.copy(src / name, tmp_path / name)
    reads, builds = collections.Counter(), []
    real_read, real_build = pathlib.Path.read_text, system.build

    def read_text(self, *a, **k):
        reads[self.resolve().name if self.resolve().parent == tmp_path.resolve() else None] += 1
        return real_read(self, *a, **k)

    def build(cfg=system.SimConfig()):
        if str(tmp_path) in cfg.robot_key:
            builds.append(cfg)
        return real_build(cfg)

    monkeypatch.setattr(pathlib.Path, "read_text", read_text)
    monkeypatch.setattr(system, "build", build)
    rc, out, err = run_cli(capsys, "sweep", str(tmp_path / "sweep.toml"), "--dry-run", "--backend", "mujoco")
    assert rc == 0, err
    assert "432 rollouts" in out
    del reads[None]
    assert dict(reads) == {"sweep.toml": 1, "arm3.toml": 1, "arm3.xml": 1, "task.toml": 1}
    assert len(builds) == 1, builds
    # a changed file is read again (its version is another)
    text = real_read(tmp_path / "task.toml")
    (tmp_path / "task.toml").write_text(text + "\n# edited\n")
    reads.clear()
    assert run_cli(capsys, "sweep", str(tmp_path / "sweep.toml"), "--dry-run", "--backend", "mujoco")[0] == 0
    assert reads["task.toml"] == 1 and reads["arm3.xml"] == 0
