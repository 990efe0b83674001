"""Robot descriptions (docs/method.md §15): the registry, their MJCFs, and one-line errors for a
description with a missing or inconsistent field (at load, and through ``skinjax robot``)."""
import dataclasses
import math

import numpy as np
import pytest

from skinjax import cli
from skinjax.errors import InputError
from skinjax.model import build, iiwa14, load_model, robots
from skinjax.model.build import START_POSE_RAD
from skinjax.model.robots import ROBOTS, UR10E


def test_ur10e_description_is_the_models_constants():
    """The description carries what the code used before it existed (guards 'every result stays
    the same'); the UR10e's start pose written out here."""
    np.testing.assert_array_equal(START_POSE_RAD, [0.143, -1.785, 2.148, -0.338, 0.142, -0.032])
    segs = UR10E.task.segments  # the paper's four lines (docs/method.md §2), from model/tasks/
    assert [s.move_m for s in segs] == [(0, 0.6, 0), (0, 0, -0.35), (0, 0, 0.35), (-0.75, 0, 0)]
    assert [s.name for s in segs if s.contacts] == ["+y", "-z", "-x"] and not any(s.dwell_s for s in segs)
    assert ROBOTS["authors"].velocity_limit_rad_s == build.AUTHORS_VELOCITY_LIMIT_RAD_S
    _, meta = load_model(None, "authors")
    np.testing.assert_allclose(meta.chain_com_local_m[1], (0.175, 0.0, 0.306), atol=1e-12)  # quirk f (§14)


def test_committed_iiwa_mjcf_is_generated():
    assert iiwa14.MJCF_PATH.read_text() == iiwa14.build_mjcf()


@pytest.mark.parametrize("key", list(ROBOTS))
def test_every_robot_loads_and_matches_its_mjcf(key):
    m, meta = load_model(None, key)
    r = ROBOTS[key]
    assert meta.robot == key and meta.n_joints == r.n_joints == len(r.start_pose_rad)
    assert meta.n_pads == len(r.pads) and meta.mass_set == r.mass_sets[0]
    # every robot contact geom (pads or link capsules) is on a link, and only they touch the human
    assert len(meta.link_geom_ids) == (len(r.pads) if r.sensing == "skin" else r.n_joints)
    assert set(meta.link_geom_link.tolist()) <= set(range(r.n_joints))


def _broken(**changes):
    return dataclasses.replace(UR10E, **changes)


