"""``skinjax optimize`` (docs/method.md §16.2): spec checks, the search space, a resumed run."""
from __future__ import annotations

import json

import numpy as np
import pytest

from skinjax.cli import main
from skinjax.errors import InputError
from skinjax.sweeps import optimize, setting

TINY = """name = "tiny-opt"
[optimize]
policy = "effective_mass"
reaction = "stop"
max_bound = 0.7
generations = 2
population = 4
anchor_speeds = [0.8]
[search]
v_max_m_s = {start = 0.3, stop = 1.2}
level1 = {start = 0.05, stop = 0.6}
[fixed]
region = "hand_fingers"
[coverage]
scenario = ["-x:hand"]
trigger_progress = [0.3, 0.5, 0.7]
[sim]
max_time_s = 6
"""


@pytest.mark.parametrize("edit, field", [
    (("[search]", "[search]\nforce_limit_n = {start = 50, stop = 300}"), "search.force_limit_n"),  # the region's
    (("[search]", "[search]\nscenario = {start = 0, stop = 1}"), "search.scenario"),
    (("[search]", "[search]\nlevel0 = {start = 0.1, stop = 0.1}"), "search.level0"),
    (("[search]", "[search]\nhand_level = {start = 0, stop = 2, num = 3}"), "search.hand_level.num"),
    (("max_bound = 0.7", "max_bound = 0.05"), "coverage"),  # 3 contacts cannot show 5 %
    (("policy = \"effective_mass\"", "policy = \"magic\""), "optimize.policy"),
    (("generations = 2", "generations = 0"), "optimize.generations"),
    (("anchor_speeds = [0.8]", "anchor_speeds = [9.0]"), "optimize.anchor_speeds"),
    (("[fixed]", "[fixed]\nv_max_m_s = 0.5"), "fixed.v_max_m_s"),
    (("[fixed]", "[fixed]\nseed = 3"), "fixed.seed"),
    (("[coverage]", "[coverage]\nv_max_m_s = [0.5]"), "coverage.v_max_m_s"),
    (("[sim]", "[simulation]"), "simulation"),
    (("policy = \"effective_mass\"", "policy = [\"effective_mass\"]"), "optimize.policy"),
    (("[coverage]", "[coverage]\nregion = [\"hand_fingers\"]"), "coverage.region"),  # verify could not draw it
    (("scenario = [\"-x:hand\"]", "scenario = [\"none\", \"-x:hand\"]"), "coverage.scenario"),
    (("[fixed]", "[fixed]\nlevel2 = 0.9"), "fixed.level2"),  # searched fractions are sorted together
    (("[coverage]", "[coverage]\nspawn_pad = [1]"), "spawn_pad"),  # the hand has one pad: caught before a run
    (("[coverage]", "[coverage]\napproach_deg = [90.0]"), "approach_deg"),
])
def test_bad_specs_are_refused_by_field(tmp_path, capsys, edit, field):
    path = tmp_path / "o.toml"
    path.write_text(TINY.replace(*edit))
    with pytest.raises(InputError) as e:
        optimize.load(str(path))
    assert e.value.field == field
    assert main(["optimize", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"skinjax: error: {field}:") and "\n" not in err
    assert not (tmp_path / "run").exists()


def test_the_search_space_decodes_to_valid_settings():
    sp = optimize.parse(TINY.replace("level1 = {start = 0.05, stop = 0.6}", "level0 = {start = 0.0, stop = 1.0}\n"
                                     "level2 = {start = 0.0, stop = 1.0}\nhand_level = {start = 0, stop = 2}"))
    rng = np.random.default_rng(0)
    for x in rng.uniform(-0.2, 1.2, size=(200, len(sp.axes))):  # beyond the cube too: clipped
        v = optimize.decode(sp, x)
        fr = [v["level0"], v["level1"], v["level2"]]
        assert 0.0 <= fr[0] and fr[2] <= 1.0 and fr[1] - fr[0] >= optimize.LEVEL_GAP - 1e-12
        assert fr[2] - fr[1] >= optimize.LEVEL_GAP - 1e-12
        assert v["hand_level"] in (0, 1, 2) and 0.3 <= v["v_max_m_s"] <= 1.2
    assert optimize.decode(sp, np.zeros(len(sp.axes)))["v_max_m_s"] == 0.3


def test_a_killed_run_resumes_to_the_same_answer(tmp_path, monkeypatch):
    path = tmp_path / "o.toml"
    path.write_text(TINY)
    full = optimize.run(str(path), out=str(tmp_path / "full"), verify_contacts=3)
    st = json.loads((tmp_path / "full" / "state.json").read_text())
    assert len(st["anchors"]) == 4 and [len(g) for g in st["generations"]] == [4, 4]
    assert all(r["contacts"] == 3 for g in st["generations"] for r in g)

    real = optimize.evaluate
    calls = []

    def dies_in_the_second_generation(*a, **k):
        calls.append(1)
        if len(calls) == 3:  # anchors, generation 0, then killed
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(optimize, "evaluate", dies_in_the_second_generation)
    with pytest.raises(KeyboardInterrupt):
        optimize.run(str(path), out=str(tmp_path / "cut"), verify_contacts=3)
    part = json.loads((tmp_path / "cut" / "state.json").read_text())
    assert len(part["generations"]) == 1 and part["anchors"] is not None
    resumed = []
    monkeypatch.setattr(optimize, "evaluate", lambda *a, **k: resumed.append(1) or real(*a, **k))
    again = optimize.run(str(path), out=str(tmp_path / "cut"), verify_contacts=3)
    assert len(resumed) == 1  # generation 1 only: the anchors and generation 0 came from state.json
    cut = json.loads((tmp_path / "cut" / "state.json").read_text())
    assert cut["generations"] == st["generations"] and cut["anchors"] == st["anchors"]  # nothing lost or run twice
    assert again["found"] == full["found"] and again["verify"] == {
        k: {**v, "setting": v["setting"].replace("full", "cut")} for k, v in full["verify"].items()}
    # the exported setting is a setting file verify reads, at the found values
    s = setting.load(str(tmp_path / "cut" / "found_setting.toml"))
    assert s.values["policy"] == "effective_mass" and s.values["region"] == "hand_fingers"
    assert s.values["v_max_m_s"] == pytest.approx(full["found"]["values"]["v_max_m_s"])
    # a changed spec is another run: refused in that directory
    path.write_text(TINY.replace("generations = 2", "generations = 3"))
    with pytest.raises(InputError) as e:
        optimize.run(str(path), out=str(tmp_path / "cut"))
    assert e.value.field == "--out"
    # the same spec on other physics is another run too, and a folder holding something else is refused
    path.write_text(TINY)
    with pytest.raises(InputError) as e:
        optimize.run(str(path), out=str(tmp_path / "cut"), options={"stepping": "uniform"})  # it ran adaptive
    assert e.value.field == "--backend"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "rollouts.parquet").write_text("a sweep's")
    with pytest.raises(InputError) as e:
        optimize.run(str(path), out=str(tmp_path / "other"))
    assert e.value.field == "--out" and (tmp_path / "other" / "rollouts.parquet").read_text() == "a sweep's"


def test_a_parts_force_limit_is_searched_beside_a_region():
    """The region sets force_limit_n (refused above), not a part's own F_lim: that one can be searched."""
    sp = optimize.parse(TINY.replace("[search]", "[search]\nhand_force_limit_n = {start = 50, stop = 300}"))
    v = optimize.decode(sp, np.full(len(sp.axes), 0.5))
    assert v["hand_force_limit_n"] == pytest.approx(175.0)
