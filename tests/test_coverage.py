"""Contact coverage axes (docs/method.md §16.1): every pad of a body part, the approach direction."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import skinjax.system
from skinjax import params as P
from skinjax.cli import main
from skinjax.errors import InputError
from skinjax.sweeps import runner, spec

EACH = """name = "cover"
[axes]
scenario = ["+y:upper", "-x:hand", "-z:lower"]
spawn_pad = "each"
trigger_progress = [0.3, 0.7]
"""


def test_each_pad_gives_every_pad_of_each_scenarios_part_once():
    system = skinjax.system.of()
    plan = spec.parse_plan(EACH)
    s = spec.build(plan)
    pads = {p: len(system.pads_of_part(system.parse_scenario(p)[1])) for p in ("+y:upper", "-x:hand", "-z:lower")}
    assert pads == {"+y:upper": 4, "-x:hand": 1, "-z:lower": 6}  # the UR10e's 11 pads
    assert plan.n_rows == len(s.frame) == 2 * sum(pads.values())
    for (scen, _), g in s.frame.groupby(["scenario", "trigger_progress"]):
        assert sorted(g["spawn_pad"]) == list(range(pads[scen]))
    # to the model's pads of that part, the rows in frame order
    model = s.params.human.spawn_pad
    part = s.params.human.body_part
    assert all(int(m) in system.pads_of_part(int(b)) for m, b in zip(model, part))
    assert len(set(zip(s.frame["scenario"], s.frame["trigger_progress"], model.tolist()))) == len(s.frame)
    assert "spawn_pad (each pad" in spec.describe(plan)


@pytest.mark.parametrize("rows, field, reason", [
    (dict(scenario="+y:hand", spawn_pad=1), "spawn_pad", "beyond the 1 pad of the hand"),
    (dict(scenario="+y:lower", spawn_pad=6), "spawn_pad", "beyond the 6 pads of the lower_arm"),
    (dict(scenario="none", spawn_pad=0), "spawn_pad", "no pad"),
    (dict(scenario="+y:lower", spawn_pad=0.5), "spawn_pad", "integer"),
    (dict(scenario="+y:lower", approach_deg=75.0), "approach_deg", "<= 60"),
    (dict(scenario="+y:lower", approach_deg=-5.0), "approach_deg", ">= 0"),
])
def test_coverage_values_are_checked(rows, field, reason):
    with pytest.raises(InputError) as e:
        P.validate(pd.DataFrame([rows]))
    assert e.value.field == field and reason in e.value.reason


def test_each_is_refused_where_it_means_nothing(tmp_path, capsys):
    for text, field in ((EACH.replace('"-z:lower"', '"none"'), "axes.spawn_pad"),
                        ('[fixed]\nspawn_pad = "each"\n', "fixed.spawn_pad")):
        path = tmp_path / "s.toml"
        path.write_text(text)
        assert main(["sweep", str(path), "--dry-run"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"skinjax: error: {field}:") and "\n" not in err


def test_rows_at_the_defaults_keep_the_frame_they_had():
    """A run that does not use the coverage columns has the frame (so the hash and rows) of before."""
    v = P.validate(P.grid(scenario=["+y:hand", "-x:lower"]))
    assert not {"spawn_pad", "approach_deg"} & set(v.frame.columns)
    np.testing.assert_array_equal(v.params.human.spawn_pad, [-1, -1])
    np.testing.assert_array_equal(v.params.human.approach_rad, [0.0, 0.0])
    w = P.validate(P.grid(scenario=["+y:hand", "-x:lower"], approach_deg=[0.0, 30.0]))
    assert "approach_deg" in w.frame and "spawn_pad" not in w.frame


def test_the_contacts_land_on_the_pads_and_at_the_angles_they_name():
    """C backend, 0.5 m/s, STOP: a forced pad is the pad hit, the rule's pad included; an oblique
    approach meets the pad too, with a smaller peak than head-on (the closing speed along the line
    between them is v cos(angle))."""
    rows = [dict(scenario="+y:upper", spawn_pad=k) for k in range(4)]
    rows += [dict(scenario="+y:lower", approach_deg=a) for a in (0.0, 30.0, 60.0)]
    df = pd.DataFrame(rows).fillna({"spawn_pad": -1, "approach_deg": 0.0}).assign(v_max_m_s=0.5, trigger_jitter=0.0)
    res = runner.run_frame(df, backend="mujoco")
    assert res["contact"].all()
    up = res.iloc[:4]
    model = skinjax.system.of().pads_of_part(0)
    np.testing.assert_array_equal(up["target_pad"], model)
    np.testing.assert_array_equal(up["contact_pad"], model)
    rule = runner.run_frame(pd.DataFrame([dict(scenario="+y:upper", v_max_m_s=0.5, trigger_jitter=0.0)]),
                            backend="mujoco")
    k = int(rule["target_pad"].iloc[0])
    assert up["peak_force_n"].iloc[list(model).index(k)] == rule["peak_force_n"].iloc[0]  # the same rollout
    lo = res.iloc[4:]["peak_force_n"].to_numpy()
    assert lo[0] > lo[1] > lo[2] > 0
    # the transient closed form is linear in the closing speed (§8): at 30 deg about cos 30 of head-on
    # (measured 0.83); at 60 deg the frictionless contact slides along the pad and the part glances
    # off before its spring is compressed that far (measured 0.34 against cos 60 = 0.5)
    assert lo[1] / lo[0] == pytest.approx(np.cos(np.deg2rad(30.0)), rel=0.1)
    assert 0.2 < lo[2] / lo[0] < np.cos(np.deg2rad(60.0))


def test_verify_covers_every_pad_of_its_scenarios_parts():
    from skinjax.sweeps import setting

    s = setting.Setting(values={"policy": "uniform"}, scenarios=("+y:lower", "-x:upper"), max_bound=0.05, sim={})
    rows = P.validate(setting.coverage(s, 20)).frame
    got = sorted(zip(rows["scenario"], rows["spawn_pad"], rows["trigger_progress"].round(6)))
    want = sorted((sc, k, p) for sc, n in (("+y:lower", 6), ("-x:upper", 4)) for k in range(n) for p in (0.3, 0.7))
    assert got == want
    assert rows["seed"].is_unique and rows["seed"].min() >= setting.VERIFY_SEED


def test_a_parts_own_force_limit_moves_only_its_pads_levels_on_both_paths(tmp_path):
    """``hand_force_limit_n`` (docs/method.md §5, §16.2): the hand pad's ISO levels switch at its own
    F_lim, the other pads' at ``force_limit_n``; the batch params and the live estimator (through a
    setting file, as ``serve --config`` reads it) give the same levels for the same state."""
    import argparse

    from skinjax import realtime, serve
    from skinjax.sweeps import setting as St

    system = skinjax.system.of()
    hand = system.pads_of_part(2)
    v = P.validate(pd.DataFrame([dict(scenario="+y:hand", hand_force_limit_n=60.0)]))
    lim = np.asarray(v.params.policy.force_limit_n)[0]
    assert lim.shape == (system.n_pads,) and np.all(lim[hand] == 60.0) and np.all(np.delete(lim, hand) == 280.0)
    assert "hand_force_limit_n" in v.frame and "upper_arm_force_limit_n" not in v.frame
    q = list(system.robot.start_pose_rad)
    qd = [0.4, 1.2, -1.6, 0.8, 0.6, 0.4]
    own_limits = realtime.PolicySetting("effective_mass", part_force_limits_n=(np.nan, np.nan, 60.0))
    base = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass")).update(q, qd)
    own = realtime.ThresholdEstimator(own_limits).update(q, qd)
    np.testing.assert_array_equal(np.delete(own.levels, hand), np.delete(base.levels, hand))
    f = base.force_n[hand]
    want = np.where(f >= 60.0, 0, np.where(f >= 30.0, 1, 2))  # the boundaries F_lim and F_lim / 2
    np.testing.assert_array_equal(own.levels[hand], want)
    assert not np.array_equal(own.levels[hand], base.levels[hand])  # this state's hand pad moves
    jitted = realtime.ThresholdEstimator(own_limits, use_twin=False).update(q, qd)
    np.testing.assert_array_equal(jitted.levels, own.levels)
    # through a setting file, as serve --config reads it
    path = tmp_path / "s.toml"
    St.write(path, {"policy": "effective_mass", "hand_force_limit_n": 60.0}, {"scenarios": ["+y:hand"]}, {}, {})
    args = argparse.Namespace(config=str(path), policy=None, human_mass=None, stiffness=None,  # none given:
                              force_limit=None, robot=None)  # the file's, over the defaults
    _, levels, parts = serve.apply_setting(args)
    est = realtime.ThresholdEstimator(realtime.PolicySetting(args.policy, args.human_mass, args.stiffness,
                                                             args.force_limit, body_part_levels=levels,
                                                             part_force_limits_n=parts))
    np.testing.assert_array_equal(est.update(q, qd).levels, own.levels)
    with pytest.raises(InputError) as e:
        realtime.PolicySetting("effective_mass", part_force_limits_n=(np.nan, -1.0, np.nan))
    assert e.value.field == "lower_arm_force_limit_n"
