"""From a sweep's answer to a setting file and its re-check (docs/method.md §16.1): the confidence
bound against known counts, export -> verify, and a setting built to be unsafe failing verify."""
from __future__ import annotations

import math

import numpy as np
import pytest

from skinjax import params as P
from skinjax.cli import main
from skinjax.sweeps import pareto, setting, sweep


def test_the_bound_against_known_counts():
    b = pareto.over_limit_bound
    # 0 of n: 1 - 0.05^(1/n) (the "rule of three": about 3/n)
    for n in (1, 10, 59, 100, 1000):
        assert b(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-12)
    assert b(0, 1000) == pytest.approx(3 / 1000, rel=0.01)
    # tabulated one-sided 95 % Clopper-Pearson upper limits
    for k, n, want in ((1, 10, 0.39416), (2, 20, 0.28262)):
        assert b(k, n) == pytest.approx(want, abs=5e-5)
    # by its definition: P(X <= k | p = bound) = 5 %
    from scipy import stats

    for k, n in ((3, 40), (0, 7), (12, 15)):
        assert stats.binom.cdf(k, n, b(k, n)) == pytest.approx(0.05, abs=1e-9)
    got = b(np.array([4, 0, 3]), np.array([4, 0, 5]))
    assert got[0] == 1.0 and math.isnan(got[1]) and 0 < got[2] < 1
    lo, hi = pareto.tasks_per_hour_interval([10.0], [1.0], [20])
    half = stats.t.ppf(0.975, 19) * 1.0 / math.sqrt(20)
    assert lo[0] == pytest.approx(3600 / (10 + half)) and hi[0] == pytest.approx(3600 / (10 - half))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "run"
    sweep.run("examples/tiny.toml", out=str(out), options={"stepping": "adaptive"})
    return out


def test_export_then_verify(tiny_run, tmp_path, capsys):
    path = tmp_path / "s.toml"
    assert main(["pareto", str(tiny_run), "--export", str(path)]) == 0
    s = setting.load(str(path))
    rows = P.table(setting.coverage(s, 4))
    # the setting is the sweep's most productive safe one, every column it held fixed
    ans = np.genfromtxt(tiny_run / "pareto" / "answer.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert s.values["policy"] == str(ans["best_policy"]) and s.values["v_max_m_s"] == float(ans["best_v_max_m_s"])
    assert s.values["reaction"] == "stop" and s.scenarios == ("-x:hand",)
    assert set(rows["scenario"]) == {"-x:hand"} and rows["seed"].min() >= setting.VERIFY_SEED
    assert np.allclose(np.sort(rows["trigger_progress"]), [0.2, 0.4, 0.6, 0.8])
    # 6 contacts cannot show a 5 % bound (0 of 6: 39 %): exit 1; with max_bound 0.5 in the file: exit 0
    capsys.readouterr()
    assert main(["verify", str(path), "--contacts", "6"]) == 1
    assert "DOES NOT HOLD" in capsys.readouterr().out
    path.write_text(path.read_text().replace("max_bound = 0.05", "max_bound = 0.5"))
    rc, rep = setting.verify(str(path), contacts=6)
    assert rc == 0 and rep["contacts"] == 6 and rep["over"] == 0
    assert rep["over_limit_bound"] == pytest.approx(1 - 0.05 ** (1 / 6))


def test_verify_fails_a_setting_built_to_be_unsafe(tmp_path):
    """A 1 N limit: every contact is over it, whatever the bound asked."""
    path = tmp_path / "unsafe.toml"
    path.write_text('[setting]\npolicy = "uniform"\nreaction = "stop"\nv_max_m_s = 1.0\n'
                    'region_force_limit_n = 1.0\n\n[claim]\nmax_bound = 0.99\nscenarios = ["+y:lower"]\n')
    rc, rep = setting.verify(str(path), contacts=3)
    assert rc == 1 and rep["over"] == rep["contacts"] == 3 and rep["over_limit_bound"] == 1.0


@pytest.mark.parametrize("argv, field", [
    (["verify", "examples/tiny.toml"], "setting"),
    (["pareto", "results/sweeps/speed_region", "--condition", "region=hand"], "--condition"),
    (["pareto", "results/sweeps/speed_region", "--export", "x.csv"], "--export"),
    (["pareto", "results/sweeps/speed_region", "--max-bound", "2"], "--max-bound"),
])
def test_bad_setting_input_gives_one_line(argv, field, capsys, tmp_path):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"skinjax: error: {field}"), err


def test_a_setting_names_the_scenarios_of_its_own_robot_and_task(tmp_path):
    """``claim.scenarios`` are checked against the setting's [sim] task and robot, not the default's."""
    from skinjax.errors import InputError
    from skinjax.sweeps import setting

    task = tmp_path / "t.toml"
    task.write_text('name = "t"\n[[segment]]\nname = "out"\nmove_m = [0.0, 0.3, 0.0]\n'
                    '[[segment]]\nname = "down"\nmove_m = [0.0, 0.0, -0.2]\n')
    p = tmp_path / "s.toml"
    p.write_text(f'[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["down:hand"]\n[sim]\ntask = "{task}"\n')
    assert setting.load(str(p)).scenarios == ("down:hand",)
    # a relative task file is the setting file's neighbour, wherever the command runs
    p.write_text('[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["down:hand"]\n[sim]\ntask = "t.toml"\n')
    assert setting.load(str(p)).sim["task"] == str(task.resolve())
    p.write_text(f'[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["+y:hand"]\n[sim]\ntask = "{task}"\n')
    with pytest.raises(InputError, match="unknown scenario '\\+y:hand' for this robot and task; choose from out:"):
        setting.load(str(p))
    p.write_text('[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["+y:hand"]\n[sim]\nrobot = "r2d2"\n')
    with pytest.raises(InputError) as e:
        setting.load(str(p))
    assert e.value.field == "sim.robot"


