"""``System``: the robot, its task and its model built once; tasks as data (waypoints, per-segment
speed, dwell); a user's robot (examples/robots/arm3, not built in) through the same code as the
UR10e and the iiwa: MuJoCo C rollouts, sweeps, ``serve --stdin`` (MJX: the slow tier)."""
import ast
import json
import os
import pathlib
import sys

import numpy as np
import pytest

from skinjax import params as P, system
from skinjax.cli import main
from skinjax.errors import InputError
from skinjax.model import tasks
from skinjax.rollout import SimConfig, task as task_stage

ROOT = pathlib.Path(__file__).resolve().parents[1]
ARM3 = ROOT / "examples" / "robots" / "arm3" / "arm3.toml"
ARM3_CFG = SimConfig(robot=str(ARM3), max_time_s=8.0)


def test_a_system_is_built_once_per_config_and_hashes_by_it_and_its_digest():
    a, b = system.build(SimConfig()), system.of(SimConfig())
    assert a is b and hash(a) == hash((SimConfig(), a.digest)) and a == b
    assert system.of(a) is a and system.of(None) is a
    iiwa = system.build(SimConfig(robot="iiwa14"))
    assert iiwa != a and iiwa.robot.key == "iiwa14" and iiwa.sensing == "joint_torque" and a.sensing == "skin"
    assert iiwa.task.name == "pick_place_iiwa14" and a.task.name == "pick_place_ur10e"
    # the task is part of what a run simulates: another task, another digest (a resume is refused)
    other = system.build(SimConfig(task=str(ROOT / "examples" / "robots" / "arm3" / "task.toml")))
    assert other.digest != a.digest and other.robot is a.robot
    assert system.build(SimConfig(paper_compat=True)).robot.key == "authors"


def test_the_papers_task_file_gives_the_axis_lines_exactly():
    """The task file's arrays are the four axis lines the stage used before tasks were data: unit
    directions and lengths with no rounding (float32), so the rollouts are unchanged bit for bit
    (tests/test_reproduce.py holds the committed rows)."""
    seg = system.of().task_arrays
    np.testing.assert_array_equal(seg["direction"], [[0, 1, 0], [0, 0, -1], [0, 0, 1], [-1, 0, 0]])
    np.testing.assert_array_equal(seg["length_m"], np.float32([0.6, 0.35, 0.35, 0.75]))
    np.testing.assert_array_equal(seg["vec"], np.float32([[0, 0.6, 0], [0, 0, -0.35], [0, 0, 0.35], [-0.75, 0, 0]]))
    assert not seg["absolute"].any() and (seg["speed"] == 1).all() and not seg["dwell_s"].any()
    assert system.of().scenarios == P.SCENARIOS and len(P.SCENARIOS) == 9
    assert system.of().parse_scenario("-x:hand") == (3, 2)


BAD_TASKS = {
    "orientation": ("[[segment]]\nmove_m = [0, 0.1, 0]\norientation = [1, 0, 0, 0]\n", "task.segment[0].orientation"),
    "both": ("[[segment]]\nmove_m = [0, 0.1, 0]\nto_m = [0, 0, 0]\n", "task.segment[0]"),
    "zero move": ("[[segment]]\nmove_m = [0, 0, 0]\n", "task.segment[0].move_m"),
    "not a point": ("[[segment]]\nto_m = [0, 0]\n", "task.segment[0].to_m"),
    "speed": ("[[segment]]\nmove_m = [0, 0.1, 0]\nspeed = 0\n", "task.segment[0].speed"),
    "dwell": ("[[segment]]\nmove_m = [0, 0.1, 0]\ndwell_s = -1\n", "task.segment[0].dwell_s"),
    "unknown key": ("[[segment]]\nmove_m = [0, 0.1, 0]\ncolour = 1\n", "task.segment[0].colour"),
    "no segments": ("name = 'x'\n", "task.segment"),
    "same names": ("[[segment]]\nname = 'a'\nmove_m = [0, 0.1, 0]\n[[segment]]\nname = 'a'\nmove_m = [0, -0.1, 0]\n",
                   "task.segment"),
    "not TOML": ("[[segment\n", "task"),
}


