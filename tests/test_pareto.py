import itertools

import numpy as np
import pandas as pd
import pytest

from skinjax.sweeps import pareto

SUMMARY_COLUMNS = ["policy", "reaction", "total_time_s", "peak_force_max_n", "peak_force_mean_n", "exceeded_pct",
                   "reacted_pct", "n", "n_nonfinite"]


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


def sweep_rows():
    """3 policies x 2 reactions x 5 reps; flagged (non-finite) rows carry huge values that would
    show if they were averaged in. Every setting keeps at least one finite rollout."""
    r = np.random.default_rng(3)
    rows = []
    for pol, rea in itertools.product(["uniform", "body_parts", "effective_mass"], ["stop", "avoid"]):
        for rep in range(5):
            rows.append({"policy": pol, "reaction": rea, "rep": rep, "total_time_s": float(r.uniform(4, 9)),
                         "peak_force_n": float(r.choice([0.0, r.uniform(50, 400)])),
                         "exceeded_limit": bool(r.random() < 0.4), "reacted": bool(r.random() < 0.6),
                         "nonfinite": False})
    df = pd.DataFrame(rows)
    flagged = [1, 7, 8, 22, 29]  # uniform/stop once, uniform/avoid twice, effective_mass/stop and /avoid once
    cols = ["nonfinite", "total_time_s", "peak_force_n", "exceeded_limit", "reacted"]
    df.loc[flagged, cols] = [True, 1e6, 1e9, True, True]
    return df.sample(frac=1.0, random_state=0).reset_index(drop=True)  # settings interleaved


def independent_summary(rows, by):
    out = []
    keys = list(dict.fromkeys(map(tuple, rows[by].itertuples(index=False))))  # first appearance
    for key in keys:
        sel = np.all([rows[b] == v for b, v in zip(by, key)], axis=0)
        g = rows[sel]
        ok = g[~g["nonfinite"]]
        t, f = ok["total_time_s"].to_list(), ok["peak_force_n"].to_list()
        out.append(dict(zip(by, key), total_time_s=sum(t) / len(t), peak_force_max_n=max(f),
                        peak_force_mean_n=sum(f) / len(f),
                        exceeded_pct=100.0 * sum(map(bool, ok["exceeded_limit"])) / len(ok),
                        reacted_pct=100.0 * sum(map(bool, ok["reacted"])) / len(ok),
                        n=len(ok), n_nonfinite=int(g["nonfinite"].sum())))
    return pd.DataFrame(out)


def test_summary_whole_frame():
    rows = sweep_rows()
    by = ["policy", "reaction"]
    got = pareto.summarize(rows, by)
    assert list(got.columns) == SUMMARY_COLUMNS
    expected = independent_summary(rows, by)
    assert len(got) == 6 and expected["n_nonfinite"].tolist() != [0] * 6
    got = got.sort_values(by).reset_index(drop=True)
    expected = expected.sort_values(by).reset_index(drop=True)
    for col in SUMMARY_COLUMNS:
        if col in by:
            assert got[col].tolist() == expected[col].tolist()
        else:
            np.testing.assert_allclose(got[col].to_numpy(float), expected[col].to_numpy(float), rtol=1e-12, err_msg=col)


def test_summary_one_column_grouping_and_front():
    rows = pd.DataFrame({
        "policy": ["a", "a", "b", "b", "c"], "total_time_s": [5.0, 7.0, 9.0, np.nan, 6.0],
        "peak_force_n": [200.0, 100.0, 50.0, np.nan, 300.0], "exceeded_limit": [False, False, False, False, True],
        "reacted": [True, False, True, False, False], "nonfinite": [False, False, False, True, False],
    })
    s = pareto.summarize(rows, ["policy"])
    expected = pd.DataFrame({
        "policy": ["a", "b", "c"], "total_time_s": [6.0, 9.0, 6.0], "peak_force_max_n": [200.0, 50.0, 300.0],
        "peak_force_mean_n": [150.0, 50.0, 300.0], "exceeded_pct": [0.0, 0.0, 100.0], "reacted_pct": [50.0, 100.0, 0.0],
        "n": [2, 1, 1], "n_nonfinite": [0.0, 1.0, 0.0],
    })
    pd.testing.assert_frame_equal(s.reset_index(drop=True), expected, check_dtype=False)
    front = pareto.pareto_front(s)
    assert front["policy"].tolist() == ["a", "b"]  # c is no faster than a and harder
    pd.testing.assert_frame_equal(front, s.iloc[[0, 1]].reset_index(drop=True))


def test_pareto_front_of_a_summary_matches_brute_force():
    s = pareto.summarize(sweep_rows(), ["policy", "reaction"])
    costs = s[["total_time_s", "peak_force_max_n"]].to_numpy()
    front = pareto.pareto_front(s)
    expected = s[brute_force_front(costs)].sort_values("total_time_s").reset_index(drop=True)
    pd.testing.assert_frame_equal(front, expected)
    assert front["total_time_s"].is_monotonic_increasing


def test_summary_keeps_a_setting_with_only_nonfinite_rollouts():
    rows = pd.DataFrame({"policy": ["a", "b"], "total_time_s": [5.0, np.nan], "peak_force_n": [100.0, np.nan],
                         "exceeded_limit": [False, False], "reacted": [True, False], "nonfinite": [False, True]})
    s = pareto.summarize(rows, ["policy"]).set_index("policy")
    assert s.loc["b", "n"] == 0 and s.loc["b", "n_nonfinite"] == 1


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
