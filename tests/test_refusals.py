"""Bad input: one line ``skinjax: error: <field>: <reason>``, exit 2, nothing written or rewritten.

Each test makes its own bad files under ``tmp_path`` and checks that a refused command leaves the
directory as it found it. The sweep and pareto cases are in test_sweep.py / test_pareto.py, the
live loop's in test_serve.py.
"""
import os
import pathlib
import stat

import numpy as np
import pytest

from skinjax import files, params as P
from skinjax.cli import main
from skinjax.errors import InputError

SIM = ["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "none", "--max-time", "0.05"]


def snapshot(d: pathlib.Path) -> dict:
    return {str(p.relative_to(d)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(d.rglob("*"))}


def refused(capsys, field: str, *args) -> str:
    rc = main(list(args))
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1 and lines[0].startswith(f"skinjax: error: {field}: "), err
    return lines[0]


@pytest.mark.parametrize("cmd, field, name", [
    (SIM + ["--out"], "--out", "d.parquet"),
    (SIM + ["--out"], "--out", "newdir/"),
    (["run", "--scenario", "none", "--max-time", "0.05", "--speed", "0", "--quiet", "--trace"], "--trace", "d.parquet"),
    (["run", "--scenario", "none", "--max-time", "0.05", "--speed", "0", "--quiet", "--trace"], "--trace", "d.csv"),
])
def test_output_path_that_is_a_directory_is_refused_before_running(capsys, tmp_path, cmd, field, name):
    (tmp_path / "d.parquet").mkdir()
    (tmp_path / "d.csv").mkdir()
    before = snapshot(tmp_path)
    line = refused(capsys, field, *cmd, str(tmp_path / name) + ("/" if name.endswith("/") else ""))
    assert "directory" in line
    assert snapshot(tmp_path) == before  # no stray .tmp, no file named like the directory


def test_simulate_writes_csv_and_parquet(capsys, tmp_path):
    import pandas as pd

    for name in ("r.parquet", "r.csv"):
        assert main(SIM + ["--out", str(tmp_path / name)]) == 0
    capsys.readouterr()
    a, b = pd.read_parquet(tmp_path / "r.parquet"), pd.read_csv(tmp_path / "r.csv")
    assert len(a) == len(b) == 1 and a.total_time_s.iloc[0] == b.total_time_s.iloc[0]
    refused(capsys, "--out", *SIM, "--out", str(tmp_path / "r.txt"))


def _robot_toml(tmp_path, **override) -> pathlib.Path:
    """The example arm's description, with fields replaced (TOML text per field)."""
    src = pathlib.Path(__file__).parents[1] / "examples" / "robots" / "arm3"
    for f in src.iterdir():
        if f.is_file():
            (tmp_path / f.name).write_bytes(f.read_bytes())
    text = (tmp_path / "arm3.toml").read_text()
    for key, value in override.items():
        lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} ")]
        i = next(k for k, ln in enumerate(lines) if ln.startswith("[") or ln.startswith("[["))  # before the tables
        lines.insert(i, f"{key} = {value}")
        text = "\n".join(lines) + "\n"
    out = tmp_path / "robot.toml"
    out.write_text(text)
    return out


def test_robot_file_refusals(capsys, tmp_path):
    assert main(["robot", str(_robot_toml(tmp_path))]) == 0  # the unmodified example is accepted
    capsys.readouterr()
    (tmp_path / "bin.toml").write_bytes(bytes(range(256)) * 4)
    refused(capsys, "robot", "robot", str(tmp_path / "bin.toml"))
    (tmp_path / "bin.xml").write_bytes(b"\xff\xfe\x00" * 100)
    refused(capsys, "mjcf", "robot", str(_robot_toml(tmp_path, mjcf='"bin.xml"')))
    ragged = _robot_toml(tmp_path, policy_com_local_m="[[0, 0, 0], [0, 0], [0, 0, 0, 0]]")
    refused(capsys, "policy_com_local_m", "robot", str(ragged))
    refused(capsys, "policy_com_local_m", "robot", str(_robot_toml(tmp_path, policy_com_local_m='"x"')))


@pytest.mark.parametrize("args, field", [
    (["--backend", "bogus"], "--backend"),
    (["--scenarios", "+y:foot"], "--scenarios"),
    (["--scenarios", ","], "--scenarios"),
    (["--policies", "bogus"], "--policies"),
    (["--chunk-size", "-1"], "--chunk-size"),
    (["--beside", "nowhere"], "--beside"),
    (["--paper-compat", "--beside", "nowhere"], "--beside"),
])
def test_reproduce_refusal_creates_no_output_directory(capsys, tmp_path, args, field):
    out = tmp_path / "out"
    refused(capsys, field, "reproduce", "--out", str(out), "--reps", "1", *args)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_study_refusal_creates_no_output_directory(capsys, tmp_path):
    refused(capsys, "--chunk-size", "reproduce", "--study", "sensitivity", "--out", str(tmp_path / "s"),
            "--chunk-size", "-5")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_results_are_written_with_the_users_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        files.atomic_write_text("x", tmp_path / "a.txt")
        files.atomic_write_bytes(b"x", tmp_path / "sub" / "b.bin")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")  # what open() gives: the reference
    finally:
        os.umask(old)
    want = stat.S_IMODE(plain.stat().st_mode)
    assert want == 0o666 & ~mask
    for p in (tmp_path / "a.txt", tmp_path / "sub" / "b.bin"):
        assert stat.S_IMODE(p.stat().st_mode) == want, oct(p.stat().st_mode)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_check_file_and_dir_create_nothing(tmp_path):
    target = tmp_path / "a" / "b" / "r.parquet"
    assert files.check_file(target, "--out", (".parquet",)) == target
    files.check_dir(tmp_path / "x" / "y", "--out")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="not a directory"):
        files.check_dir(tmp_path / "f", "--out")
    with pytest.raises(InputError, match="not a directory"):
        files.check_dir(tmp_path / "f" / "sub", "--out")