def test_verify_refuses_a_bad_setting_file(tmp_path, capsys):
    p = tmp_path / "s.toml"
    for text, field in (('[setting]\nseed = 3\n[claim]\nscenarios = ["+y:lower"]\n', "setting.seed"),
                        ('[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["nowhere"]\n', "claim.scenarios"),
                        ('[setting]\npolicy = "uniform"\n[claim]\nmax_bound = 1.5\nscenarios = ["+y:lower"]\n',
                         "claim.max_bound")):
        p.write_text(text)
        assert main(["verify", str(p)]) == 2
        assert capsys.readouterr().err.startswith(f"skinjax: error: {field}: ")
    p.write_text('[setting]\npolicy = "uniform"\n[claim]\nscenarios = ["+y:lower"]\n')
    assert main(["verify", str(p), "--contacts", "0"]) == 2
    assert capsys.readouterr().err.startswith("skinjax: error: --contacts: ")


def test_export_then_serve_config_answers_with_the_sweeps_parameters(tiny_run, tmp_path):
    """The live loop under --config runs the exported setting: the policy and the parameters of the
    sweep's own rows for it (read back from its chunks), and each reply's pressure thresholds are
    the row's level fractions x pressure range at the levels it sets."""
    import argparse
    import json

    import pandas as pd

    from skinjax import realtime, serve

    path = tmp_path / "s.toml"
    assert main(["pareto", str(tiny_run), "--export", str(path)]) == 0
    s = setting.load(str(path))
    rows = pd.read_parquet(tiny_run / "rollouts.parquet")
    row = rows[(rows.policy == s.values["policy"]) & (rows.v_max_m_s == s.values["v_max_m_s"])].iloc[0]
    args = argparse.Namespace(config=str(path), policy=None, human_mass=None, stiffness=None,  # none given
                              force_limit=None, robot=None)
    thr, levels, part_limits = serve.apply_setting(args)
    assert np.isnan(part_limits).all()  # the sweep gave no part its own F_lim
    assert args.policy == row.policy and args.human_mass == row.human_mass_kg
    assert args.stiffness == row.stiffness_n_m and args.force_limit == row.force_limit_n
    assert levels == (row.upper_arm_level, row.lower_arm_level, row.hand_level)
    assert np.allclose(thr, np.array([row.level0, row.level1, row.level2]) * row.pressure_range_n)
    est = realtime.ThresholdEstimator(realtime.PolicySetting(args.policy, args.human_mass, args.stiffness,
                                                             args.force_limit, body_part_levels=levels))
    lines = []
    loop = serve.Loop(est, lines.append, per_message=True, log=lambda t: None, pad_thresholds_n=thr)
    q, qd = est.start_pose_rad.tolist(), [0.4, 1.2, -1.6, 0.8, 0.6, 0.4]
    loop.handle(json.dumps({"t": 1.0, "q": q, "qd": qd}).encode(), loop.clock())
    reply = json.loads(lines[-1])
    want = realtime.ThresholdEstimator(realtime.PolicySetting(row.policy, row.human_mass_kg, row.stiffness_n_m,
                                                              row.force_limit_n, body_part_levels=levels),
                                       use_twin=False).update(q, qd).levels
    assert reply["fresh"] and reply["levels"] == want.tolist()  # the jitted batch function's levels
    assert np.allclose(reply["threshold_n"], thr[want], rtol=1e-6)


def test_export_then_run_config_runs_the_setting_and_traces_its_thresholds(tiny_run, tmp_path, capsys):
    """``skinjax run --config`` runs the exported setting (its policy, speed, levels, thresholds): the
    trace's per-pad pressure thresholds are the setting's at each tick's levels, its total time is
    the sweep's own row's (same scenario, seed and rep; the sweep ran adaptive, within 2 %); a flag
    the file sets, given beside it, is one line."""
    import pandas as pd

    path, trace = tmp_path / "s.toml", tmp_path / "t.parquet"
    assert main(["pareto", str(tiny_run), "--export", str(path)]) == 0
    s = setting.load(str(path))
    assert main(["run", "--config", str(path), "--speed", "0", "--quiet", "--trace", str(trace)]) == 0
    out = capsys.readouterr().out
    assert "pressure thresholds of levels 0, 1, 2" in out
    t = pd.read_parquet(trace)
    v = {**{c.name: c.default for c in P.COLUMNS.values()}, **s.values}
    thr = np.array([v["level0"], v["level1"], v["level2"]]) * v["pressure_range_n"]
    pads = [c[:-len("_level")] for c in t.columns if c.endswith("_level")]
    for p in pads:
        assert np.allclose(t[f"{p}_threshold_n"], thr[t[f"{p}_level"].to_numpy()])
    rows = pd.read_parquet(tiny_run / "rollouts.parquet")
    row = rows[(rows.policy == s.values["policy"]) & (rows.v_max_m_s == s.values["v_max_m_s"]) & (rows.rep == 0)]
    assert t["t_s"].iloc[-1] == pytest.approx(float(row.total_time_s.iloc[0]), rel=0.02)
    assert main(["run", "--config", str(path), "--policy", "uniform", "--speed", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skinjax: error: --policy: set by --config"), err
