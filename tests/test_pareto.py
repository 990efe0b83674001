
import numpy as np
import pandas as pd
import pytest

from skinjax.sweeps import pareto


def test_pareto_mask_known_front():
    costs = np.array([[1, 5], [2, 3], [3, 4], [4, 1], [2, 3], [5, 5]])
    # [3,4] is dominated by [2,3]; [5,5] by everything; equal rows are both kept
    assert pareto.pareto_mask(costs).tolist() == [True, True, False, True, True, False]


def brute_force_front(c):
    """O(n^2) in plain Python: row i is kept unless some row j is <= in every cost and < in one."""
    rows = [tuple(map(float, x)) for x in c]
    return np.array([not any(all(b <= a for a, b in zip(ri, rj)) and any(b < a for a, b in zip(ri, rj)) for rj in rows)
                     for ri in rows], bool)


@pytest.mark.parametrize("n, k, levels", [(1, 2, 3), (2, 2, 1), (12, 2, 3), (40, 2, 4), (40, 3, 3), (60, 3, 6),
                                          (25, 1, 4), (30, 4, 2)])
def test_pareto_mask_matches_brute_force(n, k, levels):
    """Random small-integer costs, so ties in one cost and whole duplicate rows are common."""
    r = np.random.default_rng(100 * n + k)
    for _ in range(20):
        c = r.integers(0, levels, (n, k)).astype(float)
        if n > 3:
            c[-1] = c[0]  # at least one duplicated row
        got = pareto.pareto_mask(c)
        np.testing.assert_array_equal(got, brute_force_front(c))
        # duplicates share their fate
        same = np.all(c[:, None, :] == c[None, :, :], axis=-1)
        assert np.all(got[:, None] == got[None, :], where=same)


def quadratic_front(summary, x, y):
    """The front as it was computed before (every setting compared with every other), as reference."""
    costs = np.stack([summary[m].to_numpy(float) * (-1.0 if pareto.MEASURES[m][1] else 1.0) for m in (x, y)], axis=1)
    ok = np.all(np.isfinite(costs), axis=1)
    mask = np.zeros(len(summary), bool)
    mask[ok] = brute_force_front(costs[ok])
    return mask


