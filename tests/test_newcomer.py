"""A newcomer's first hour (issue 40): help for every argument, no flag silently ignored beside
``--config``, messages that name the wrong value, provenance over resumes."""
import argparse
import json
import pathlib
import subprocess

import pytest

from skinjax.cli import build_parser, main

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    acts = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(acts[0].choices)


def test_every_argument_of_every_command_has_help():
    p = build_parser()
    assert "robot" in p.description and "``" not in p.description
    missing = [f"{name} {a.dest}" for name, sp in _subparsers(p).items() for a in sp._actions
               if not isinstance(a, argparse._HelpAction) and (not a.help or a.help == argparse.SUPPRESS)]
    assert missing == []
    subs = _subparsers(p)
    help_of = {a.dest: a.help for a in subs["run"]._actions}
    assert "decide" in help_of["reaction"]
    assert "decide" in {a.dest: a.help for a in subs["simulate"]._actions}["reaction"]
    # the README's words for the output defaults
    for cmd in ("sweep", "optimize", "reproduce"):
        out = {a.dest: a.help for a in subs[cmd]._actions}["out"]
        assert "runs/" in out, (cmd, out)


def test_top_level_help_has_no_rst(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "robot" in out


@pytest.mark.parametrize("cmd, flags", [
    ("serve", ["--policy", "effective_mass", "--human-mass", "5.6", "--stiffness", "75000", "--force-limit", "280",
               "--robot", "nominal", "--paper-compat"]),
    ("run", ["--policy", "effective_mass", "--reaction", "stop", "--v-max", "0.5", "--human-mass", "5.6",
             "--stiffness", "75000", "--force-limit", "280", "--region", "", "--paper-compat"]),
])
def test_a_flag_given_at_its_default_beside_config_is_refused(tmp_path, capsys, cmd, flags):
    """A flag a setting file can also set defaults to None (not given): given at its default value
    beside --config it is still refused, in one line naming it (it used to be served silently)."""
    s = tmp_path / "s.toml"
    s.write_text('[setting]\npolicy = "link_velocity"\nreaction = "avoid"\nv_max_m_s = 2.0\n')
    extra = ["--stdin"] if cmd == "serve" else ["--speed", "0", "--quiet"]
    for i in range(0, len(flags), 1):
        if flags[i].startswith("--") and (i + 1 == len(flags) or flags[i + 1].startswith("--")):
            given = [flags[i]]
        elif flags[i].startswith("--"):
            given = flags[i:i + 2]
        else:
            continue
        assert main([cmd, "--config", str(s), *given, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"skinjax: error: {given[0]}: set by --config"), err


def test_serve_config_needs_only_setting_and_sim_and_says_what_it_serves(tmp_path):
    """No [claim]: served; the first line names the policy, robot, limits and setting file."""
    import os
    import sys

    s = tmp_path / "s.toml"
    s.write_text('[setting]\npolicy = "link_velocity"\nreaction = "avoid"\nv_max_m_s = 2.0\nforce_limit_n = 250.0\n'
                 '[sim]\nrobot = "nominal"\n')
    r = subprocess.run([sys.executable, "-m", "skinjax.cli", "serve", "--config", str(s), "--stdin"], input="",
                       capture_output=True, text=True, timeout=120, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr
    first = r.stderr.splitlines()[0]
    assert first.startswith("skinjax serve: policy link_velocity, robot nominal"), first
    assert "force limit 250 N" in first and f"setting {s}" in first
    from skinjax.sweeps import setting

    with pytest.raises(Exception, match="claim.scenarios"):
        setting.load(str(s))  # verify still needs the claim


def test_a_missing_config_file_is_named_as_config(tmp_path, capsys):
    for cmd in (["serve", "--stdin"], ["run", "--speed", "0", "--quiet"]):
        assert main([*cmd, "--config", str(tmp_path / "nowhere.toml")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("skinjax: error: --config: cannot read") and "nowhere.toml" in err, err


def test_git_revision_only_for_the_packages_own_tree(tmp_path, monkeypatch):
    """Installed inside another git tree, no revision is recorded (it would be that tree's)."""
    import shutil

    from skinjax.sweeps import runner

    rev = runner.git_revision()
    top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=ROOT, capture_output=True, text=True)
    if top.returncode == 0 and pathlib.Path(top.stdout.strip()).resolve() == ROOT:
        assert rev and len(rev) == 40
    else:
        assert rev is None
    if shutil.which("git") is None:
        pytest.skip("no git")
    other = tmp_path / "other"
    (other / "vendor" / "skinjax" / "sweeps").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(other)], check=True)
    subprocess.run(["git", "-C", str(other), "-c", "user.email=a@b", "-c", "user.name=a", "commit", "-q",
                    "--allow-empty", "-m", "x"], check=True)
    fake = other / "vendor" / "skinjax" / "sweeps" / "runner.py"
    monkeypatch.setattr(runner, "__file__", str(fake))
    assert runner.git_revision() is None  # vendor/ is not the top of its tree


def test_provenance_keeps_the_wall_time_of_every_part(tmp_path, capsys, monkeypatch):
    """A resume adds its own wall time: wall_s is the total over all parts, wall_s_parts each one's."""
    from skinjax.sweeps import runner, sweep

    spec = tmp_path / "s.toml"
    spec.write_text('name = "p"\nreps = 1\n[axes]\nv_max_m_s = [0.5, 1.0]\n[fixed]\npolicy = "uniform"\n'
                    'reaction = "stop"\nscenario = "none"\n[sim]\nmax_time_s = 0.05\n')
    out = tmp_path / "run"
    real = runner.run_frame
    calls = []

    def killed_in_the_second_chunk(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "run_frame", killed_in_the_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        sweep.run(str(spec), out=str(out), chunk_size=1)
    p1 = json.loads((out / "provenance.json").read_text())
    assert p1["interrupted"] and len(p1["wall_s_parts"]) == 1
    sweep.run(str(spec), out=str(out), chunk_size=1)  # the resume runs the second chunk
    p2 = json.loads((out / "provenance.json").read_text())
    assert not p2["interrupted"] and len(p2["wall_s_parts"]) == 2
    assert p2["wall_s"] == pytest.approx(sum(p2["wall_s_parts"]), abs=0.11)
    assert p2["wall_s_parts"][0] == p1["wall_s_parts"][0]


def test_the_timings_table_is_generated_from_the_bench_json():
    """docs/timings.md is bench/timings.py's output for results/bench/*.json (rerun it after a benchmark),
    each row naming its machine and date; the README links it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("timings", ROOT / "bench" / "timings.py")
    timings = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(timings)
    assert (ROOT / "docs" / "timings.md").read_text() == timings.table(), "run python bench/timings.py"
    rows = timings.rows()
    assert rows and all(r["machine"] and r["date"] for r in rows)
    readme = (ROOT / "README.md").read_text()
    assert "docs/timings.md" in readme and len(readme.splitlines()) <= 150


def test_outputs_default_to_runs_and_a_compat_report_finds_the_paper_run_beside_it(tmp_path, monkeypatch):
    from skinjax.paper import experiment, study
    from skinjax.sweeps import optimize, sweep

    for d in (experiment.DEFAULT_OUT, study.DEFAULT_OUT, sweep.DEFAULT_ROOT, optimize.DEFAULT_OUT):
        assert d.parts[0] == "runs", d
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "paper").mkdir(parents=True)
    (tmp_path / "results" / "paper" / "rollouts.parquet").write_bytes(b"")
    out = pathlib.Path("results") / "paper-compat"
    assert experiment._beside_dir(None, True, out) == (pathlib.Path("results/paper"), False)
    assert experiment._beside_dir(None, False, out) == (None, False)
    assert experiment._beside_dir(None, True, pathlib.Path("results/paper")) == (None, False)  # not itself