_PADS = list(UR10E.pads)
BROKEN = {
    "start pose length": (_broken(start_pose_rad=UR10E.start_pose_rad[:5]), "start_pose_rad"),
    "start pose outside the range": (_broken(start_pose_rad=(0.0, 0.0, 3.5, 0.0, 0.0, 0.0)), "start_pose_rad"),
    "pad on an unknown link": (_broken(pads=(dataclasses.replace(_PADS[0], parent="elbow_link"), *_PADS[1:])),
                               "pads[0].parent"),
    "pad on an unknown body part": (_broken(pads=(*_PADS[:10], dataclasses.replace(_PADS[10], body_part="head"))),
                                    "pads[10].body_part"),
    "zero velocity limit": (_broken(velocity_limit_rad_s=(2.094, 0.0, 3.142, 3.142, 3.142, 3.142)),
                            "velocity_limit_rad_s"),
    "negative effort limit": (_broken(effort_limit_nm=(330.0, 330.0, -150.0, 56.0, 56.0, 56.0)), "effort_limit_nm"),
    "NaN gain": (_broken(servo_kv=(400.0, math.nan, 250.0, 10.0, 10.0, 2.0)), "servo_kv"),
    "one link too few": (_broken(link_names=UR10E.link_names[:5]), "link_names"),
    "repeated joint": (_broken(joint_names=("a", "a", "b", "c", "d", "e")), "joint_names"),
    "unknown sensing": (_broken(sensing="radar"), "sensing"),
    "skin without pads": (_broken(pads=()), "pads"),
    "no task": (_broken(task=((1, 0.6),)), "task"),
    "negative TCP offset": (_broken(tcp_offset_m=-0.1), "tcp_offset_m"),
    "pad frame on an unknown body": (_broken(frame_bodies=(("rg6_base", "gripper"),)), "frame_bodies"),
    "pad centre not a point": (_broken(pads=(dataclasses.replace(_PADS[0], center=(0.0, "a", 0.0)), *_PADS[1:])),
                               "pads[0].center"),
    "pad axis not unit": (_broken(pads=(dataclasses.replace(_PADS[0], axis=(2.0, 0.0, 0.0)), *_PADS[1:])),
                          "pads[0].axis"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_inconsistent_description_fails_at_load_naming_the_field(case):
    desc, field = BROKEN[case]
    with pytest.raises(InputError) as e:
        load_model(None, desc)
    assert e.value.field == field and "\n" not in str(e.value), str(e.value)


MJCF_MISMATCH = {  # consistent descriptions that disagree with the compiled MJCF
    "servo gain": (_broken(servo_kv=(400.0, 400.0, 250.0, 10.0, 10.0, 3.0)), "servo_kv", "'wrist_3'"),
    "velocity limit": (_broken(velocity_limit_rad_s=(2.0,) * 6), "velocity_limit_rad_s", "'shoulder_pan'"),
    "joint range": (_broken(joint_range_rad=(2 * math.pi,) * 6), "joint_range_rad", "'elbow'"),
    "joint name": (_broken(joint_names=("shoulder_pan", "shoulder_lift", "knee", "wrist_1", "wrist_2", "wrist_3")),
                   "joint_names", "'knee'"),
    "joint order": (_broken(joint_names=("shoulder_lift", "shoulder_pan") + UR10E.joint_names[2:]), "joint_names",
                    "'shoulder_lift'"),
}


@pytest.mark.parametrize("case", list(MJCF_MISMATCH))
def test_description_disagreeing_with_its_mjcf_fails_at_load(case):
    desc, field, joint = MJCF_MISMATCH[case]
    with pytest.raises(InputError) as e:
        load_model(None, desc)
    assert e.value.field == field and joint in e.value.reason, str(e.value)


def _iiwa_toml(tmp_path, drop=None, extra=""):
    r = ROBOTS["iiwa14"]
    fields = dict(key="iiwa_copy", title="copy", mjcf=str(iiwa14.MJCF_PATH), mass_sets=list(r.mass_sets),
                  joint_names=list(r.joint_names), link_names=list(r.link_names), chain_bodies=list(r.chain_bodies),
                  base_body=r.base_body, joint_range_rad=list(r.joint_range_rad),
                  velocity_limit_rad_s=list(r.velocity_limit_rad_s), effort_limit_nm=list(r.effort_limit_nm),
                  servo_kv=list(r.servo_kv), start_pose_rad=list(r.start_pose_rad),
                  task="pick_place_iiwa14", tcp_offset_m=r.tcp_offset_m, sensing=r.sensing)
    fields.pop(drop, None)
    lit = lambda v: repr(v) if not isinstance(v, str) else f'"{v}"'
    path = tmp_path / "robot.toml"
    path.write_text("".join(f"{k} = {lit(v)}\n" for k, v in fields.items()) + extra)
    return path


def test_description_file_loads_like_the_builtin(tmp_path):
    desc = robots.load_file(_iiwa_toml(tmp_path))
    m, meta = load_model(None, desc)
    _, ref = load_model(None, "iiwa14")
    assert meta.robot == "iiwa_copy" and meta.description is desc
    np.testing.assert_array_equal(meta.chain_body_mass_kg, ref.chain_body_mass_kg)
    np.testing.assert_array_equal(meta.joint_dof_adr, ref.joint_dof_adr)


@pytest.mark.parametrize("drop, extra, field", [
    ("servo_kv", "", "servo_kv: missing"),
    ("mjcf", "", "mjcf: missing"),
    (None, "colour = 3\n", "colour: unknown field"),
    (None, "[[pads]]\nparent = 'iiwa_link_1'\n", "pads[0]: missing"),
    (None, "pads = [1]\n", "pads[0]: must be a table"),
    (None, "[[pads]]\nparent = ['iiwa_link_1']\n", "pads[0].parent: must be a body name"),
    (None, "frame_bodies = 'x'\n", "frame_bodies: must be a table"),
])
def test_description_file_with_a_missing_field_is_one_error_line(tmp_path, capsys, drop, extra, field):
    path = _iiwa_toml(tmp_path, drop, extra)
    assert cli.main(["robot", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"skinjax: error: {field}") and err.count("\n") == 1, err


def test_robot_command_prints_the_description(capsys):
    assert cli.main(["robot", "iiwa14", "--json"]) == 0
    import json

    out = json.loads(capsys.readouterr().out)
    assert out["sensing"] == "joint_torque" and len(out["joints"]) == 7
    np.testing.assert_allclose(out["tcp_at_start_m"], (0.668, -0.2824, 0.367), atol=1e-4)
