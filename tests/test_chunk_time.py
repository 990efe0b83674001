"""Where a sweep chunk's time goes (issue 43): each chunk's split (compile, device, host: setup,
record transfer, result frame, parquet write) in the sweep's provenance as chunks finish; the last,
shorter chunk of an MJX run padded to the first's shapes (one compile per process, no row changed);
the persistent compilation cache hit by a second process (docs/method.md §12.1)."""
from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from skinjax import backends, cli, params as P, rollout
from skinjax.backends import mjx
from skinjax.errors import InputError
from skinjax.sweeps import runner

ROOT = pathlib.Path(__file__).resolve().parents[1]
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
SPLIT = {"chunk", "rows", "invocation", "compile_s", "compiles", "cache_hits", "device_s", "setup_s", "transfer_s",
         "backend_s", "frame_s", "host_s", "write_s", "wall_s"}


def test_a_sweeps_provenance_records_each_chunks_split_and_keeps_a_resumes(tmp_path, capsys):
    """MuJoCo C cannot split its wall: its chunks record the wall, the frame and the write, None for
    compile/device/host; a resume appends its chunks to those of before."""
    spec = tmp_path / "spec.toml"
    spec.write_text(TINY)
    out = tmp_path / "run"
    assert cli.main(["sweep", str(spec), "--out", str(out)]) == 0
    prov = json.loads((out / "provenance.json").read_text())
    chunks = prov["chunks"]
    assert [c["chunk"] for c in chunks] == [0, 1, 2] and [c["rows"] for c in chunks] == [3, 3, 2]
    for c in chunks:
        assert set(c) == SPLIT and c["invocation"] == 0
        assert c["compile_s"] is None and c["device_s"] is None and c["host_s"] is None
        assert 0 < c["backend_s"] <= c["wall_s"] and c["write_s"] > 0 and c["frame_s"] >= 0
    (out / "chunks" / "00001.parquet").unlink()
    (out / "rollouts.parquet").unlink()
    assert cli.main(["sweep", str(spec), "--out", str(out)]) == 0
    chunks = json.loads((out / "provenance.json").read_text())["chunks"]
    assert [(c["chunk"], c["invocation"]) for c in chunks] == [(0, 0), (1, 0), (2, 0), (1, 1)]
    capsys.readouterr()


def test_the_c_backends_chunked_rows_are_those_of_one_run():
    """The chunk loop's rows (with its shape sizing and timing) bit for bit those of the whole frame
    run at once: a chunk's sizing never changes a row."""
    df = P.grid(policy=["uniform", "effective_mass"], reaction=["stop", "avoid"], scenario="+y:hand",
                trigger_progress=0.2)
    cfg = rollout.SimConfig(max_time_s=1.0)
    whole = runner.run_frame(df, cfg, "mujoco")
    t = {}
    parts = [runner.run_frame(df.iloc[i:i + 3], cfg, "mujoco", shape_rows=3, timing=t) for i in range(0, len(df), 3)]
    pd.testing.assert_frame_equal(pd.concat(parts, ignore_index=True), whole, check_exact=True)
    assert t["compile_s"] is None and t["backend_s"] > 0


def test_a_short_mjx_chunk_runs_the_full_chunks_slots_and_table(monkeypatch):
    """The last chunk of 3 rows in a run of 8-row chunks: the 8-row chunk's slots (2 against 1) and a table of 8
    rows (MjxOptions.table_rows), so its compiled shapes are the first chunk's."""
    seen = []

    class Stop(Exception):
        pass

    def capture(params, cfg, backend=None, **opts):
        seen.append((opts["slots"], opts.get("table_rows")))
        raise Stop

    monkeypatch.setattr(backends, "run", capture)
    monkeypatch.setattr(backends, "jax_device_count", lambda: 1, raising=False)
    monkeypatch.setattr(runner, "jax_device_count", lambda: 1, raising=False)
    for rows, shape_rows in ((3, None), (3, 3), (8, None), (3, 8)):
        with pytest.raises(Stop):
            runner.run_frame(pd.DataFrame({"seed": np.arange(rows)}), backend="mjx", params=object(),
                             shape_rows=shape_rows)
    assert seen[0] == seen[1] and seen[0][1] is None and seen[2][1] is None
    assert seen[3] == (seen[2][0], 8) and seen[2][0] > seen[0][0]


