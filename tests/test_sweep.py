"""Sweep specs and the `skinjax sweep` / `skinjax pareto` commands (MuJoCo C backend, tiny sweeps)."""
import itertools
import pathlib

import numpy as np
import pandas as pd
import pytest

from skinjax import cli, iso
from skinjax.errors import InputError
from skinjax.sweeps import pareto, runner, spec as S, sweep

# Short rollouts (the body part comes early in the +y phase) keep every run to seconds.
TINY = """
name = "t"
reps = 2
chunk_size = 3
[axes]
policy = ["uniform", "effective_mass"]
v_max_m_s = {start = 0.4, stop = 0.8, num = 2}
[fixed]
scenario = "+y:hand"
trigger_progress = 0.2
trigger_jitter = 0.0
[sim]
max_time_s = 1.5
"""


def write(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


# ----------------------------------------------------------------------------- the spec
def test_grid_spec_rows_ranges_and_regions():
    sp = S.parse("""
reps = 3
[axes]
policy = "all"
v_max_m_s = {start = 0.1, stop = 1.0, num = 4, scale = "log"}
region = ["hand_fingers", "chest"]
[fixed]
reaction = "avoid"
""")
    df = sp.frame
    assert len(df) == 4 * 4 * 2 * 3
    np.testing.assert_allclose(sorted(df.v_max_m_s.unique()), [0.1, 0.1 * 10 ** (1 / 3), 0.1 * 10 ** (2 / 3), 1.0])
    assert set(df.policy) == {"uniform", "body_parts", "link_velocity", "effective_mass"}
    assert set(df.reaction) == {"avoid"} and sorted(df.rep.unique()) == [0, 1, 2]
    for name in ("hand_fingers", "chest"):  # a region sets k, m_H and both limits together
        r, sel = iso.body_region(name), df[df.region == name]
        assert set(sel.stiffness_n_m) == {r.stiffness_n_m} and set(sel.human_mass_kg) == {r.mass_kg}
        assert set(sel.force_limit_n) == set(sel.region_force_limit_n) == {r.transient_force_limit_n}
    assert not df.duplicated().any()


def test_contact_type_axis_and_a_region_that_allows_only_clamping():
    sp = S.parse("""
[axes]
contact_type = "all"
region = ["hand_fingers"]
""")
    df = sp.frame.set_index("contact_type")
    hand = iso.body_region("hand_fingers")
    assert df.loc["transient", "region_force_limit_n"] == hand.transient_force_limit_n
    assert df.loc["quasi_static", "region_force_limit_n"] == hand.quasi_static_force_n
    face = S.parse('[axes]\nregion = ["face"]\n[fixed]\ncontact_type = "quasi_static"\n').frame
    assert face.region_force_limit_n.tolist() == [iso.body_region("face").quasi_static_force_n]
    with pytest.raises(InputError) as e:  # a transient contact with the face is never allowed
        S.parse('[axes]\nregion = ["face"]\n')
    assert e.value.field == "region"


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_sampled_spec_is_seeded_and_crossed_with_the_lists(method):
    text = f"""
[axes]
policy = ["uniform", "link_velocity"]
v_max_m_s = {{start = 0.2, stop = 1.0}}
stiffness_n_m = {{start = 1e4, stop = 1e5, scale = "log"}}
[sample]
method = "{method}"
n = 16
seed = 7
"""
    a, b = S.parse(text).frame, S.parse(text).frame
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 32
    # every policy sees the same 16 design points (paired comparison)
    pts = {p: g[["v_max_m_s", "stiffness_n_m"]].to_numpy() for p, g in a.groupby("policy")}
    np.testing.assert_array_equal(pts["uniform"], pts["link_velocity"])
    v, k = pts["uniform"].T
    assert v.min() >= 0.2 and v.max() <= 1.0 and k.min() >= 1e4 and k.max() <= 1e5
    # space-filling: each quarter of the (log) range holds a quarter of the points
    np.testing.assert_array_equal(np.histogram(v, bins=4, range=(0.2, 1.0))[0], [4, 4, 4, 4])
    np.testing.assert_array_equal(np.histogram(np.log10(k), bins=4, range=(4, 5))[0], [4, 4, 4, 4])
    other = S.parse(text.replace("seed = 7", "seed = 8")).frame
    assert not np.allclose(other.v_max_m_s, a.v_max_m_s)


@pytest.mark.parametrize("text, field", [
    ("[axes]\nspeed = [0.1]", "axes.speed"),
    ("[axes]\nv_max_m_s = {start = 0.5, stop = 0.1, num = 3}", "v_max_m_s"),
    ("[axes]\nv_max_m_s = {start = 0.1, stop = 0.5, num = 0}", "v_max_m_s.num"),
    ("[axes]\nv_max_m_s = []", "v_max_m_s"),
    ("[axes]\nhuman_mass_kg = [5.6, -1.0]", "human_mass_kg"),
    ("[axes]\nregion = ['hand', 'chest']", "region"),
    ("[axes]\nregion = ['face']", "region"),
    ("[axes]\npolicy = ['fastest']", "policy"),
    ("[axes]\npolicy = {start = 0, stop = 1, num = 2}", "policy"),
    ("[axes]\nv_max_m_s = [1e9]", "v_max_m_s"),
    ("[axes]\nstiffness_n_m = [1e12]", "stiffness_n_m"),
    ("[fixed]\nv_max_m_s = [0.1, 0.2]", "fixed.v_max_m_s"),
    ("[fixed]\nrep = 3", "fixed.rep"),
    ("reps = 0", "reps"),
    ("reps = 1.5", "reps"),
    ("chunk_size = -4", "chunk_size"),
    ("colour = 'red'", "colour"),
    ("[sim]\nmax_time_s = 1e9", "sim.max_time_s"),
    ("[sim]\nsubsteps = 0", "sim.substeps"),
    ("[sim]\nwarp = true", "sim.warp"),
    ("[axes]\nv_max_m_s = {start = 0.1, stop = 1.0}\n[sample]\nn = 0", "sample.n"),
    ("[axes]\nv_max_m_s = {start = 0.1, stop = 1.0}\n[sample]\nn = 8\nmethod = 'grid'", "sample.method"),
    ("[axes]\npolicy = 'all'\n[sample]\nn = 8", "sample"),
    ("[axes]\nv_max_m_s = [0.1, 0.2\n", "spec"),
])
def test_invalid_specs_name_their_field(text, field):
    with pytest.raises(InputError) as e:
        S.parse(text)
    assert e.value.field == field, str(e.value)


def test_toml_syntax_error_gives_its_line():
    with pytest.raises(InputError, match=r"line 3"):
        S.parse('name = "x"\n[axes]\nv_max_m_s = 0.1 0.2\npolicy = "all"\n')


# ----------------------------------------------------------------------------- the commands
def test_tiny_sweep_end_to_end_and_pareto(tmp_path, capsys):
    spec = write(tmp_path, TINY)
    out = tmp_path / "run"
    rc, o, _ = run_cli(capsys, "sweep", spec, "--dry-run", "--out", out)
    assert rc == 0 and "8 rollouts in 3 chunks of 3" in o and not out.exists()
    rc, o, e = run_cli(capsys, "sweep", spec, "--out", out)
    assert rc == 0, e
    rows = pd.read_parquet(out / "rollouts.parquet")
    assert len(rows) == 8 and rows.contact.all() and not rows.nonfinite.any()
    assert (out / "spec.toml").read_text() == TINY
    prov = __import__("json").loads((out / "provenance.json").read_text())
    assert prov["spec_hash"] == S.parse(TINY).hash and prov["rows"] == 8 and prov["backend"] == "mujoco"
    assert {"jax", "mujoco", "numpy"} <= set(prov["versions"]) and prov["device"]["platform"] == "cpu"
    rc, o, e = run_cli(capsys, "pareto", out)
    assert rc == 0, e
    summary = pd.read_csv(out / "pareto" / "summary.csv")
    assert len(summary) == 4 and (out / "pareto" / "front_tasks_per_hour_over_limit_pct.png").stat().st_size > 1000
    for (pol, v), g in rows.groupby(["policy", "v_max_m_s"]):
        s = summary[(summary.policy == pol) & np.isclose(summary.v_max_m_s, v)].iloc[0]
        assert s.tasks_per_hour == pytest.approx(3600 / g.total_time_s.mean(), rel=1e-6)
        assert s.peak_over_limit_max == pytest.approx((g.peak_force_n / g.region_force_limit_n).max(), rel=1e-6)
    front = pd.read_csv(out / "pareto" / "front.csv")
    # the front, by hand: the settings no other beats in tasks per hour without more contacts over the limit
    tph, over = summary.tasks_per_hour.to_numpy(), summary.over_limit_pct.to_numpy()
    beaten = [((tph >= tph[i]) & (over <= over[i]) & ((tph > tph[i]) | (over < over[i]))).any() for i in range(4)]
    want = summary[~np.array(beaten)].sort_values("tasks_per_hour")
    assert len(want) >= 1
    assert front[["policy", "v_max_m_s"]].values.tolist() == want[["policy", "v_max_m_s"]].values.tolist()
    # a different spec in the same directory is refused and nothing there changes
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    rc, _, e = run_cli(capsys, "sweep", write(tmp_path, TINY.replace("reps = 2", "reps = 3"), "b.toml"), "--out", out)
    assert rc == 2 and e.count("\n") == 1 and e.startswith("skinjax: error: --out:")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_resume_after_a_kill_and_shards(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, TINY)
    full = tmp_path / "full"
    assert run_cli(capsys, "sweep", spec, "--out", full)[0] == 0
    ref = pd.read_parquet(full / "rollouts.parquet")

    calls = []
    real = runner.run_frame

    def dies_on_the_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "run_frame", dies_on_the_second)
    killed = tmp_path / "killed"
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", killed)
    assert rc == 130 and "finished results are kept" in e
    assert sorted(p.name for p in (killed / "chunks").iterdir()) == ["00000.parquet"]
    calls.clear()
    monkeypatch.setattr(runner, "run_frame", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    assert run_cli(capsys, "sweep", spec, "--out", killed)[0] == 0
    assert len(calls) == 2  # only the two missing chunks ran
    pd.testing.assert_frame_equal(pd.read_parquet(killed / "rollouts.parquet"), ref)

    sharded = tmp_path / "sharded"
    rc, o, _ = run_cli(capsys, "sweep", spec, "--out", sharded, "--shard", "1/2")
    assert rc == 0 and "1/3 chunks done" in o and not (sharded / "rollouts.parquet").exists()
    assert run_cli(capsys, "sweep", spec, "--out", sharded, "--shard", "0/2")[0] == 0
    pd.testing.assert_frame_equal(pd.read_parquet(sharded / "rollouts.parquet"), ref)
    assert {p.name for p in sharded.glob("provenance*.json")} == {"provenance-shard0of2.json",
                                                                  "provenance-shard1of2.json"}

    # a chunk another version wrote (a result column missing) is refused, nothing is rewritten
    chunk = full / "chunks" / "00000.parquet"
    pd.read_parquet(chunk).drop(columns="n_continued").to_parquet(chunk)
    before = (full / "rollouts.parquet").read_bytes()
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", full)
    assert rc == 2 and e.count("\n") == 1 and e.startswith("skinjax: error: --out:") and "n_continued" in e, e
    assert (full / "rollouts.parquet").read_bytes() == before


@pytest.mark.parametrize("argv, field", [
    (["--shard", "2/2"], "--shard"),
    (["--shard", "a/b"], "--shard"),
    (["--backend", "bullet"], "--backend"),
    (["--chunk-size", "-1"], "--chunk-size"),
    (["--backend", "mujoco", "--workers", "0"], "--workers"),
    (["--backend", "mujoco", "--impl", "warp"], "--impl"),
    (["--backend", "mujoco", "--solver-iterations", "2"], "--solver-iterations"),
    (["--backend", "mjx", "--workers", "2"], "--workers"),
    (["--backend", "mjx", "--impl", "bullet"], "--impl"),
    (["--backend", "mjx", "--ls-iterations", "0"], "--ls-iterations"),
    (["--chunk-size", "0"], "--chunk-size"),  # not the default in disguise
    (["--backend", "mujoco", "--workers", "100000"], "--workers"),  # more than the cores
])
def test_bad_sweep_options_fail_before_anything_runs(tmp_path, capsys, argv, field):
    out = tmp_path / "run"
    rc, _, e = run_cli(capsys, "sweep", write(tmp_path, TINY), "--out", out, *argv)
    assert rc == 2 and e.startswith(f"skinjax: error: {field}:") and e.count("\n") == 1, e
    assert not out.exists()  # every option is checked before anything is written


def test_workers_are_bounded_by_the_cores_this_process_may_use(tmp_path, capsys, monkeypatch):
    from skinjax.backends import mujoco_c

    monkeypatch.setattr(mujoco_c, "usable_cores", lambda: 3)  # the MuJoCo C entry's check_options reads it
    rc, _, e = run_cli(capsys, "sweep", write(tmp_path, TINY), "--dry-run", "--backend", "mujoco", "--workers", "4")
    assert rc == 2 and e == "skinjax: error: --workers: must be at most 3, the cores this process may use (got 4)\n"
    rc, o, e = run_cli(capsys, "sweep", write(tmp_path, TINY), "--dry-run", "--backend", "mujoco", "--workers", "3")
    assert rc == 0 and "8 rollouts" in o, e
    monkeypatch.undo()  # the real one: the affinity mask's cores
    assert 1 <= mujoco_c.usable_cores() <= (__import__("os").cpu_count() or 1)


def test_worker_processes_give_the_same_rows_and_resume_the_same_run(tmp_path, capsys, monkeypatch):
    """``--workers`` changes how a chunk runs, not its rows, so it is not part of the run: a run
    started with one process resumes with two (and with its chunk size, none asked for). Physics
    options (MJX's impl and solver caps) are part of the run."""
    spec = write(tmp_path, TINY.replace("chunk_size = 3\n", ""))
    one, two = tmp_path / "one", tmp_path / "two"
    assert run_cli(capsys, "sweep", spec, "--out", one, "--chunk-size", "8", "--backend", "mujoco")[0] == 0
    real = runner.run_frame
    monkeypatch.setattr(runner, "run_frame", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    assert run_cli(capsys, "sweep", spec, "--out", two, "--chunk-size", "4", "--backend", "mujoco")[0] == 130  # killed
    seen = []
    monkeypatch.setattr(runner, "run_frame", lambda *a, **k: (seen.append((len(a[0]), k.get("options"))),
                                                              real(*a, **k))[1])
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", two, "--backend", "mjx")  # its chunks must not mix
    assert rc == 2 and e.startswith("skinjax: error: --backend:") and "--backend mujoco" in e, e
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", two, "--workers", "2", "--backend", "mujoco")
    assert rc == 0, e
    assert seen == [(4, {"workers": 2, "stepping": "adaptive"})] * 2  # adaptive: the default
    pd.testing.assert_frame_equal(pd.read_parquet(two / "rollouts.parquet"), pd.read_parquet(one / "rollouts.parquet"))
    prov = __import__("json").loads((two / "provenance.json").read_text())
    assert prov["backend_options"] == {"workers": 2, "stepping": "adaptive"} and "--workers=2" in prov["command"]
    assert "--chunk-size 4" in prov["command"]
    # the same spec whose grid is now another run (here: another robot model) is refused before
    # its provenance or anything else in the directory is rewritten
    before = {q: q.read_bytes() for q in two.rglob("*") if q.is_file()}
    _another_model(monkeypatch)
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", two, "--backend", "mujoco")
    assert rc == 2 and e.startswith("skinjax: error: --out:") and "different run" in e, e
    assert {q: q.read_bytes() for q in two.rglob("*") if q.is_file()} == before
    monkeypatch.undo()

    from skinjax import params as P, rollout

    df, cfg = P.grid(policy="uniform", scenario="-x:hand"), rollout.SimConfig()
    # MJX's physics options (``Backend.physics``)
    runner.prepare(df, tmp_path / "a", cfg, 8, {"workers": 4, "slots": 2}, "mjx")  # the run of no physics options
    runner.prepare(df, tmp_path / "a", cfg, 8, backend="mjx")
    for physics in ({"impl": "warp"}, {"solver_iterations": 1}, {"ls_iterations": 4}):
        with pytest.raises(InputError, match="holds a different run"):
            runner.prepare(df, tmp_path / "a", cfg, 8, physics, "mjx")
    # the defaults given explicitly (MJX-JAX, the model's 4 / 8 caps) are the run of none
    runner.prepare(df, tmp_path / "a", cfg, 8, {"impl": "jax", "solver_iterations": 4, "ls_iterations": 8}, "mjx")
    runner.prepare(df, tmp_path / "b", cfg, 8, {"solver_iterations": 1, "ls_iterations": 4}, "mjx")
    runner.prepare(df, tmp_path / "b", cfg, 8, {"ls_iterations": 4, "solver_iterations": 1, "workers": 3}, "mjx")
    # a spec's own chunk size does not override the one a run started with
    spec3, three = write(tmp_path, TINY, "c.toml"), tmp_path / "three"
    monkeypatch.setattr(runner, "run_frame", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    assert run_cli(capsys, "sweep", spec3, "--out", three, "--chunk-size", "4", "--backend", "mujoco")[0] == 130
    seen.clear()
    monkeypatch.setattr(runner, "run_frame", lambda *a, **k: (seen.append(len(a[0])), real(*a, **k))[1])
    assert run_cli(capsys, "sweep", spec3, "--out", three, "--backend", "mujoco")[0] == 0
    assert seen == [4, 4]


@pytest.mark.parametrize("argv, field", [
    (["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "-x:hand", "--max-time", "1e9"],
     "--max-time"),
    (["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "-x:hand", "--reps", "0"], "--reps"),
    (["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "-x:hand", "--seed", "-1"], "--seed"),
    (["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "-x:hand", "--v-max", "1e30"],
     "v_max_m_s"),
    (["simulate", "--policy", "uniform", "--reaction", "stop", "--scenario", "-x:hand", "--human-mass", "1e30"],
     "human_mass_kg"),
    (["reproduce", "--reps", "100000000"], "--reps"),
    (["pareto", "/nonexistent/dir"], "DIR"),
])
def test_numeric_extremes_are_one_error_line(capsys, argv, field):
    rc, _, e = run_cli(capsys, *argv)
    assert rc == 2 and e.startswith(f"skinjax: error: {field}:") and e.count("\n") == 1, e


def test_params_lists_every_column(capsys):
    rc, o, _ = run_cli(capsys, "params")
    assert rc == 0
    from skinjax import params as P

    for c in P.COLUMNS:
        assert c in o
    assert "(0, 3]" in o and "m/s" in o


# ----------------------------------------------------------------------------- Pareto measures
def test_productivity_safety_against_a_direct_computation():
    r = np.random.default_rng(5)
    rows = []
    for pol, v, rep in itertools.product(["uniform", "effective_mass"], [0.25, 0.5], range(6)):
        contact = bool(r.random() < 0.7)
        lim = float(r.choice([280.0, 320.0]))
        peak = float(r.uniform(50, 450)) if contact else 0.0
        rows.append(dict(policy=pol, v_max_m_s=v, rep=rep, contact=contact, peak_force_n=peak,
                         region_force_limit_n=lim, exceeded_limit=peak > lim, total_time_s=float(r.uniform(4, 12)),
                         reacted=bool(r.random() < 0.5), timed_out=False, nonfinite=False))
    df = pd.DataFrame(rows)
    df.loc[[3, 17], ["nonfinite", "total_time_s", "peak_force_n"]] = [True, 1e9, 1e9]
    got = pareto.productivity_safety(df, ["policy", "v_max_m_s"])
    for (pol, v), g in df.groupby(["policy", "v_max_m_s"]):
        s = got[(got.policy == pol) & (got.v_max_m_s == v)].iloc[0]
        ok = g[~g.nonfinite]
        c = ok[ok.contact]
        assert s.n == len(ok) and s.n_nonfinite == int(g.nonfinite.sum())
        assert s.total_time_s == pytest.approx(ok.total_time_s.mean())
        assert s.tasks_per_hour == pytest.approx(3600 / ok.total_time_s.mean())
        assert s.over_limit_pct == pytest.approx(100 * (c.peak_force_n > c.region_force_limit_n).mean())
        ratio = np.sort((c.peak_force_n / c.region_force_limit_n).to_numpy())
        assert s.peak_over_limit_max == pytest.approx(ratio[-1])
        assert s.peak_over_limit_p95 == pytest.approx(np.quantile(ratio, 0.95))
    mask = pareto.front(got, "tasks_per_hour", "over_limit_pct")
    x, y = got.tasks_per_hour.to_numpy(), got.over_limit_pct.to_numpy()
    for i in range(len(got)):  # brute force: i is kept unless another is at least as good in both, better in one
        dom = any((x[j] >= x[i]) and (y[j] <= y[i]) and ((x[j] > x[i]) or (y[j] < y[i])) for j in range(len(got)))
        assert mask[i] == (not dom)


class _InProcessRay:
    """Ray's core API as ``ray_runner`` calls it, each task run at once in this process: the runner's
    own logic (which chunks, their files, the resources asked, the progress) without a cluster,
    whose start-up alone takes most of the real test's 15-40 s (that one is in the slow tier)."""

    class Ref:
        def __init__(self, value):
            self.value = value

    def __init__(self):
        self.up, self.asked, self.tasks = False, [], 0

    def is_initialized(self):
        return self.up

    def init(self, **kw):
        self.up = True

    def shutdown(self):
        self.up = False

    def cluster_resources(self):
        return {"CPU": 2.0}

    def remote(self, **resources):
        self.asked.append(resources)
        ray = self

        class Task:
            def remote(self, *args):
                ray.tasks += 1
                return ray.Ref(task(*args))

        task = None

        def wrap(fn):
            nonlocal task
            task = fn
            return Task()

        return wrap

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return ref.value


def test_ray_runner_runs_the_missing_chunks_as_tasks(tmp_path, capsys, monkeypatch):
    from skinjax.sweeps import ray_runner

    spec = write(tmp_path, TINY)
    one, many = tmp_path / "one", tmp_path / "ray"
    assert run_cli(capsys, "sweep", spec, "--out", one)[0] == 0
    fake = _InProcessRay()
    monkeypatch.setattr(ray_runner, "require_ray", lambda: fake)
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", many, "--ray", "local")
    assert rc == 0, e
    pd.testing.assert_frame_equal(pd.read_parquet(many / "rollouts.parquet"), pd.read_parquet(one / "rollouts.parquet"))
    assert fake.tasks == 3 and fake.asked == [dict(num_gpus=0, num_cpus=1, max_retries=2)] and not fake.up
    (many / "chunks" / "00001.parquet").unlink()  # as if killed before its second chunk was written
    (many / "rollouts.parquet").unlink()
    fake.tasks = 0
    assert run_cli(capsys, "sweep", spec, "--out", many, "--ray", "local")[0] == 0
    assert fake.tasks == 1  # only the missing chunk
    pd.testing.assert_frame_equal(pd.read_parquet(many / "rollouts.parquet"), pd.read_parquet(one / "rollouts.parquet"))


@pytest.mark.slow
def test_ray_runs_the_same_rows_as_one_process(tmp_path, capsys):
    pytest.importorskip("ray", reason="the optional extra skinjax[ray] is not installed")
    spec = write(tmp_path, TINY)
    one, many = tmp_path / "one", tmp_path / "ray"
    assert run_cli(capsys, "sweep", spec, "--out", one)[0] == 0
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", many, "--ray", "local")
    assert rc == 0, e
    pd.testing.assert_frame_equal(pd.read_parquet(many / "rollouts.parquet"), pd.read_parquet(one / "rollouts.parquet"))
    assert sorted(p.name for p in (many / "chunks").iterdir()) == ["00000.parquet", "00001.parquet", "00002.parquet"]


def test_examples_parse():
    from skinjax import _toml
    from skinjax.sweeps import optimize

    for p in sorted(pathlib.Path(__file__).resolve().parents[1].joinpath("examples").glob("*.toml")):
        if "optimize" in _toml.load_path(p, "spec"):  # an optimize spec (docs/method.md §16.2)
            assert optimize.load(str(p)).coverage.n_rows >= 59, p
            continue
        sp = S.load(p)
        assert len(sp.frame) > 0, p


def test_a_changed_model_or_a_damaged_grid_is_another_run(tmp_path, monkeypatch):
    """``prepare`` (nothing simulated) hashes the model: the same grid on another robot model is a
    different run and is refused, as is a grid file that cannot be read."""
    import pytest

    from skinjax import params as P, rollout
    from skinjax.errors import InputError
    from skinjax.sweeps import runner

    df, cfg = P.grid(policy="uniform", scenario="-x:hand"), rollout.SimConfig()
    runner.prepare(df, tmp_path / "a", cfg, 8)
    runner.prepare(df, tmp_path / "a", cfg, 8)  # the same run: accepted
    # a TOML integer for a float field is the float it stands for: the same run
    runner.prepare(df, tmp_path / "i", rollout.SimConfig(servo_kp_1_s=10.0, max_time_s=30.0), 8)
    runner.prepare(df, tmp_path / "i", rollout.SimConfig(servo_kp_1_s=10, max_time_s=30, control_hz=100), 8)
    # a default given explicitly is the same run, and the hash is that of the resolved gain
    runner.prepare(df, tmp_path / "a", rollout.SimConfig(servo_kp_1_s=20.0), 8)
    _another_model(monkeypatch)
    with pytest.raises(InputError, match="holds a different run"):
        runner.prepare(df, tmp_path / "a", cfg, 8)
    monkeypatch.undo()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "grid.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputError, match="cannot read"):
        runner.prepare(df, tmp_path / "b", cfg, 8)


def _another_model(monkeypatch) -> None:
    """Every ``System`` built from now on has another model's digest (``System.digest``: a changed robot
    model is another run)."""
    import dataclasses

    from skinjax import system

    real = system.build
    monkeypatch.setattr(system, "build", lambda *a, **k: dataclasses.replace(real(*a, **k), digest="another-model"))


# ----------------------------------------------------------------------------- damaged runs, huge specs
def fake_run_frame(df, *args, **kwargs):
    """``runner.run_frame`` without physics (``conftest.fake_results``)."""
    from conftest import fake_results

    return fake_results(df)


def files(d):
    return {p: p.read_bytes() for p in pathlib.Path(d).rglob("*") if p.is_file()}


def damage(path, how):
    if how == "garbage":
        path.write_bytes(b"PAR1 this is not a parquet file")
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "other columns":  # another run's chunk: its own columns, the same number of rows
        pd.DataFrame({"policy": ["uniform"] * 3, "speed": [0.1, 0.2, 0.3]}).to_parquet(path)
    elif how == "short":  # this run's columns, the rows of another chunking
        pd.read_parquet(path).iloc[:2].to_parquet(path)


@pytest.mark.parametrize("how, says", [("garbage", "is damaged (ArrowInvalid"), ("empty", "is empty (0 bytes)"),
                                       ("other columns", "lacks columns"), ("short", "holds 2 rows, not chunk 1's 3")])
def test_a_resume_over_a_damaged_chunk_is_refused_and_rewrites_nothing(tmp_path, capsys, monkeypatch, how, says):
    """A garbage, empty or foreign chunk is named with what to do, before the run's provenance (its
    command and wall time), spec or grid is rewritten; deleting it, as told, recomputes it."""
    monkeypatch.setattr(runner, "run_frame", fake_run_frame)
    spec, out = write(tmp_path, TINY), tmp_path / "run"
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0
    prov = __import__("json").loads((out / "provenance.json").read_text())
    assert "command" in prov and "wall_s" in prov
    chunk = out / "chunks" / "00001.parquet"
    good = pd.read_parquet(chunk)
    damage(chunk, how)
    before = files(out)
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", out)
    assert rc == 2 and e.count("\n") == 1 and e.startswith(f"skinjax: error: --out: {chunk} "), e
    assert says in e and "delete it and rerun to recompute it" in e, e
    assert files(out) == before  # provenance.json byte for byte, and everything else
    chunk.unlink()
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0
    pd.testing.assert_frame_equal(pd.read_parquet(chunk), good)


def test_a_resume_by_other_code_is_refused_while_chunks_of_the_old_one_are_there(tmp_path, capsys, monkeypatch):
    """Each chunk records the code that computed its rows: a resume after an edit of the physics code
    is refused (one line, nothing rewritten) until they are gone; then the run recomputes them with
    the new code. A report refuses a run whose chunks two codes computed."""
    import pyarrow.parquet as pq

    monkeypatch.setattr(runner, "run_frame", fake_run_frame)
    spec, out = write(tmp_path, TINY), tmp_path / "run"
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0
    old = runner.code_digest()
    chunks = sorted((out / "chunks").glob("*.parquet"))
    assert len(chunks) > 1 and all(runner.chunk_code(pq.ParquetFile(c)) == old for c in chunks)
    before = files(out)
    monkeypatch.setattr(runner, "code_digest", lambda: "edited-physics")
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", out)
    assert rc == 2 and e.count("\n") == 1 and e.startswith(f"skinjax: error: --out: {chunks[0]} "), e
    assert f"computed by other skinjax code (code digest {old}, this code edited-physics)" in e, e
    assert files(out) == before
    kept = chunks[0].read_bytes()
    for c in chunks:
        c.unlink()
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0
    assert all(runner.chunk_code(pq.ParquetFile(c)) == "edited-physics" for c in chunks)
    assert run_cli(capsys, "sweep", spec, "--out", out)[0] == 0  # the same code again: resumed
    chunks[0].write_bytes(kept)  # one chunk of the old code among the new code's
    rc, _, e = run_cli(capsys, "pareto", out)
    assert rc == 2 and e.count("\n") == 1 and "were computed by different skinjax code" in e, e


def test_the_code_digest_covers_the_physics_and_leaves_out_the_readers(tmp_path, monkeypatch):
    import shutil

    pkg = pathlib.Path(runner.__file__).resolve().parents[1]
    copy = tmp_path / "skinjax"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__"))
    fake = copy / "sweeps" / "runner.py"

    def digest():
        monkeypatch.setattr(runner, "__file__", str(fake))
        return runner.code_digest.__wrapped__()

    d0 = digest()
    assert d0 == runner.code_digest()  # a copy of the same sources: the same digest
    (copy / "sweeps" / "pareto.py").write_text((copy / "sweeps" / "pareto.py").read_text() + "\n# a reader\n")
    assert digest() == d0
    (copy / "rollout" / "contact.py").write_text((copy / "rollout" / "contact.py").read_text() + "\n# physics\n")
    assert digest() != d0
    assert all((pkg / r).is_file() for r in runner.READERS)  # every reader named is a module


def _peak_of(fn):
    """(result or InputError, seconds, tracemalloc peak bytes, peak-RSS growth bytes) of ``fn()``."""
    import resource
    import time
    import tracemalloc

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    t = time.perf_counter()
    try:
        out = fn()
    finally:
        dt = time.perf_counter() - t
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return out, dt, peak, (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) * 1024


GRID_40M = """
name = "grid40m"
[axes]
policy = "all"
v_max_m_s = {start = 0.1, stop = 1.0, num = 100}
human_mass_kg = {start = 1, stop = 20, num = 100}
stiffness_n_m = {start = 1e4, stop = 1e5, num = 1000, scale = "log"}
"""
SOBOL_40M = """
name = "sobol40m"
[axes]
v_max_m_s = {start = 0.1, stop = 1.0}
level0 = {start = 0.02, stop = 0.1}
[sample]
n = 40_000_000
"""
GRID_8M = """
name = "grid8m"
[axes]
policy = "all"
reaction = "all"
scenario = "all"
region = ["hand_fingers", "lower_arm_wrist"]
v_max_m_s = {start = 0.1, stop = 1.0, num = 100}
level1 = {start = 0.3, stop = 0.6, num = 370}
"""


@pytest.mark.parametrize("text, rows, field", [(GRID_40M, 40_000_000, "axes"), (SOBOL_40M, 40_000_000, "sample.n"),
                                               (GRID_8M, 7_992_000, None)])
def test_a_dry_run_counts_a_huge_sweep_without_building_it(tmp_path, capsys, text, rows, field):
    """The rows are counted from the axes' sizes and the values checked on a bounded probe, so a
    dry run of 40 M rows takes no more memory than one of 8: it reports the count, the time and the
    memory a run would take, then refuses what is over the row limit (one line, nothing written)."""
    warm = write(tmp_path, "[axes]\nv_max_m_s = {start = 0.1, stop = 1.0}\n[sample]\nn = 4\n", "warm.toml")
    run_cli(capsys, "sweep", warm, "--dry-run", "--out", tmp_path / "warm")  # imports (scipy's qmc), the model
    spec, out = write(tmp_path, text), tmp_path / "run"
    rc, dt, peak, rss = _peak_of(lambda: cli.main(["sweep", str(spec), "--dry-run", "--out", str(out)]))
    o, e = capsys.readouterr()
    # measured: 0.08 s, 0.3 MB traced, < 1 MB of peak RSS each (built, 8 M rows took 6 GB)
    assert dt < 5 and peak < 50e6 and rss < 200e6, (dt, peak, rss)
    assert f"{rows} rollouts in" in o and "estimated" in o and "a run holds about" in o, o
    if field is None:
        assert rc == 0 and e == "" and rows <= S.MAX_ROWS
    else:
        assert rc == 2 and e.startswith(f"skinjax: error: {field}: {rows} rows is more than the {S.MAX_ROWS}"), e
        assert e.count("\n") == 1
    assert not out.exists()


def test_a_huge_range_num_is_refused_before_anything_is_allocated(tmp_path, capsys):
    spec = write(tmp_path, "[axes]\nv_max_m_s = {start = 0.1, stop = 1.0, num = 1_000_000_000}\n")
    rc, dt, peak, _ = _peak_of(lambda: cli.main(["sweep", str(spec), "--dry-run"]))
    e = capsys.readouterr().err
    assert rc == 2 and e.count("\n") == 1
    assert e.startswith("skinjax: error: v_max_m_s.num: 1000000000 values is more than"), e
    assert dt < 5 and peak < 20e6, (dt, peak)
    with pytest.raises(InputError, match="more than"):
        S.parse("[axes]\nv_max_m_s = {start = 0.1, stop = 1.0, num = 100_000_000}\n")


def test_a_dry_run_probe_finds_what_the_whole_frame_would_refuse():
    """Over ``PROBE_ROWS`` rows a dry run validates a probe, not every row; it still finds the
    constraints between columns (a region's contact type, a clamp's scenario, ordered thresholds)."""
    big = "v_max_m_s = {start = 0.1, stop = 1.0, num = 1000}\nhuman_mass_kg = {start = 1, stop = 20, num = 100}\n"
    for extra, field in [('region = ["hand_fingers", "face"]', "region"),
                         ('scenario = ["+y:hand", "none"]\ncontact_type = "all"', "contact_type"),
                         ("level0 = {start = 0.05, stop = 0.5, num = 5}\nlevel1 = {start = 0.3, stop = 0.6, num = 5}",
                          "level_fractions"),
                         ("pad_stiffness_n_m = [1e4, 1e12]", "pad_stiffness_n_m")]:
        plan = S.parse_plan("[axes]\n" + big + extra)
        assert plan.n_rows > S.PROBE_ROWS
        with pytest.raises(InputError) as e:
            S.check(plan)
        assert e.value.field == field, str(e.value)
    ok = S.parse_plan('[axes]\n' + big + 'region = ["hand_fingers", "chest"]')
    assert "probe rows" in S.check(ok)


@pytest.mark.parametrize("name", ["speed_region", "sampled_gpu_74k"])
def test_the_frame_built_from_the_axes_is_the_committed_runs(name):
    """The frame is made column by column from the axes' values; the committed runs' grids (made
    row by row by an earlier version) are reproduced exactly, so their hashes and resumes hold."""
    root = pathlib.Path(__file__).resolve().parents[1] / "results" / "sweeps" / name
    sp = S.load(root / "spec.toml")
    grid = pd.read_parquet(root / "grid.parquet")
    pd.testing.assert_frame_equal(sp.frame, grid[[c for c in grid.columns if c not in runner.GRID_ONLY]])
    assert len(sp.frame) == sp.plan.n_rows


def test_a_dry_run_notes_rows_whose_task_outlasts_the_time_limit(tmp_path, capsys):
    """v_max 0.05 .. 0.5 m/s in 10 steps: the two slowest (0.05, 0.1) need over 20 s undisturbed
    (2.05 m / v + 1.5 s), the others not; with [sim] max_time_s = 60 none does."""
    text = ('name = "slow"\n[axes]\nv_max_m_s = {start = 0.05, stop = 0.5, num = 10}\n'
            '[fixed]\npolicy = "uniform"\nreaction = "stop"\nscenario = "-x:hand"\n')
    p = tmp_path / "slow.toml"
    p.write_text(text)
    note = sweep.slow_rows_note(S.load_plan(str(p)))
    assert note.startswith("note: about 20 % of the rows (v_max below 0.111 m/s)")
    sweep.run(str(p), out=str(tmp_path / "r"), dry_run=True)
    assert "need longer than the 20 s limit" in capsys.readouterr().out
    p.write_text(text + "[sim]\nmax_time_s = 60.0\n")
    assert sweep.slow_rows_note(S.load_plan(str(p))) is None
