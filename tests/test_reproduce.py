"""``skinjax reproduce`` end to end on the CPU with 1 repetition and a reduced scenario set."""
import io
import pathlib

import numpy as np
import pandas as pd
import pytest

from skinjax.cli import main
from skinjax.paper import experiment, tables

SCEN = "+y:lower,-x:hand"
RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results" / "paper"


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = main(["reproduce", "--reps", "1", "--scenarios", SCEN, "--out", str(out)])
    assert rc == 0
    return out


def test_files_and_schema(small_run):
    out = small_run
    for name in ("total_time.csv", "reacted.csv", "levels.csv", "reaction_time.csv", "avoid.csv",
                 "estimated_force.csv", "measured_force.csv", "reacted_quasi_static.csv"):
        assert len(pd.read_csv(out / name)) >= 2, name  # a row per policy (or case) at least
    for name in ("total_time.png", "reaction_times.png", "avoid_distance.png", "thresholds_over_time.png"):
        head = (out / name).read_bytes()[:24]  # a PNG whose IHDR gives a real figure's size
        width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        assert head[:8] == b"\x89PNG\r\n\x1a\n" and width >= 400 and height >= 250, (name, width, height)
    rows = pd.read_parquet(out / "rollouts.parquet")
    assert len(rows) == 2 * 4 * 2 * 2  # both contact types x policies x reactions x scenarios
    assert rows.groupby("contact_type").size().to_dict() == {"quasi_static": 16, "transient": 16}
    assert "## quasi_static" in (out / "report.md").read_text()
    assert {"policy", "reaction", "scenario", "rep", "total_time_s", "reacted", "peak_force_n"} <= set(rows.columns)
    tt = pd.read_csv(out / "total_time.csv")
    assert list(tt.columns) == ["policy", "reaction", "mean_s", "sd_s", "paper_mean_s", "diff_s", "n"]
    assert len(tt) == 8
    lv = pd.read_csv(out / "levels.csv")
    assert {"level0_pct", "level0_paper_pct", "level0_diff_pct"} <= set(lv.columns)
    np.testing.assert_allclose(lv[["level0_pct", "level1_pct", "level2_pct"]].sum(axis=1), 100.0)
    assert "Why our numbers differ" in (out / "report.md").read_text()
    # every table is what its function makes of the written rollouts
    finite = rows[~rows.nonfinite.astype(bool)]
    good = finite[finite.contact_type == "transient"]  # the paper's tables: the first contact type
    clamped = finite[finite.contact_type == "quasi_static"]
    for name, fn in (("total_time", tables.total_time_table), ("levels", tables.level_share_table),
                     ("reacted", tables.reacted_table), ("reaction_time", tables.reaction_time_table),
                     ("measured_force", tables.measured_force_table)):
        for suffix, part in (("", good), ("_quasi_static", clamped)):
            expected = pd.read_csv(io.StringIO(fn(part).to_csv(index=False)))
            pd.testing.assert_frame_equal(pd.read_csv(out / f"{name}{suffix}.csv"), expected, check_exact=True)
    # and the numbers themselves: the mean total time of each (policy, reaction) from the rows
    mean = good.groupby(["policy", "reaction"])["total_time_s"].mean()
    for r in tt.itertuples():
        assert r.mean_s == pytest.approx(mean[(r.policy.lower(), r.reaction.lower())], rel=1e-12)


def test_resume_does_not_redo_finished_chunks(small_run):
    chunks = sorted((small_run / "rollouts" / "chunks").glob("*.parquet"))
    assert chunks
    stamps = [c.stat().st_mtime_ns for c in chunks]
    rc = main(["reproduce", "--reps", "1", "--scenarios", SCEN, "--out", str(small_run), "--no-figures"])
    assert rc == 0
    assert [c.stat().st_mtime_ns for c in chunks] == stamps


def test_resume_after_a_kill(tmp_path, monkeypatch):
    """A run killed after its first chunk runs only the missing chunk on resume, and ends with the
    rows an uninterrupted run gives."""
    from skinjax.sweeps import runner

    df = experiment.experiment_grid(1, ["+y:lower"], ["uniform", "effective_mass"])
    calls = []
    real = runner.run_frame

    def counting(rows, *a, **k):
        calls.append(list(rows["policy"] + rows["reaction"]))
        if die_at and len(calls) == die_at:
            raise KeyboardInterrupt
        return real(rows, *a, **k)

    monkeypatch.setattr(runner, "run_frame", counting)
    die_at = 2
    with pytest.raises(KeyboardInterrupt):
        runner.run_resumable(df, tmp_path / "killed", chunk_size=2)
    assert len(list((tmp_path / "killed" / "chunks").glob("*.parquet"))) == 1
    calls.clear()
    die_at = 0
    res = runner.run_resumable(df, tmp_path / "killed", chunk_size=2)
    assert len(calls) == 1 and calls[0] == ["effective_massstop", "effective_massavoid"]  # only chunk 2
    fresh = runner.run_resumable(df, tmp_path / "fresh", chunk_size=2)
    pd.testing.assert_frame_equal(res, fresh)
    assert len(res) == 4 and not res.duplicated(["policy", "reaction", "scenario", "rep"]).any()