@pytest.mark.parametrize("case", list(BAD_TASKS))
def test_a_bad_task_file_is_one_error_line(tmp_path, capsys, case):
    text, field = BAD_TASKS[case]
    path = tmp_path / "task.toml"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        tasks.load_file(path)
    assert e.value.field == field, e.value
    rc = main(["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "none", "--task", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"skinjax: error: {field}: "), err


def test_a_scenario_names_a_segment_of_the_task():
    arm3 = system.build(ARM3_CFG)
    assert arm3.scenarios[:3] == ("+y:upper", "+y:lower", "+y:hand") and "up:hand" not in arm3.scenarios
    assert arm3.parse_scenario("down:lower") == (1, 1)
    with pytest.raises(InputError, match="unknown phase 'up'"):
        P.to_params(P.grid(scenario="up:hand"), arm3)  # "up" has contacts = false
    with pytest.raises(InputError, match="unknown phase 'down'"):
        P.to_params(P.grid(scenario="down:hand"))  # not a phase of the UR10e's task


def test_a_rows_default_scenario_and_the_task_length_are_its_systems(tmp_path):
    """Where a row names no scenario it takes its System's (the first contact segment on the part
    nearest the tool); the dry run's estimate reads the task's own length."""
    assert P.DEFAULTS["scenario"] == system.of().default_scenario == "+y:hand"  # the UR10e's, as before
    assert system.of().task_length_m == pytest.approx(2.05)
    text = (ROOT / "examples" / "robots" / "arm3" / "task.toml").read_text().replace('name = "+y"', 'name = "side"')
    (tmp_path / "task.toml").write_text(text)
    cfg = SimConfig(robot=str(ARM3), task=str(tmp_path / "task.toml"), max_time_s=8.0)
    sys_ = system.build(cfg)
    assert sys_.default_scenario == "side:hand" and "+y:hand" not in sys_.scenarios
    import pandas as pd

    assert P.validate(pd.DataFrame({"policy": ["uniform"]}), sys_).frame["scenario"].tolist() == ["side:hand"]
    assert sys_.task_length_m == pytest.approx(float(sys_.nominal_lengths_m().sum()))


def test_stages_and_backends_name_no_robot():
    """No robot-name string test outside ``skinjax/model/``: the UR10e, the iiwa and a user's robot
    run through the same code (the descriptions say what differs)."""
    names = {"nominal", "authors", "iiwa14", "ur10e"}
    for path in (ROOT / "skinjax").rglob("*.py"):
        if "model" in path.relative_to(ROOT / "skinjax").parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                consts = [c.value for c in (node.left, *node.comparators) if isinstance(c, ast.Constant)]
                assert not set(consts) & names, f"{path}:{node.lineno} compares with a robot's name"


@pytest.fixture(scope="module")
def arm3_free_run():
    """arm3's task undisturbed (MuJoCo C, traced): sideways, down with a 0.3 s dwell, up at half
    speed, then to an absolute point."""
    from skinjax import backends

    prm = P.to_params(P.grid(policy="effective_mass", scenario="none", v_max_m_s=0.4), ARM3_CFG)
    return backends.run_mujoco(prm, ARM3_CFG, trace=True), prm


def test_a_users_robot_does_its_tasks_waypoints(arm3_free_run):
    from skinjax import rollout

    res, prm = arm3_free_run
    m = rollout.results(res.state, prm)
    assert not m["timed_out"][0] and not m["nonfinite"][0] and not m["contact"][0]
    tcp, phase, t = res.traces["tcp_pos"][0], res.traces["phase"][0], res.traces["t_s"][0]
    n = int(res.state.ticks[0])
    tcp, phase, t = tcp[:n], phase[:n], t[:n]
    arm3 = system.build(ARM3_CFG)
    d = __import__("mujoco").MjData(arm3.model)
    d.qpos[arm3.meta.joint_qpos_adr] = arm3.robot.start_pose_rad
    __import__("mujoco").mj_kinematics(arm3.model, d)
    start = d.site_xpos[arm3.meta.tcp_site_id].copy()
    end_of = lambda k: tcp[np.nonzero(phase == k)[0][-1]]
    tol = task_stage.PHASE_END_M + 2e-3  # a phase ends within 7.5 mm of its target
    np.testing.assert_allclose(end_of(0), start + [0, 0.30, 0], atol=tol)
    np.testing.assert_allclose(end_of(1), end_of(0) + [0, 0, -0.15], atol=tol)
    np.testing.assert_allclose(end_of(2), end_of(1) + [0, 0, 0.15], atol=tol)
    np.testing.assert_allclose(tcp[-1], [0.65, 0.05, 0.25], atol=tol)  # the absolute waypoint
    # the dwell: 0.3 s (30 ticks) at the bottom with no command; the acceleration limit takes the
    # first few to come to rest. Without a dwell the TCP never stops (the slowest command is 5 cm/s)
    speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / np.diff(t)
    still = (phase[1:] == 1) & (speed < 1e-3)
    elsewhere = np.flatnonzero((phase[1:] != 1) & (speed < 1e-3))
    up = np.flatnonzero(phase[1:] == 2)[0]  # the first tick of "up" still accelerates from rest
    assert 24 <= still.sum() <= 30 and set(elsewhere) <= {0, 1, up, up + 1}, (still.sum(), elsewhere)
    # "up" at half the row's 0.4 m/s, the others at the full speed
    assert speed[phase[1:] == 2].max() == pytest.approx(0.2, rel=0.03)
    assert speed[phase[1:] == 0].max() == pytest.approx(0.4, rel=0.03)


def test_a_users_robot_detects_and_stops_on_contact():
    from skinjax.sweeps import runner

    df = P.grid(policy="uniform", reaction="stop", scenario=["+y:hand", "down:upper"], v_max_m_s=0.4)
    res = runner.run_frame(df, ARM3_CFG)
    assert res["contact"].all() and res["reacted"].all() and not res["nonfinite"].any(), res.T
    assert (res["peak_force_n"] > 10).all() and not res["timed_out"].any()


def test_a_users_robot_is_served_over_stdin(monkeypatch, capsys):
    from skinjax import realtime

    est = realtime.ThresholdEstimator(realtime.PolicySetting("effective_mass"), system=realtime.served_system(ARM3))
    q, qd = list(est.start_pose_rad), [0.4, -0.5, 0.8]
    want = est.update(q, qd).levels.tolist()
    lines = [json.dumps({"t": 1.0, "q": q, "qd": qd}), json.dumps({"t": 2.0, "q": q + [0.0] * 3, "qd": qd * 2})]
    r, w = os.pipe()
    os.write(w, ("\n".join(lines) + "\n").encode())
    os.close(w)
    with open(r, "rb", buffering=0) as stdin:
        monkeypatch.setattr(sys, "stdin", type("Stdin", (), {"buffer": stdin})())
        rc = main(["serve", "--stdin", "--per-message", "--robot", str(ARM3), "--policy", "effective_mass"])
    out = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert rc == 0
    fresh = [x for x in out if x["fresh"]]
    assert len(fresh) == 1 and fresh[0]["levels"] == want and len(want) == 3
    assert out[-1]["levels"] == [0, 0, 0]  # the 6-joint message and the end of input: level 0


@pytest.mark.slow
def test_a_users_robot_agrees_on_mjx_and_mujoco_c():
    """The same two arm3 rollouts (a contact and a stop) on both backends: MJX (float32) against
    MuJoCo C through the same stages; times within a tick, peak forces within 2 %."""
    from skinjax import backends, rollout

    cfg = SimConfig(robot=str(ARM3), max_time_s=3.0)
    prm = P.to_params(P.grid(policy="effective_mass", reaction="stop", scenario=["+y:hand", "down:upper"],
                             v_max_m_s=0.4, noise_std=0.0), cfg)
    c = rollout.results(backends.run_mujoco(prm, cfg).state, prm)
    x = rollout.results(backends.run_mjx(prm, cfg, chunk_ticks=25).state, prm)
    np.testing.assert_array_equal(c["contact"], x["contact"])
    np.testing.assert_allclose(x["total_time_s"], c["total_time_s"], atol=0.011)
    np.testing.assert_allclose(x["peak_force_n"], c["peak_force_n"], rtol=0.02)


def test_a_sweep_spec_names_a_users_robot_and_its_scenarios_follow_its_task(tmp_path):
    from skinjax.sweeps import spec

    s = spec.load(ROOT / "examples" / "robots" / "arm3" / "sweep.toml")
    assert s.cfg.robot == str(ARM3) and len(s.frame) == 4 * 3 * 9 * 2 * 2
    assert sorted(s.frame["scenario"].unique()) == sorted(system.build(s.cfg).scenarios)
    assert "down:hand" in set(s.frame["scenario"]) and np.asarray(s.params.human.phase).max() == 3  # "home"
    # a task file in [sim], relative to the spec: its segments name the scenarios
    (tmp_path / "t.toml").write_text((ARM3.parent / "task.toml").read_text().replace('"down"', '"lower"'))
    text = "[axes]\nscenario = 'all'\n[sim]\ntask = 't.toml'\n"
    (tmp_path / "s.toml").write_text(text)
    s = spec.load(tmp_path / "s.toml")
    assert "lower:hand" in set(s.frame["scenario"]) and "-z:hand" not in set(s.frame["scenario"])
    with pytest.raises(InputError) as e:
        spec.parse("[sim]\ntask = 'nowhere.toml'\n")
    assert e.value.field == "sim.task"


def test_an_edited_robot_mjcf_or_task_file_is_another_system(tmp_path):
    """A long-lived process (serve, a notebook, the tests) sees a file it reads change: the robot's
    TOML, its MJCF and its task file are each part of the System's version, and the backends key
    their compiled functions on the System's digest."""
    import shutil
    import time

    d = tmp_path / "arm3"
    shutil.copytree(ARM3.parent, d)
    cfg = SimConfig(robot=str(d / "arm3.toml"))
    a = system.build(cfg)
    assert system.build(cfg) is a
    time.sleep(0.01)
    (d / "task.toml").write_text((d / "task.toml").read_text().replace("speed = 0.5", "speed = 0.25"))
    b = system.build(cfg)
    assert b != a and b.digest != a.digest and b.task_arrays["speed"][2] == np.float32(0.25)
    time.sleep(0.01)
    (d / "arm3.xml").write_text((d / "arm3.xml").read_text().replace('mass="2.0"', 'mass="2.5"'))
    c = system.build(cfg)
    assert c.digest != b.digest and c.meta.chain_body_mass_kg[2] == pytest.approx(2.5)


@pytest.mark.parametrize("text, field", [
    ("[[segment]]\nmove_m = [0, 0.01, 0]\n", "task.segment[0]"),  # ends on its first tick
    ("[[segment]]\nmove_m = [0, 0.2, 0]\n[[segment]]\nmove_m = [0, -0.2, 0]\n[[segment]]\nto_m = [0.65, 0.05, 0.25]\n"
     "[[segment]]\nto_m = [0.65, 0.05, 0.25]\n", "task.segment[3]"),  # a point where it already is
])
def test_a_segment_too_short_to_move_is_refused(tmp_path, text, field):
    (tmp_path / "t.toml").write_text(text)
    with pytest.raises(InputError) as e:
        system.build(SimConfig(robot=str(ARM3), task=str(tmp_path / "t.toml")))
    assert e.value.field == field, e.value


def test_a_pad_names_a_body_part_the_policies_know(tmp_path):
    """The BODY_PARTS policy and the scenarios index the policies' three parts by name, whatever
    order or subset a robot lists: a part they do not know is refused."""
    text = ARM3.read_text().replace('body_parts = ["upper_arm", "lower_arm", "hand"]', 'body_parts = ["hand", "elbow"]')
    (tmp_path / "r.toml").write_text(text.replace('mjcf = "arm3.xml"', f'mjcf = "{ARM3.parent / "arm3.xml"}"')
                                     .replace('task = "task.toml"', f'task = "{ARM3.parent / "task.toml"}"'))
    from skinjax.model import robots

    with pytest.raises(InputError) as e:
        robots.load_file(tmp_path / "r.toml")
    assert e.value.field == "body_parts" and "'elbow'" in e.value.reason


@pytest.mark.parametrize("field, value", [("max_time_s", True), ("servo_kp_1_s", True), ("substeps", True),
                                          ("paper_compat", "false"), ("control_hz", float("nan")),
                                          ("max_time_s", "20")])
def test_a_config_field_of_the_wrong_kind_is_refused_by_name(field, value):
    """A bool is not a number and a string is not a bool: each is named, never taken for 1 or True."""
    from skinjax.errors import InputError

    with pytest.raises(InputError) as e:
        SimConfig(**{field: value})
    assert e.value.field == field


def test_numbers_of_any_real_kind_are_stored_as_the_floats_they_stand_for():
    import numpy as np

    a = SimConfig(max_time_s=np.float64(30), control_hz=np.int64(100), servo_kp_1_s=10)
    assert repr(a) == repr(SimConfig(max_time_s=30.0, servo_kp_1_s=10.0))
    assert all(type(getattr(a, f)) is float for f in ("max_time_s", "control_hz", "servo_kp_1_s"))