@pytest.mark.parametrize("n", [1, 2, 7, 50, 400])
def test_front_equals_the_quadratic_one_with_ties_nan_and_one_setting(n):
    r = np.random.default_rng(n)
    for _ in range(10):
        s = pd.DataFrame({"tasks_per_hour": r.integers(0, 6, n).astype(float),
                          "over_limit_pct": r.integers(0, 4, n) * 12.5})
        if n > 2:
            s.loc[r.choice(n, max(1, n // 7), replace=False), "over_limit_pct"] = np.nan  # no contact
            s.loc[r.choice(n, 1), "tasks_per_hour"] = np.nan  # every rollout non-finite
        np.testing.assert_array_equal(pareto.front(s, "tasks_per_hour", "over_limit_pct"),
                                      quadratic_front(s, "tasks_per_hour", "over_limit_pct"))


def test_pareto_mask_of_nonfinite_rows_and_empty_input():
    assert pareto.pareto_mask(np.zeros((0, 2))).tolist() == []
    assert pareto.pareto_mask(np.array([[np.nan, 1.0], [2.0, 2.0], [np.inf, 0.0]])).tolist() == [False, True, False]


def reference_productivity_safety(rows, by):
    """The per-setting statistics as computed before the chunked reducer: a pandas group-by with a
    Python quantile per group (kept here as the reference the vectorised one must equal)."""
    good = rows[~rows["nonfinite"].astype(bool)].copy()
    lim = good["region_force_limit_n"].where(good["region_force_limit_n"] > 0)
    good["_ratio"] = (good["peak_force_n"] / lim).where(good["contact"].astype(bool))
    good["_over"] = (good["exceeded_limit"].astype(bool) & good["contact"].astype(bool)).astype(float)
    good["_contact"] = good["contact"].astype(bool)
    g = good.groupby(by, sort=True, dropna=False)
    out = g.agg(total_time_s=("total_time_s", "mean"), total_time_std_s=("total_time_s", "std"),
                n=("total_time_s", "size"), contacts=("_contact", "sum"),
                over=("_over", "sum"), peak_over_limit_p95=("_ratio", lambda s: s.quantile(0.95)),
                peak_over_limit_max=("_ratio", "max"), peak_force_max_n=("peak_force_n", "max"),
                reacted_pct=("reacted", lambda s: 100 * s.astype(bool).mean()),
                timed_out=("timed_out", "sum")).reset_index()
    out["tasks_per_hour"] = 3600.0 / out["total_time_s"]
    out["over_limit_pct"] = 100.0 * out["over"] / out["contacts"].where(out["contacts"] > 0)
    out["over_limit_bound_pct"] = 100.0 * pareto.over_limit_bound(out["over"].to_numpy(), out["contacts"].to_numpy())
    out["tasks_per_hour_lo"], out["tasks_per_hour_hi"] = pareto.tasks_per_hour_interval(
        out["total_time_s"], out["total_time_std_s"], out["n"])
    flagged = rows[rows["nonfinite"].astype(bool)].groupby(by, dropna=False).size().rename("n_nonfinite")
    out = out.merge(flagged.reset_index(), on=by, how="outer").fillna(
        {"n_nonfinite": 0, "n": 0, "contacts": 0, "over": 0, "timed_out": 0})
    return out[by + pareto.SUMMARY].astype({"n": int, "n_nonfinite": int, "contacts": int, "over": int,
                                            "timed_out": int})


def random_rows(n, seed):
    """Rows of 3 policies x 4 speeds x 2 regions, shuffled (settings interleaved across chunks):
    contacts and misses, limits, non-finite rollouts (huge values that would show if averaged in),
    a setting whose every rollout is non-finite, and one with a single rollout."""
    r = np.random.default_rng(seed)
    df = pd.DataFrame({"policy": r.choice(["uniform", "body_parts", "effective_mass"], n),
                       "v_max_m_s": r.choice([0.25, 0.5, 1.0, 2.0], n), "region": r.choice(["hand", "chest"], n)})
    df["contact"] = r.random(n) < 0.7
    df["region_force_limit_n"] = r.choice([140.0, 280.0], n)
    df["peak_force_n"] = np.where(df["contact"], r.uniform(20, 400, n), 0.0)
    df["exceeded_limit"] = df["peak_force_n"] > df["region_force_limit_n"]
    df["total_time_s"] = r.uniform(4, 20, n)
    df["reacted"], df["timed_out"] = r.random(n) < 0.5, r.random(n) < 0.05
    df["nonfinite"] = r.random(n) < 0.03
    bad = (df["policy"] == "uniform") & (df["v_max_m_s"] == 2.0) & (df["region"] == "chest")
    df.loc[bad, "nonfinite"] = True
    df.loc[df["nonfinite"], ["total_time_s", "peak_force_n"]] = [1e9, 1e9]
    one = pd.DataFrame([{**df.iloc[0].to_dict(), "policy": "lone", "nonfinite": False, "total_time_s": 7.0}])
    return pd.concat([df, one], ignore_index=True).sample(frac=1.0, random_state=seed).reset_index(drop=True)


@pytest.mark.parametrize("chunk", [None, 1, 97, 1000])
def test_productivity_safety_chunked_equals_the_reference(chunk):
    rows = random_rows(3000, 7)
    by = ["policy", "v_max_m_s", "region"]
    want = reference_productivity_safety(rows, by)
    frames = rows if chunk is None else (rows.iloc[i:i + chunk] for i in range(0, len(rows), chunk))
    got = pareto.productivity_safety(frames, by)
    assert len(got) == 3 * 4 * 2 + 1 and (got["n_nonfinite"] > 0).any() and (got["n"] == 0).sum() == 1
    pd.testing.assert_frame_equal(got.reset_index(drop=True), want.reset_index(drop=True), check_dtype=False,
                                  rtol=1e-10)


def test_answer_per_condition_and_the_contacts_it_rests_on(tmp_path):
    rows = random_rows(3000, 3)
    rows["exceeded_limit"] &= rows["v_max_m_s"] >= 1.0  # the slow settings stay under the limit
    s = pareto.productivity_safety(rows, ["policy", "v_max_m_s", "region"])
    ans = pareto.answer(s, ["region"])
    assert ans["region"].tolist() == ["chest", "hand"]
    for r in ans.itertuples():
        safe = s[(s.region == r.region) & (s.over == 0) & (s.n > 0)]
        best = safe.loc[safe.tasks_per_hour.idxmax()]
        assert (r.best_policy, r.best_v_max_m_s, r.best_contacts) == (best.policy, best.v_max_m_s, best.contacts)
        uni = safe[safe.policy == "uniform"]
        assert r.uniform_tasks_per_hour == uni.tasks_per_hour.max()
    md = pareto.answer_markdown(tmp_path, ans, len(rows), "tasks_per_hour", "over_limit_pct")
    n = int(ans["best_contacts"].iloc[0])
    assert f"region = chest: the choice rests on {n} contacts" in md
    assert f"{100 * (1 - 0.05 ** (1 / n)):.3g} %" in md


# ----------------------------------------------------------------------------- `skinjax pareto` on a run directory
RUN = """
name = "p"
reps = 2
[axes]
policy = ["uniform", "effective_mass"]
v_max_m_s = [0.4, 0.8]
[fixed]
scenario = "+y:hand"
"""  # 8 rows: chunks of 3, 3 and 2


def fake_rows(df):
    """Result rows without physics (``conftest.fake_results``), every one a contact whose peak
    force grows with speed."""
    from conftest import fake_results

    rows = fake_results(df)
    rows["contact"] = True
    rows["peak_force_n"] = 300 * rows["v_max_m_s"].to_numpy()
    return rows


def fake_run(tmp_path, chunk=3, edit=None):
    """A sweep directory as `skinjax sweep` leaves it (spec, grid, chunks), written directly;
    ``edit(rows)`` changes the result rows first."""
    from skinjax.sweeps import spec as S

    frame = S.parse(RUN).frame
    out = tmp_path / "run"
    (out / "chunks").mkdir(parents=True)
    (out / "spec.toml").write_text(RUN)
    frame.assign(grid_hash="0", chunk_size=chunk, backend="mujoco").to_parquet(out / "grid.parquet", index=False)
    rows = fake_rows(frame)
    if edit is not None:
        edit(rows)
    for c in range(-(-len(frame) // chunk)):
        rows.iloc[c * chunk:(c + 1) * chunk].to_parquet(out / "chunks" / f"{c:05d}.parquet", index=False)
    return out, rows


def pareto_cli(capsys, *argv):
    from skinjax import cli

    rc = cli.main(["pareto", *map(str, argv)])
    o = capsys.readouterr()
    return rc, o.out, o.err


def refused(rc, err, *says):
    assert rc == 2 and err.count("\n") == 1 and err.startswith("skinjax: error: DIR: "), err
    for s in says:
        assert s in err, err


def test_pareto_of_a_whole_run(tmp_path, capsys):
    out, rows = fake_run(tmp_path)
    rc, o, e = pareto_cli(capsys, out)
    assert rc == 0 and "partial" not in o, e
    summary = pd.read_csv(out / "pareto" / "summary.csv")
    assert summary["n"].sum() == 8 and summary["tasks_per_hour"].notna().all()
    assert "Partial" not in (out / "pareto" / "answer.md").read_text()


def test_pareto_of_a_run_with_a_setting_whose_every_rollout_is_nonfinite(tmp_path, capsys):
    def blow_up(rows):
        bad = (rows["policy"] == "effective_mass") & (rows["v_max_m_s"] == 0.8)
        rows.loc[bad, ["total_time_s", "peak_force_n"]] = np.nan
        rows.loc[bad, "nonfinite"] = True

    out, _ = fake_run(tmp_path, edit=blow_up)
    rc, o, e = pareto_cli(capsys, out)
    assert rc == 0, e
    s = pd.read_csv(out / "pareto" / "summary.csv").set_index(["policy", "v_max_m_s"])
    bad = s.loc[("effective_mass", 0.8)]
    assert bad["n"] == 0 and bad["n_nonfinite"] == 2 and bad["contacts"] == 0 and np.isnan(bad["tasks_per_hour"])
    assert (s.drop(index=[("effective_mass", 0.8)])["n"] == 2).all()
    front = pd.read_csv(out / "pareto" / "front.csv")
    assert not ((front["policy"] == "effective_mass") & (front["v_max_m_s"] == 0.8)).any()


def test_pareto_of_a_run_where_no_setting_is_safe_says_so(tmp_path, capsys):
    def all_over(rows):
        rows["exceeded_limit"] = True

    out, _ = fake_run(tmp_path, edit=all_over)
    rc, o, e = pareto_cli(capsys, out)
    assert rc == 0, e
    assert "No setting kept every contact under its limit" in (out / "pareto" / "answer.md").read_text()


def test_an_export_refused_after_the_analysis_writes_nothing(tmp_path, capsys):
    """No safe setting to export is only known once the run is analysed: still refused before any
    file is written (pareto.analyse, then setting.export's checks, then pareto.write)."""
    def all_over(rows):
        rows["exceeded_limit"] = True

    out, _ = fake_run(tmp_path, edit=all_over)
    rc, o, e = pareto_cli(capsys, out, "--export", tmp_path / "s.toml")
    assert rc == 2 and e.startswith("skinjax: error: --export: no setting is safe") and e.count("\n") == 1, e
    assert not (out / "pareto").exists() and not (tmp_path / "s.toml").exists()


def test_pareto_refuses_a_garbage_grid(tmp_path, capsys):
    out, _ = fake_run(tmp_path)
    (out / "grid.parquet").write_bytes(b"garbage, not parquet")
    refused(*pareto_cli(capsys, out)[::2], f"cannot read {out / 'grid.parquet'} (ArrowInvalid", "rewrite it")
    assert not (out / "pareto").exists()


@pytest.mark.parametrize("how, says", [
    ("another run's", ["00001.parquet lacks columns ['policy']", "delete it and rerun to recompute it"]),
    ("no total_time_s", ["00001.parquet lacks columns ['total_time_s']"]),
    ("none has total_time_s", ["00000.parquet lacks columns ['total_time_s']"]),
    ("garbage", ["00001.parquet is damaged (ArrowInvalid"]),
    ("empty", ["00001.parquet is empty (0 bytes)"]),
    ("stray", ["00007.parquet is not one of this run's 3 chunks"]),
    ("older", ["00000.parquet and", "00001.parquet have different columns (['n_continued'] in one only"]),
])
def test_pareto_refuses_chunks_of_another_schema_or_damaged(tmp_path, capsys, how, says):
    """A chunk whose columns differ (another run's, one without total_time_s) would be concatenated
    into NaN (productivity NaN, counts cast from NaN): it is named instead, and nothing written."""
    out, rows = fake_run(tmp_path)
    chunk = out / "chunks" / "00001.parquet"
    if how == "another run's":
        rows.iloc[3:6].rename(columns={"policy": "threshold_policy"}).to_parquet(chunk)
    elif how == "no total_time_s":
        rows.iloc[3:6].drop(columns="total_time_s").to_parquet(chunk)
    elif how == "none has total_time_s":
        for c, p in enumerate(sorted((out / "chunks").iterdir())):
            rows.iloc[3 * c:3 * c + 3].drop(columns="total_time_s").to_parquet(p)
    elif how == "garbage":
        chunk.write_bytes(b"PAR1 garbage")
    elif how == "empty":
        chunk.write_bytes(b"")
    elif how == "stray":
        rows.iloc[:3].to_parquet(out / "chunks" / "00007.parquet")
    elif how == "older":  # a result column pareto does not read, but the other chunks have
        rows.iloc[3:6].drop(columns="n_continued").to_parquet(chunk)
    refused(*pareto_cli(capsys, out)[::2], *says)
    assert not (out / "pareto").exists()


def test_pareto_of_an_unfinished_run_only_when_asked_and_says_how_partial(tmp_path, capsys):
    out, rows = fake_run(tmp_path)
    (out / "chunks" / "00001.parquet").unlink()  # a shard still running, or a killed run
    refused(*pareto_cli(capsys, out)[::2], "is unfinished (2/3 chunks, 5/8 rows done; missing chunks 00001)",
            "--partial")
    assert not (out / "pareto").exists()
    rc, o, e = pareto_cli(capsys, out, "--partial")
    assert rc == 0 and "partial: 2/3 chunks, 5/8 rows done" in o, (o, e)
    assert pd.read_csv(out / "pareto" / "summary.csv")["n"].sum() == 5
    assert "**Partial run**: 2/3 chunks, 5/8 rows done" in (out / "pareto" / "answer.md").read_text()


def test_the_grids_varying_columns_are_the_frames(tmp_path):
    """Read from the grid a column at a time (arrow), the same columns as from the rows (pandas),
    with a NaN-default column (a part's own limit) held and a region varying."""
    from skinjax.sweeps import spec as S

    frame = S.parse('[axes]\npolicy = ["uniform", "effective_mass"]\nregion = ["hand_fingers", "chest"]\n'
                    'v_max_m_s = [0.5, 1.0]\n[fixed]\nscenario = "+y:hand"\n').frame
    frame["upper_arm_force_limit_n"] = np.nan  # held at NaN: one value, not varying
    frame.loc[::2, "lower_arm_force_limit_n"] = 140.0  # NaN and a number: two values
    frame.to_parquet(tmp_path / "grid.parquet")
    got = pareto.grid_setting_columns(tmp_path / "grid.parquet")
    assert got == pareto.setting_columns(frame) == ["policy", "v_max_m_s", "lower_arm_force_limit_n", "region"]