def test_every_numeric_parameter_has_a_float32_range():
    """The one table bounds every number a row may hold, so nothing the table accepts overflows
    float32 (3.4e38) in the batch path: a pressure range of 1e300 used to pass."""
    f32 = float(np.finfo(np.float32).max)
    for c in P.columns().values():
        if c.choices is None:
            assert c.hi is not None and c.hi <= 1e10, c.name
            lo = 0.0 if (c.positive or c.nonneg) else c.lo
            assert lo is not None and abs(lo) < f32, c.name
    df = P.grid(scenario="none", pressure_range_n=1e300)
    with pytest.raises(InputError, match="pressure_range_n"):
        P.validate(df)
    with pytest.raises(InputError, match="obstacle_lifetime_s"):
        P.validate(P.grid(scenario="none", obstacle_lifetime_s=float("inf")))


def test_simulate_applies_the_table_to_every_value(capsys):
    for flag, value, field in (("--human-mass", "1e300", "human_mass_kg"), ("--force-limit", "1e300", "force_limit_n"),
                               ("--stiffness", "-1", "stiffness_n_m"), ("--v-max", "nan", "v_max_m_s")):
        refused(capsys, field, *SIM, flag, value)


def test_an_os_error_while_writing_is_one_line(capsys, tmp_path, monkeypatch):
    """A disk that fills or a directory removed mid-run: one line naming the file, not a traceback."""
    def full(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "r.parquet"))

    monkeypatch.setattr(files, "atomic_write_parquet", full)
    rc = main(SIM + ["--out", str(tmp_path / "r.parquet")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("skinjax: error: ")
    assert "No space left" in err[0] and "r.parquet" in err[0]


def test_an_empty_sweep_spec_is_refused(capsys, tmp_path):
    spec = tmp_path / "empty.toml"
    spec.write_text("# nothing yet\n")
    line = refused(capsys, str(spec), "sweep", str(spec), "--out", str(tmp_path / "o"), "--dry-run")
    assert "empty" in line and not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- every refusal before any write
# A finished two-region run (16 rollouts in 2 chunks of 8), its pareto report and an exported setting,
# made once; each refusal below runs in a fresh copy of it, which must be byte-identical afterwards
# (same files, same bytes, same modification times: nothing written, created or rewritten).
TWO_REGIONS = """name = "two_regions"
reps = 2

[axes]
policy = ["uniform", "effective_mass"]
v_max_m_s = [0.25, 0.75]
region = ["hand_fingers", "lower_arm_wrist"]

[fixed]
reaction = "stop"
scenario = "-x:hand"
"""


def _content(d: pathlib.Path) -> dict:
    import hashlib

    return {str(p.relative_to(d)): (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir",
                                    p.stat().st_mtime_ns) for p in sorted(d.rglob("*"))}


@pytest.fixture(scope="module")
def run_template(tmp_path_factory):
    from skinjax.sweeps import sweep

    base = tmp_path_factory.mktemp("refusals")
    (base / "two_regions.toml").write_text(TWO_REGIONS)
    run = base / "run"
    sweep.run(str(base / "two_regions.toml"), out=str(run), chunk_size=8, options={"stepping": "adaptive"})
    assert main(["pareto", str(run), "--export", str(run / "setting.toml"), "--condition",
                 "region=hand_fingers"]) == 0
    return run


D = "{D}"  # the copy of the run directory
REFUSALS = [  # (command, the field its one line names, words the line must hold)
    (["pareto", D, "--max-bound", "30"], "--max-bound", ["(0, 1)", "30"]),
    (["pareto", D, "--max-bound", "0"], "--max-bound", []),
    (["pareto", D, "--export", D + "/hand.toml", "--condition", "region=hand"], "--condition",
     ["'hand'", "hand_fingers", "lower_arm_wrist"]),
    (["pareto", D, "--export", D + "/hand.toml", "--condition", "colour=red"], "--condition", ["region"]),
    (["pareto", D, "--export", D + "/hand.toml", "--condition", "region"], "--condition", ["COLUMN=VALUE"]),
    (["pareto", D, "--export", D + "/hand.toml"], "--condition", ["hand_fingers", "lower_arm_wrist"]),
    (["pareto", D, "--export", D + "/hand.csv", "--condition", "region=hand_fingers"], "--export", []),
    (["pareto", D, "--export", D + "/pareto", "--condition", "region=hand_fingers"], "--export", []),
    (["pareto", D, "--condition", "region=hand_fingers"], "--condition", ["--export"]),
    (["pareto", D, "--x", "bogus"], "--x", ["tasks_per_hour"]),
    (["pareto", D, "--by", "colour"], "--by", ["colour"]),
    (["pareto", D, "--panel", "colour"], "--panel", []),
    (["pareto", D + "/nowhere"], "DIR", []),
    (["verify", D + "/setting.toml", "--contacts", "0"], "--contacts", []),
    (["verify", D + "/setting.toml", "--out", D + "/verify.csv"], "--out", []),
    (["verify", D + "/setting.toml", "--out", D + "/pareto"], "--out", []),
    (["verify", D + "/nowhere.toml"], "SETTING", ["nowhere.toml"]),
    (["verify", D + "/spec.toml"], "setting", []),
    (["serve", "--config", D + "/setting.toml", "--policy", "effective_mass", "--stdin"], "--policy",
     ["--config"]),
    (["serve", "--config", D + "/setting.toml", "--human-mass", "5.6", "--stdin"], "--human-mass", []),
    (["serve", "--config", D + "/setting.toml", "--force-limit", "280", "--stdin"], "--force-limit", []),
    (["serve", "--config", D + "/setting.toml", "--robot", "nominal", "--stdin"], "--robot", []),
    (["serve", "--config", D + "/nowhere.toml", "--stdin"], "--config", ["nowhere.toml"]),
    (["serve", "--config", D + "/setting.toml"], "input", ["--stdin"]),
    (["serve", "--stdin", "--rate", "0"], "--rate", []),
    (["serve", "--replay", D + "/spec.toml"], "--replay", []),
    (["serve", "--stdin", "--policy", "bogus"], "policy", []),
    (["run", "--config", D + "/setting.toml", "--policy", "effective_mass", "--speed", "0", "--quiet"], "--policy",
     ["--config"]),
    (["run", "--config", D + "/setting.toml", "--reaction", "stop", "--speed", "0", "--quiet"], "--reaction", []),
    (["run", "--config", D + "/setting.toml", "--paper-compat", "--speed", "0", "--quiet"], "--paper-compat", []),
    (["run", "--config", D + "/nowhere.toml", "--speed", "0", "--quiet"], "--config", ["nowhere.toml"]),
    (["run", "--speed", "0", "--quiet", "--trace", D + "/pareto"], "--trace", ["directory"]),
    (["run", "--speed", "0", "--quiet", "--trace", D + "/trace.txt"], "--trace", []),
    (["run", "--speed", "-1"], "--speed", []),
    (["sweep", D + "/spec.toml", "--out", D, "--chunk-size", "4"], "--chunk-size", ["chunks of 8", "not 4"]),
    (["sweep", D + "/spec.toml", "--out", D, "--chunk-size", "0"], "--chunk-size", []),
    (["sweep", D + "/spec.toml", "--out", D, "--backend", "bogus"], "--backend", []),
    (["sweep", "examples/tiny.toml", "--out", D], "--out", ["different"]),
    (["sweep", D + "/nowhere.toml", "--out", D], None, []),
    (["optimize", "examples/optimize_hand.toml", "--out", D], "--out", []),
    (["optimize", "examples/optimize_hand.toml", "--out", D + "/opt", "--verify-contacts", "0"],
     "--verify-contacts", []),
    (["optimize", "examples/optimize_hand.toml", "--out", D + "/opt", "--backend", "bogus"], "--backend",
     ["mujoco", "mjx"]),
    (["optimize", D + "/spec.toml", "--out", D + "/opt"], None, []),
]


@pytest.mark.parametrize("argv, field, words", REFUSALS, ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_every_refusal_leaves_the_run_directory_byte_identical(run_template, tmp_path, capsys, argv, field, words):
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(run_template, d, copy_function=shutil.copy2)
    before = _content(d)
    argv = [a.replace(D, str(d)) for a in argv]
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("skinjax: error: "), (rc, out, err)
    if field is not None:
        assert lines[0].startswith(f"skinjax: error: {field}: "), lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert _content(d) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy"]  # nothing made beside it either
