"""A sweep's [coverage] table: every setting (grid or sampled point) runs over one fixed contact set
with the same seeds, said up front by --dry-run; bad coverage tables are one line, nothing written."""
import pandas as pd
import pytest

from skinjax import cli
from skinjax.sweeps import pareto, runner, spec as S

# two sampled settings x each hand pad of the +y phase x two trigger points (short rollouts)
SAMPLED = """
name = "cov"
chunk_size = 3
[axes]
policy = ["uniform"]
v_max_m_s = {start = 0.4, stop = 0.8}
[sample]
method = "sobol"
n = 2
seed = 0
[coverage]
scenario = ["+y:hand"]
spawn_pad = "each"
trigger_progress = [0.2, 0.3]
[fixed]
reaction = "stop"
trigger_jitter = 0.05
[sim]
max_time_s = 1.5
"""


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_every_sampled_setting_gets_the_whole_contact_set_with_the_same_seeds():
    plan = S.parse_plan(SAMPLED)
    pads = plan.pads_per_scenario()["+y:hand"]
    assert plan.n_settings == 2 and plan.contacts_per_setting == 2 * pads and plan.n_rows == 4 * pads
    f = S.build(plan).frame
    per = [g for _, g in f.groupby("v_max_m_s", sort=False)]
    assert len(per) == 2
    cols = ["scenario", "spawn_pad", "trigger_progress", "seed"]
    pd.testing.assert_frame_equal(per[0][cols].reset_index(drop=True), per[1][cols].reset_index(drop=True))
    assert per[0]["seed"].tolist() == list(range(2 * pads))  # each contact its own seed


def test_a_grid_coverage_table_means_crossing_the_axes_with_one_seed_per_contact():
    axes = S.build(S.parse_plan(SAMPLED.replace("[sample]\nmethod = \"sobol\"\nn = 2\nseed = 0\n", "")
                                .replace("{start = 0.4, stop = 0.8}", "{start = 0.4, stop = 0.8, num = 2}")))
    assert axes.plan.n_settings == 2 and (axes.frame.groupby("v_max_m_s")["seed"].nunique() ==
                                          axes.plan.contacts_per_setting).all()


def test_dry_run_says_the_contacts_and_the_bound_they_allow(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(SAMPLED)
    rc, o, e = run_cli(capsys, "sweep", p, "--dry-run", "--out", tmp_path / "out")
    k = S.parse_plan(SAMPLED).contacts_per_setting
    assert rc == 0, e
    assert f"contacts: 2 settings x {k} contacts each ([coverage]" in o
    assert f"{100 * (1 - 0.05 ** (1 / k)):.3g} % (0 of {k} over)" in o
    assert f"warning: {k} contacts a setting (fewer than 30)" in o
    assert not (tmp_path / "out").exists()
    big = SAMPLED.replace('trigger_progress = [0.2, 0.3]', 'trigger_progress = {start = 0.1, stop = 0.9, num = 40}')
    p.write_text(big)
    rc, o, e = run_cli(capsys, "sweep", p, "--dry-run")
    assert rc == 0 and "warning" not in o, (o, e)


def test_the_rewritten_sampled_gpu_example_covers_every_setting():
    import pathlib

    plan = S.load_plan(pathlib.Path(__file__).resolve().parents[1] / "examples" / "sampled_gpu.toml")
    assert 0.9e6 <= plan.n_rows <= 1.1e6 and plan.contacts_per_setting >= 100 and plan.coverage is not None


@pytest.mark.parametrize("edit, field", [
    (("[coverage]", "[coverage]\npolicy = [\"uniform\"]"), "coverage.policy"),  # a setting column
    (("[coverage]", "[coverage]\nbogus = [1]"), "coverage.bogus"),  # unknown column
    (('scenario = ["+y:hand"]', 'scenario = ["+y:elbow"]'), "coverage.scenario"),  # unknown value
    (('trigger_progress = [0.2, 0.3]', 'trigger_progress = [0.2, 1.7]'), "trigger_progress"),  # out of range
    (("[fixed]", "[fixed]\ntrigger_progress = 0.5"), "coverage.trigger_progress"),  # in [fixed] and [coverage]
    (('v_max_m_s = {start = 0.4, stop = 0.8}', 'v_max_m_s = {start = 0.4, stop = 0.8}\ntrigger_progress = [0.5]'),
     "coverage.trigger_progress"),  # in [axes] and [coverage]
    (('v_max_m_s = {start = 0.4, stop = 0.8}', 'v_max_m_s = {start = 0.4, stop = 0.8}\napproach_deg = [0.0, 30.0]'),
     "axes.approach_deg"),  # a disturbance beside the table, not in it
    (('scenario = ["+y:hand"]\nspawn_pad = "each"', 'scenario = ["none"]'), "coverage.scenario"),  # no contact
    (("n = 2", "n = 40000000"), "sample.n"),  # over the row limit
])
def test_bad_coverage_tables_are_one_line_and_write_nothing(tmp_path, capsys, edit, field):
    p = tmp_path / "s.toml"
    p.write_text(SAMPLED.replace(*edit))
    for extra in ([], ["--dry-run"]):
        rc, o, e = run_cli(capsys, "sweep", p, "--out", tmp_path / "out", *extra)
        assert rc == 2 and e.count("\n") == 1 and e.startswith(f"skinjax: error: {field}"), e
        assert not (tmp_path / "out").exists()


def test_an_interrupted_coverage_sweep_resumes_to_the_rows_of_one_run(tmp_path, capsys, monkeypatch):
    p = tmp_path / "s.toml"
    p.write_text(SAMPLED)
    full = tmp_path / "full"
    assert run_cli(capsys, "sweep", p, "--out", full)[0] == 0
    ref = pd.read_parquet(full / "rollouts.parquet")
    real, calls = runner.run_frame, []

    def dies_on_the_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "run_frame", dies_on_the_second)
    killed = tmp_path / "killed"
    assert run_cli(capsys, "sweep", p, "--out", killed)[0] == 130
    monkeypatch.setattr(runner, "run_frame", real)
    assert run_cli(capsys, "sweep", p, "--out", killed)[0] == 0
    got = pd.read_parquet(killed / "rollouts.parquet")
    pd.testing.assert_frame_equal(got, ref)
    plan = S.parse_plan(SAMPLED)
    per = got.groupby("v_max_m_s")
    assert (per.size() == plan.contacts_per_setting).all()
    assert (per["seed"].apply(lambda s: sorted(s)) .apply(len) == plan.contacts_per_setting).all()
    assert got["contact"].all()  # every rollout of the set met the body part
    s = pareto.productivity_safety(got, ["v_max_m_s"])
    assert (s["contacts"] == plan.contacts_per_setting).all()