def test_device_queues_pad_the_table_with_rows_that_never_run():
    v = np.array([0.3, 0.1, 0.2])
    order, n_rows, rows = mjx.device_queues(v, 3, 1, table_rows=8)
    assert rows == 8 and list(n_rows) == [3] and sorted(order[:3]) == [0, 1, 2] and (order[3:] >= 3).all()
    order2, n2, rows2 = mjx.device_queues(v, 3, 2, table_rows=8)
    assert rows2 == 4 and list(n2) == [2, 1]
    assert (mjx.device_queues(v, 3, 1, table_rows=None)[2], mjx.device_queues(v, 3, 1, table_rows=2)[2]) == (3, 3)
    with pytest.raises(InputError, match="table_rows"):
        mjx.MjxOptions(table_rows=0)


def _chunks(pad: bool, out: pathlib.Path, df, cfg):
    run_frame = runner.run_frame
    splits = []
    try:
        if not pad:  # as before the padding: each chunk sized by its own rows
            runner.run_frame = lambda *a, shape_rows=None, **k: run_frame(*a, **k)
        rows = runner.run_resumable(df, out, cfg, "mjx", chunk_size=8, on_chunk=splits.append)
    finally:
        runner.run_frame = run_frame
    return rows, splits


MJX_DF = P.grid(policy=["effective_mass"], reaction=["stop", "avoid"], scenario=["+y:lower", "+y:hand"],
                trigger_progress=0.2).iloc[[0, 1, 2, 3] * 2 + [0, 1]].reset_index(drop=True)
MJX_CFG = rollout.SimConfig(max_time_s=0.5)


@pytest.mark.slow
def test_mjx_a_short_last_chunk_compiles_again_unless_padded_and_no_row_changes(tmp_path):
    """MJX on the CPU, 10 rows in chunks of 8 (uniform refill): as before, the 2-row chunk has other
    shapes (1 slot against 2, a table of 2 rows) and compiles again in the same process; padded, it
    runs the 8-row chunk's executables (no compile). MJX's float32 numbers depend on the vmap width
    at the last ulp (measured: row 9's force_est_at_impact_n 222.79292 on 1 slot, 222.7929 on 2), so
    padded rows are those of the unpadded run within float32 rounding, and bit for bit those the
    same rollout gets in a full chunk (rows 8, 9 are rows 0, 1 of the frame again)."""
    before, b = _chunks(False, tmp_path / "before", MJX_DF, MJX_CFG)
    after, a = _chunks(True, tmp_path / "after", MJX_DF, MJX_CFG)
    assert [c["rows"] for c in b] == [8, 2] == [c["rows"] for c in a]
    assert b[1]["compiles"] > 0 and b[1]["compile_s"] > 0  # the hypothesis: the last chunk compiles again
    assert a[0]["compiles"] == 0 and a[1]["compiles"] == 0  # the first chunk's shapes, compiled above
    assert all(c["device_s"] is not None and c["host_s"] is not None for c in a + b)
    pd.testing.assert_frame_equal(after, before, check_exact=False, rtol=1e-5)
    pd.testing.assert_frame_equal(after.iloc[8:].reset_index(drop=True), after.iloc[:2].reset_index(drop=True),
                                  check_exact=True)


@pytest.mark.slow
def test_mjx_a_second_process_hits_the_persistent_compile_cache(tmp_path):
    """Two processes on one fresh cache directory, the same shapes: the first compiles and writes
    the cache, the second (a resume's or a second sweep's situation) loads the big executables from
    it (jax caches those that compiled for over 1 s), and its padded last chunk compiles nothing."""
    env = os.environ | {"JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("SKINJAX_COMPILE_CACHE", None)

    def run(out):
        p = subprocess.run([sys.executable, str(ROOT / "bench" / "chunk_shapes.py"), "--out", str(tmp_path / out)],
                           env=env, capture_output=True, text=True, cwd=ROOT, timeout=1800)
        assert p.returncode == 0, p.stderr[-2000:]
        return [json.loads(line) for line in p.stdout.splitlines() if line.startswith('{"chunk"')]

    one = run("one")
    files = len(list((tmp_path / "cache").iterdir()))
    two = run("two")
    assert one[0]["compiles"] > 0 and one[0]["cache_hits"] == 0 and files > 0
    assert two[0]["cache_hits"] >= 2 and two[0]["compiles"] < one[0]["compiles"]
    assert two[1]["compiles"] == 0 == two[1]["cache_hits"] and two[0]["compile_s"] < one[0]["compile_s"] / 2