def test_unwritable_out_fails_before_simulating(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["reproduce", "--reps", "1", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--out" in err[0]


# The committed runs are reproduced on other CPUs: XLA's CPU code (vector width, FMA contraction)
# rounds float32 differently from one instruction set to another, and a contact that starts a
# physics substep earlier shifts its event times by that substep. Measured, the committed default
# run (1440 rows) against a rerun on an AMD EPYC: every integer and flag equal; reaction times
# within one 0.5 ms substep (16 rows), task times within one 10 ms tick (1 row); floats within
# 9.1e-3 relative (p99 1.5e-3; energy the worst, peak force 4.6e-3). On the machine that made a run
# the same code gives it bit for bit (a refactor is checked that way: docs/architecture.md).
SUBSTEP_S, TICK_S, CROSS_CPU_RTOL = 0.0005, 0.01, 1e-2
EVENT_TIMES_S = {"reaction_time_s": SUBSTEP_S, "total_time_s": TICK_S, "task_time_s": TICK_S}


def assert_same_outcomes(again: pd.DataFrame, want: pd.DataFrame, cols) -> None:
    """Integers and flags equal; event times within a substep (a tick for task times); other floats
    within ``CROSS_CPU_RTOL``."""
    for col in cols:
        a, b = again[col].to_numpy(), want[col].to_numpy()
        if a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=col)
        elif col in EVENT_TIMES_S:
            np.testing.assert_allclose(a, b, rtol=0, atol=EVENT_TIMES_S[col] * 1.01, err_msg=col)
        else:
            np.testing.assert_allclose(a, b, rtol=CROSS_CPU_RTOL, atol=1e-9, err_msg=col)


def test_committed_rollouts_are_reproduced_row_by_row():
    """Twelve rows of the committed default run (``results/paper/rollouts.parquet``), both contact
    types, every policy and reaction, run again: the same integers and flags, event times and floats
    as ``assert_same_outcomes`` bounds them across CPUs (the slow tier reruns all 720 transient rows
    into the committed tables)."""
    from skinjax import params as P
    from skinjax.rollout import METRIC_COLUMNS
    from skinjax.sweeps import runner

    committed = pd.read_parquet(RESULTS / "rollouts.parquet")
    pick = (committed.groupby(["contact_type", "policy", "reaction"], sort=False).sample(1, random_state=3)
            .sort_index().head(12))
    assert set(pick.contact_type) == {"transient", "quasi_static"} and pick.policy.nunique() == 4
    again = runner.run_frame(pick[[c for c in P.DEFAULTS if c in pick] + ["rep"]].reset_index(drop=True))
    want = pick.reset_index(drop=True)
    assert want["contact"].any() and want["reacted"].any()
    cols = [c for c in METRIC_COLUMNS if c in want]  # columns newer than the committed run are not in it
    assert len(cols) >= len(METRIC_COLUMNS) - 2
    assert_same_outcomes(again, want, cols)


@pytest.mark.slow
def test_default_run_matches_the_committed_tables(tmp_path):
    """The full default experiment (720 rollouts, ~1-3 min on 2 cores) gives the committed tables
    (results/paper/, regenerated whenever the physics changes) and keeps the paper's orderings."""
    from skinjax.sweeps import runner

    rows = runner.run_resumable(experiment.experiment_grid(10), tmp_path, chunk_size=720)
    good = runner.finite_rows(rows)
    assert len(good) == 720
    tt = tables.total_time_table(good)
    committed = pd.read_csv(RESULTS / "total_time.csv")
    # deterministic on one machine (1e-9: CSV round-tripping); on another CPU a row's time may move by
    # a tick (above): the 90-row means by at most 0.11 ms measured, the SDs by 0.09 ms
    same_cpu = np.allclose(tt["mean_s"], committed["mean_s"], rtol=1e-9)
    np.testing.assert_allclose(tt["mean_s"], committed["mean_s"], rtol=0, atol=1e-9 if same_cpu else 2 * TICK_S / 90)
    np.testing.assert_allclose(tt["sd_s"], committed["sd_s"], rtol=0, atol=1e-9 if same_cpu else 2 * TICK_S / 90)
    for rea in ("STOP", "AVOID"):
        m = tt[tt.reaction == rea].set_index("policy")["mean_s"]
        assert m["UNIFORM"] > m["BODY_PARTS"] > m["LINK_VELOCITY"] > m["EFFECTIVE_MASS"]
    lv = tables.level_share_table(good).set_index("policy")
    ref = pd.read_csv(RESULTS / "levels.csv").set_index("policy")
    cols = ["n_contacts", "level0_pct", "level1_pct", "level2_pct"]
    pd.testing.assert_frame_equal(lv[cols], ref[cols], check_dtype=False, rtol=1e-12)
    # the shares themselves: EFFECTIVE_MASS never sets level 0 at impact, and sets level 2 most often
    assert lv.loc["EFFECTIVE_MASS", "level0_pct"] == 0.0
    assert lv.loc["EFFECTIVE_MASS", "level2_pct"] > lv.loc["LINK_VELOCITY", "level2_pct"] > 0.0
    assert lv.loc["BODY_PARTS", "level0_pct"] == pytest.approx(200 / 3) and lv.loc["UNIFORM", "level0_pct"] == 100.0
    # the mechanism behind the paper's negative correlation: less sensitive levels react later
    rt = good[good.reacted.astype(bool)].groupby("level_at_impact")["reaction_time_s"].mean()
    assert rt.loc[0] < rt.loc[1]


def test_paper_compat_report_puts_the_default_run_beside(small_run, tmp_path, capsys):
    """``--paper-compat --beside DIR``: every paper table gains the default run's values of the same
    (quasi-static) contacts as ``default_*`` columns, equal to tables computed from that run."""
    out = tmp_path / "compat"
    rc = main(["reproduce", "--paper-compat", "--reps", "1", "--scenarios", "+y:lower", "--out", str(out),
               "--beside", str(small_run), "--no-figures"])
    assert rc == 0
    capsys.readouterr()  # its progress lines (stderr is no terminal here)
    rows = pd.read_parquet(small_run / "rollouts.parquet")
    # the default run's rows of the same contacts: quasi-static, the compatible run's scenario
    want = tables.all_tables(rows[(rows.contact_type == "quasi_static") & (rows.scenario == "+y:lower")])
    tt = pd.read_csv(out / "total_time.csv")
    assert list(tt.columns) == ["policy", "reaction", "mean_s", "sd_s", "paper_mean_s", "diff_s", "n", "default_mean_s"]
    np.testing.assert_allclose(tt["default_mean_s"], want["total_time"]["mean_s"], rtol=1e-9)
    rc_ = pd.read_csv(out / "reacted.csv")
    np.testing.assert_allclose(rc_["default_hand_pct"], want["reacted"]["hand_pct"], rtol=1e-9)
    ef = pd.read_csv(out / "estimated_force.csv")
    np.testing.assert_allclose(ef["default_estimate_n"], want["estimated_force"]["estimate_n"], rtol=1e-6)
    report = (out / "report.md").read_text()
    assert f"`{small_run}`" in report and "Remaining differences" in report
    # a directory without a finished run is one error line, before anything is simulated
    rc = main(["reproduce", "--paper-compat", "--reps", "1", "--out", str(tmp_path / "x"),
               "--beside", str(tmp_path / "nothing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("skinjax: error: --beside:")
    assert not (tmp_path / "x" / "rollouts").exists()
    # a paper-compatible run is not a default run, and the output directory cannot be beside itself
    for beside, why in ((out, "not a default run"), (tmp_path / "x", "holds no finished run")):
        rc = main(["reproduce", "--paper-compat", "--reps", "1", "--out", str(tmp_path / "x"), "--beside", str(beside)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and why in err[0], err
    assert "--beside" in report.splitlines()[2]  # the report's command repeats the run


def test_tables_on_hand_made_rows():
    """The tables' maths on eight rows whose answers are written out by hand, independent of the
    functions under test (the end-to-end test above only checks that the CSVs are what they make)."""
    nan = np.nan
    rows = pd.DataFrame(
        [("uniform", "stop", "+y:hand", 10.0, True, True, 0, 0.02, nan, 100.0, False),
         ("uniform", "stop", "-x:lower", 12.0, True, True, 0, 0.04, nan, 200.0, False),
         ("uniform", "avoid", "+y:hand", 9.0, True, True, 0, 0.03, 0.10, 150.0, False),
         ("uniform", "avoid", "-x:lower", 9.0, True, True, 0, 0.03, 0.20, 250.0, False),
         ("effective_mass", "stop", "+y:hand", 6.0, True, True, 1, 0.05, nan, 300.0, True),
         ("effective_mass", "stop", "-x:lower", 8.0, True, False, 2, nan, nan, 320.0, True),
         ("effective_mass", "avoid", "+y:hand", 7.0, True, True, 2, 0.07, 0.05, 50.0, False),
         ("effective_mass", "avoid", "-x:lower", 7.0, True, False, 2, nan, 0.0, 60.0, False)],
        columns=["policy", "reaction", "scenario", "total_time_s", "contact", "reacted", "level_at_impact",
                 "reaction_time_s", "avoid_distance_m", "peak_force_n", "exceeded_limit"])
    rows = rows.assign(iso_lv_force_at_impact_n=1.0, iso_em_force_at_impact_n=100.0, energy_j=0.5,
                       force_est_at_impact_n=[nan, nan, nan, nan, 150.0, 200.0, 250.0, 300.0])
    r2 = np.sqrt(2.0)

    tt = tables.total_time_table(rows)
    assert tt[["policy", "reaction"]].values.tolist() == [["UNIFORM", "STOP"], ["UNIFORM", "AVOID"],
                                                         ["EFFECTIVE_MASS", "STOP"], ["EFFECTIVE_MASS", "AVOID"]]
    np.testing.assert_allclose(tt["mean_s"], [11.0, 9.0, 7.0, 7.0], rtol=1e-15)
    np.testing.assert_allclose(tt["sd_s"], [r2, 0.0, r2, 0.0], rtol=1e-15)
    np.testing.assert_allclose(tt["diff_s"], [11.0 - 10.81, 9.0 - 11.07, 7.0 - 7.78, 7.0 - 7.75], rtol=1e-12)
    assert tt["n"].tolist() == [2, 2, 2, 2]

    rc = tables.reacted_table(rows).set_index("policy")
    assert rc.loc["UNIFORM", ["hand_pct", "lower_arm_pct"]].tolist() == [100.0, 100.0]
    assert rc.loc["EFFECTIVE_MASS", ["hand_pct", "lower_arm_pct"]].tolist() == [100.0, 0.0]
    assert rc["upper_arm_pct"].isna().all()  # never hit
    assert rc.loc["EFFECTIVE_MASS", "hand_diff_pct"] == pytest.approx(100.0 - 63.3)

    lv = tables.level_share_table(rows).set_index("policy")
    assert lv.loc["UNIFORM", ["n_contacts", "level0_pct", "level1_pct", "level2_pct"]].tolist() == [4, 100, 0, 0]
    assert lv.loc["EFFECTIVE_MASS", ["level0_pct", "level1_pct", "level2_pct"]].tolist() == [0.0, 25.0, 75.0]

    rt = tables.reaction_time_table(rows)
    assert rt["n_reacted"].tolist() == [2, 2, 1, 1]
    np.testing.assert_allclose(rt["mean_s"], [0.03, 0.03, 0.05, 0.07], rtol=1e-12)
    np.testing.assert_allclose(rt["max_s"], [0.04, 0.03, 0.05, 0.07], rtol=1e-15)
    np.testing.assert_allclose(rt["sd_s"][:2], [0.01 * r2, 0.0], atol=1e-15)
    assert rt["sd_s"][2:].isna().all()  # one reacted row: no spread

    av = tables.avoid_distance_table(rows)
    np.testing.assert_allclose(av["mean_m"], [0.15, 0.025], rtol=1e-12)
    np.testing.assert_allclose(av["sd_m"], [0.05 * r2, 0.025 * r2], rtol=1e-12)
    np.testing.assert_allclose(av["max_m"], [0.20, 0.05], rtol=1e-15)

    mf = tables.measured_force_table(rows)  # run order: policy, then scenario as first seen
    assert mf[["policy", "scenario"]].values.tolist() == [["UNIFORM", "+y:hand"], ["UNIFORM", "-x:lower"],
                                                         ["EFFECTIVE_MASS", "+y:hand"],
                                                         ["EFFECTIVE_MASS", "-x:lower"]]
    np.testing.assert_allclose(mf["peak_force_n"], [125.0, 225.0, 175.0, 190.0], rtol=1e-15)
    np.testing.assert_allclose(mf["peak_force_max_n"], [150.0, 250.0, 300.0, 320.0], rtol=1e-15)
    np.testing.assert_allclose(mf["reacted_pct"], [100.0, 100.0, 100.0, 0.0], rtol=1e-15)
    np.testing.assert_allclose(mf["exceeded_pct"], [0.0, 0.0, 50.0, 50.0], rtol=1e-15)
    np.testing.assert_allclose(mf["peak_over_iso_em"], [1.25, 2.25, 1.75, 1.90], rtol=1e-12)
    assert np.isnan(tables.reaction_force_correlation(rows))  # 2 reacted dynamic-policy rows: too few
