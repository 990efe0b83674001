"""``skinjax reproduce`` end to end on the CPU with 1 repetition and a reduced scenario set."""
import os

import pandas as pd
import pytest

from skinjax.cli import main
from skinjax.paper import experiment, tables

SCEN = "+y:lower,-x:hand"


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = main(["reproduce", "--reps", "1", "--scenarios", SCEN, "--out", str(out)])
    assert rc == 0
    return out


def test_files_and_schema(small_run):
    out = small_run
    for name in ("rollouts.parquet", "report.md", "total_time.csv", "reacted.csv", "levels.csv", "reaction_time.csv",
                 "avoid.csv", "estimated_force.csv", "measured_force.csv", "total_time.png", "reaction_times.png",
                 "avoid_distance.png", "thresholds_over_time.png"):
        assert (out / name).stat().st_size > 0, name
    rows = pd.read_parquet(out / "rollouts.parquet")
    assert len(rows) == 4 * 2 * 2
    assert {"policy", "reaction", "scenario", "rep", "total_time_s", "reacted", "peak_force_n"} <= set(rows.columns)
    tt = pd.read_csv(out / "total_time.csv")
    assert list(tt.columns) == ["policy", "reaction", "mean_s", "sd_s", "paper_mean_s", "diff_s", "n"]
    assert len(tt) == 8
    lv = pd.read_csv(out / "levels.csv")
    assert {"level0_pct", "level0_paper_pct", "level0_diff_pct"} <= set(lv.columns)
    assert "Why our numbers differ" in (out / "report.md").read_text()


def test_resume_does_not_redo_finished_chunks(small_run):
    chunks = sorted((small_run / "rollouts" / "chunks").glob("*.parquet"))
    assert chunks
    stamps = [c.stat().st_mtime_ns for c in chunks]
    rc = main(["reproduce", "--reps", "1", "--scenarios", SCEN, "--out", str(small_run), "--no-figures"])
    assert rc == 0
    assert [c.stat().st_mtime_ns for c in chunks] == stamps


def test_resume_after_a_kill(tmp_path, monkeypatch):
    """A run killed after its first chunk picks up from the second one."""
    from skinjax.sweeps import runner

    df = experiment.experiment_grid(1, ["+y:lower"], ["uniform", "effective_mass"])
    calls = []
    real = runner.run_frame

    def dying(rows, *a, **k):
        calls.append(len(rows))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(rows, *a, **k)

    monkeypatch.setattr(runner, "run_frame", dying)
    with pytest.raises(KeyboardInterrupt):
        runner.run_resumable(df, tmp_path, chunk_size=2)
    assert len(list((tmp_path / "chunks").glob("*.parquet"))) == 1
    calls.clear()
    monkeypatch.setattr(runner, "run_frame", real)
    res = runner.run_resumable(df, tmp_path, chunk_size=2)
    assert len(res) == 4


def test_unwritable_out_fails_before_simulating(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["reproduce", "--reps", "1", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--out" in err[0]


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_readonly_out(tmp_path, capsys):  # pragma: no cover - CI runs as root
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    assert main(["reproduce", "--reps", "1", "--out", str(ro / "x")]) == 2


def test_default_run_keeps_the_paper_orderings(tmp_path):
    """The full default experiment (720 rollouts, ~2-3 min on 2 cores): the paper's orderings hold."""
    from skinjax.sweeps import runner

    rows = runner.run_resumable(experiment.experiment_grid(10), tmp_path, chunk_size=720)
    good = runner.finite_rows(rows)
    assert len(good) == 720
    tt = tables.total_time_table(good)
    for rea in ("STOP", "AVOID"):
        m = tt[tt.reaction == rea].set_index("policy")["mean_s"]
        assert m["UNIFORM"] >= m["BODY_PARTS"] >= m["LINK_VELOCITY"] >= m["EFFECTIVE_MASS"]
    lv = tables.level_share_table(good).set_index("policy")["level0_pct"]
    assert lv["EFFECTIVE_MASS"] == lv.min()
    # the mechanism behind the paper's negative correlation: less sensitive levels react later
    rt = good[good.reacted.astype(bool)].groupby("level_at_impact")["reaction_time_s"].mean()
    assert rt.loc[0] < rt.loc[1]
