"""Adaptive stepping is the default of sweep, verify and optimize; a run begun with uniform resumes
as it began; without a terminal, long work prints a line per chunk."""
import json

import pandas as pd

from skinjax import backends, cli, progress
from skinjax.sweeps import runner

TINY = """
name = "t"
chunk_size = 3
[axes]
policy = ["uniform", "effective_mass"]
v_max_m_s = [0.4, 0.8]
[fixed]
scenario = "+y:hand"
trigger_progress = 0.2
[sim]
max_time_s = 1.5
"""


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_the_default_stepping_is_adaptive_where_the_backend_takes_it():
    assert backends.default_stepping("mujoco") == "adaptive"
    assert backends.default_stepping("mjx") == "adaptive"
    assert backends.default_stepping("mjx", {"solver_iterations": 2}) == "uniform"  # adaptive needs the model's


def test_a_sweep_runs_adaptive_unless_told_and_a_uniform_run_resumes_as_it_began(tmp_path, capsys, monkeypatch):
    spec = tmp_path / "s.toml"
    spec.write_text(TINY)
    rc, o, e = run_cli(capsys, "sweep", spec, "--out", tmp_path / "a")
    assert rc == 0, e
    assert json.loads((tmp_path / "a" / "provenance.json").read_text())["backend_options"]["stepping"] == "adaptive"
    # without a terminal: one line per chunk, rows done of all, the rate and the time left
    lines = [ln for ln in e.splitlines() if ln.startswith("t: ")]
    assert [ln.split()[1] for ln in lines] == ["3/4", "4/4"] and all("/s," in ln and "left" in ln for ln in lines), e

    assert run_cli(capsys, "sweep", spec, "--out", tmp_path / "u", "--stepping", "uniform")[0] == 0
    ref = pd.read_parquet(tmp_path / "u" / "rollouts.parquet")
    real, calls = runner.run_frame, []

    def dies_on_the_second(*a, **k):
        calls.append(k.get("options"))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "run_frame", dies_on_the_second)
    assert run_cli(capsys, "sweep", spec, "--out", tmp_path / "k", "--stepping", "uniform")[0] == 130
    monkeypatch.setattr(runner, "run_frame", real)
    rc, o, e = run_cli(capsys, "sweep", spec, "--out", tmp_path / "k")  # no flag: the run's own stepping
    assert rc == 0 and "resuming with --stepping uniform" in o, (o, e)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "k" / "rollouts.parquet"), ref)
    # asked for the other stepping explicitly: another run, refused in one line
    rc, o, e = run_cli(capsys, "sweep", spec, "--out", tmp_path / "k", "--stepping", "adaptive")
    assert rc == 2 and e.count("\n") == 1 and "holds a different run" in e, e


def test_lines_report_rows_rate_and_time_left(capsys):
    with progress.Lines(10, "job", initial=4) as bar:
        bar.update(3)
        bar.chunk_done()
    err = capsys.readouterr().err
    assert err.startswith("job: 7/10 rollouts (70 %), ") and "left" in err and err.count("\n") == 1


def test_sigterm_during_a_sweep_is_an_interrupt_that_records_its_part(tmp_path):
    """A batch system's time limit (SIGTERM): exit 143, the part it ran in the provenance, no lock left."""
    import os
    import signal
    import subprocess
    import sys
    import time

    spec = tmp_path / "s.toml"
    spec.write_text(TINY)
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "skinjax.cli", "sweep", str(spec), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ})
    deadline = time.monotonic() + 120
    while not (out / "chunks" / "00000.parquet").exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    if p.returncode == 0:  # it finished first: nothing to show on this machine
        return
    assert p.returncode == 143 and "terminated; finished results are kept" in err, err
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["interrupted"] is True and len(prov["wall_s_parts"]) == 1
