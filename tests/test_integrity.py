"""Integrity under faults (issue 42): a changed byte never changes an answer, one writer per run
directory, nothing half-written left behind. The fault probe's table, rerun:

- single-byte changes in a chunk's data pages: each is named ("is damaged ...; delete it and rerun")
  by a resume, ``pareto`` and ``check``, or is provably harmless (the rows read are the rows written);
- two sweeps on one directory (the same arguments, another ``--chunk-size``): the second is refused
  naming the holder; shards run side by side; a lock whose holder was killed is taken;
- a full disk during ``pareto``: the file named, no half-written figure or temporary file;
- ``kill -9`` mid-write, then a resume (or ``pareto``): the temporary file removed and said so,
  the rows those of an uninterrupted run; worker scratch directories removed when their caller is killed.

The concurrent sweeps run as real processes; their physics is ``conftest.fake_results`` (the lock,
the checks and the files are the real ones), except in the slow tier's real-physics case.
"""
import errno
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from skinjax import cli, files
from skinjax.errors import InputError
from skinjax.sweeps import runner, spec as S

ROOT = pathlib.Path(__file__).resolve().parents[1]
TESTS = pathlib.Path(__file__).resolve().parent
TINY = """
name = "t"
reps = 2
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


def fake_run_frame(df, *args, **kwargs):
    from conftest import fake_results

    return fake_results(df)


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def tree(d):
    return {p: p.read_bytes() for p in pathlib.Path(d).rglob("*") if p.is_file()}


def temps(d):
    return sorted(p for p in pathlib.Path(d).rglob("*.tmp"))


def spec_file(tmp_path):
    p = tmp_path / "spec.toml"
    p.write_text(TINY)
    return p


def fake_sweep(tmp_path, capsys, monkeypatch, name="run", chunk=3):
    monkeypatch.setattr(runner, "run_frame", fake_run_frame)
    out = tmp_path / name
    rc, _, e = run_cli(capsys, "sweep", spec_file(tmp_path), "--out", out, "--chunk-size", chunk)
    assert rc == 0, e
    return out


# ----------------------------------------------------------------------------- byte flips
def varied_rows(n=64, seed=0):
    """A chunk's rows with varied values in every result column (plain-encoded pages, not constants)."""
    from conftest import fake_results

    frame = S.parse(TINY.replace("reps = 2", f"reps = {n // 4}")).frame
    rows = fake_results(frame)
    rng = np.random.default_rng(seed)
    for c in rows.columns:
        if c in frame.columns:
            continue
        kind = rows[c].dtype.kind
        if kind == "f":
            rows[c] = rng.uniform(0, 300, len(rows)).astype(rows[c].dtype)
        elif kind == "b":
            rows[c] = rng.random(len(rows)) < 0.5
        elif kind in "iu":
            rows[c] = rng.integers(0, 3, len(rows)).astype(rows[c].dtype)
    return rows


def column_ranges(path):
    """(name, first byte, end) of each column chunk (dictionary and data pages) of a parquet file."""
    import pyarrow.parquet as pq

    md = pq.ParquetFile(path).metadata
    out = []
    for rg in range(md.num_row_groups):
        for c in range(md.num_columns):
            cc = md.row_group(rg).column(c)
            start = cc.dictionary_page_offset if cc.has_dictionary_page else cc.data_page_offset
            out.append((cc.path_in_schema, start, start + cc.total_compressed_size))
    return out


def flipped(data: bytes, offset: int, value: int) -> bytes:
    b = bytearray(data)
    b[offset] = value
    return bytes(b)


def read_or_damaged(path):
    """The rows a report would read, or "damaged" where the read names the file as damaged."""
    try:
        return runner._read_chunk(path, "DIR")
    except InputError as e:
        assert e.reason.startswith(f"{path} is damaged (") and e.reason.endswith("delete it and rerun to recompute it")
        return "damaged"


def test_random_byte_changes_in_data_pages_are_named_or_change_nothing(tmp_path):
    """60 random single-byte changes inside the column chunks' pages and 30 anywhere in the file:
    each read is refused as damaged, or gives exactly the rows written. Before, one zero byte in a
    data page flipped ``exceeded_limit`` unseen (issue 42)."""
    rows = varied_rows()
    path = tmp_path / "00000.parquet"
    runner.write_chunk(rows, path)
    good = runner._read_chunk(path, "DIR")
    pd.testing.assert_frame_equal(good, rows)
    data, ranges = path.read_bytes(), column_ranges(path)
    rnd = random.Random(42)
    seen = {"damaged": 0, "same": 0}
    for i in range(90):
        if i < 60:
            _, a, b = rnd.choice(ranges)
            off = rnd.randrange(a, b)
        else:
            off = rnd.randrange(len(data))
        value = 0 if i % 3 == 0 else data[off] ^ (1 << rnd.randrange(8))  # a zero byte, as the probe's dd
        if value == data[off]:
            value ^= 0xFF
        path.write_bytes(flipped(data, off, value))
        got = read_or_damaged(path)
        if isinstance(got, str):
            seen["damaged"] += 1
        else:
            pd.testing.assert_frame_equal(got, rows)  # harmless: the rows are the rows written
            seen["same"] += 1
    assert seen["damaged"] >= 50, seen  # a change inside a page is caught by its checksum


def test_every_byte_of_exceeded_limit_and_peak_force_pages_is_covered(tmp_path):
    """Each byte of the two columns the probe saw changed (``exceeded_limit``, ``peak_force_n``),
    zeroed in turn: named or harmless, never another answer."""
    rows = varied_rows(seed=1)
    path = tmp_path / "00000.parquet"
    runner.write_chunk(rows, path)
    data = path.read_bytes()
    n = 0
    for name, a, b in column_ranges(path):
        if name not in ("exceeded_limit", "peak_force_n"):
            continue
        for off in range(a, b):
            path.write_bytes(flipped(data, off, 0 if data[off] else 0xFF))
            got = read_or_damaged(path)
            if not isinstance(got, str):
                pd.testing.assert_frame_equal(got, rows)
            n += 1
    assert n > 40


def test_digest_catches_what_page_checksums_cannot(tmp_path):
    """A file rewritten with other rows but the first file's digest (a changed footer or a copy over
    it) is named by the digest alone."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = varied_rows()
    path = tmp_path / "00000.parquet"
    runner.write_chunk(rows, path)
    meta = pq.read_schema(path).metadata
    other = rows.copy()
    other.loc[5, "exceeded_limit"] = not other.loc[5, "exceeded_limit"]
    t = pa.Table.from_pandas(other, preserve_index=False).replace_schema_metadata(meta)
    pq.write_table(t, path, write_page_checksum=True)  # page checksums of its own pages: they pass
    assert read_or_damaged(path) == "damaged"
    with pytest.raises(files.Damaged, match="do not match the digest"):
        files.verify_parquet(path)


def test_a_changed_byte_is_named_by_resume_pareto_and_check_and_nothing_is_touched(tmp_path, capsys, monkeypatch):
    out = fake_sweep(tmp_path, capsys, monkeypatch)
    chunk = out / "chunks" / "00001.parquet"
    good = chunk.read_bytes()
    name, a, b = next(r for r in column_ranges(chunk) if r[0] == "exceeded_limit")
    chunk.write_bytes(flipped(good, b - 1, good[b - 1] ^ 0x01))  # the page's last byte: its payload
    before = tree(out)
    rc, _, e = run_cli(capsys, "sweep", spec_file(tmp_path), "--out", out)  # a resume
    assert rc == 2 and e.count("\n") == 1, e
    assert e.startswith(f"skinjax: error: --out: {chunk} is damaged (") and "delete it and rerun to recompute it" in e
    assert tree(out) == before  # nothing rewritten: spec, provenance, grid, lock
    rc, _, e = run_cli(capsys, "pareto", out)
    assert rc == 2 and e.count("\n") == 1 and e.startswith(f"skinjax: error: DIR: {chunk} is damaged ("), e
    assert not (out / "pareto").exists() and tree(out) == before
    rc, o, e = run_cli(capsys, "check", out)
    assert rc == 1 and f"damaged: {chunk} (a page checksum fails" in o, o
    chunk.unlink()  # as told: the resume recomputes it
    rc, _, e = run_cli(capsys, "sweep", spec_file(tmp_path), "--out", out)
    assert rc == 0, e
    assert chunk.read_bytes() == good
    rc, o, _ = run_cli(capsys, "check", out)
    assert rc == 0 and "0 damaged" in o and "without a digest" in o, o


def test_a_changed_grid_is_named(tmp_path, capsys, monkeypatch):
    out = fake_sweep(tmp_path, capsys, monkeypatch)
    grid = out / "grid.parquet"
    data = grid.read_bytes()
    _, a, b = column_ranges(grid)[0]
    grid.write_bytes(flipped(data, b - 1, data[b - 1] ^ 0x10))
    rc, _, e = run_cli(capsys, "sweep", spec_file(tmp_path), "--out", out)
    assert rc == 2 and e.count("\n") == 1 and f"cannot read {grid} (Damaged: a page checksum fails" in e, e
    rc, _, e = run_cli(capsys, "pareto", out)
    assert rc == 2 and f"cannot read {grid} (Damaged" in e, e


def test_check_over_the_committed_results_finds_nothing_damaged(capsys):
    rc, o, e = run_cli(capsys, "check", ROOT / "results")
    assert rc == 0 and " 0 damaged" in o, o + e


def test_rows_digest_is_the_same_written_and_read_with_nulls_and_text(tmp_path):
    import pyarrow as pa

    df = pd.DataFrame({"a": [1.0, np.nan, 3.0], "s": ["x", None, "zz"], "b": [True, False, True],
                       "i": np.array([1, 2, 3], np.int32), "t": pd.to_datetime(["2020-01-01", None, "2021-01-01"])})
    path = tmp_path / "x.parquet"
    files.atomic_write_parquet(df, path)
    assert files.verify_parquet(path)
    pd.testing.assert_frame_equal(files.read_parquet(path), df)
    t = files.read_parquet_table(path)
    assert files.rows_digest(pa.Table.from_pandas(df, preserve_index=False)) == \
        t.schema.metadata[files.ROWS_KEY.encode()].decode()


# ----------------------------------------------------------------------------- one writer per directory
PROC = r"""
import os, sys, time
sys.path.insert(0, {tests!r})
from conftest import fake_results
from skinjax import cli
from skinjax.sweeps import runner
import pyarrow.parquet as pq

HOLD = os.environ.get("HOLD_UNTIL")  # a path: each chunk's physics waits until it exists
HANG = os.environ.get("HANG_WRITING")  # a file name: its write leaves a partial temporary file and hangs

def slow(df, *a, **k):
    while HOLD and not os.path.exists(HOLD):
        time.sleep(0.05)
    return fake_results(df)

real = pq.write_table
def write_table(table, where, **kw):
    if HANG and os.path.basename(str(where)).startswith("." + HANG + "."):
        with open(where, "wb") as f:
            f.write(b"PAR1 half")
        print("hanging", flush=True)
        time.sleep(600)
    return real(table, where, **kw)

runner.run_frame = slow
pq.write_table = write_table
sys.exit(cli.main(sys.argv[1:]))
"""


def start(tmp_path, *argv, hold=None, hang=None):
    """A real ``skinjax`` process (its physics ``fake_results``, each chunk's held until the path
    ``hold`` exists; ``hang``: the write of that file hangs, its temporary file half-written)."""
    script = tmp_path / "proc.py"
    script.write_text(PROC.format(tests=str(TESTS)))
    env = dict(os.environ, **({"HOLD_UNTIL": str(hold)} if hold else {}), **({"HANG_WRITING": hang} if hang else {}))
    return subprocess.Popen([sys.executable, str(script), *map(str, argv)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)


def wait_for(cond, timeout=60.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def holds(proc, lock):
    return lambda: lock.exists() and f'"pid": {proc.pid},' in lock.read_text()


def test_a_second_sweep_on_a_directory_is_refused_naming_the_holder(tmp_path):
    """Two real processes: with the same arguments, and with another --chunk-size (before, both passed
    the start check and left chunks of two sizes). The second is refused in one line naming the
    holder's pid and host and --shard; the first's run is whole, in its chunk size."""
    spec, out = spec_file(tmp_path), tmp_path / "run"
    go = tmp_path / "go"
    first = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 3, hold=go)
    wait_for(holds(first, out / runner.LOCK), what="the first sweep's lock")
    same = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 3)
    other = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 2)
    for p in (same, other):
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2 and err.count("\n") == 1, err
        assert err.startswith(f"skinjax: error: --out: {str(out)!r} is being written by another sweep "
                              f"(pid {first.pid} on {files.host()}"), err
        assert "--shard i/N" in err, err
    go.touch()
    o, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    chunks = sorted((out / "chunks").glob("*.parquet"))
    assert [pd.read_parquet(c).shape[0] for c in chunks] == [3, 3, 2]  # one chunking
    assert subprocess.run([sys.executable, "-m", "skinjax.cli", "check", str(out)], capture_output=True).returncode == 0


def test_shards_run_side_by_side_and_one_shard_has_one_writer(tmp_path):
    spec, out = spec_file(tmp_path), tmp_path / "run"
    go = tmp_path / "go"
    a = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 2, "--shard", "0/2", hold=go)
    wait_for(holds(a, out / runner.shard_lock_name((0, 2))), what="shard 0's lock")
    b = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 2, "--shard", "1/2")
    again = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 2, "--shard", "0/2")
    whole = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 2)
    _, err = again.communicate(timeout=120)
    assert again.returncode == 2 and f"shard 0/2 of {str(out)!r} is being written by another sweep (pid {a.pid}" in err
    _, err = whole.communicate(timeout=120)
    assert whole.returncode == 2 and "is being written by another sweep (pid " in err and ", shard " in err, err
    _, err = b.communicate(timeout=120)  # shard 1 ran beside shard 0
    assert b.returncode == 0, err
    go.touch()
    _, err = a.communicate(timeout=120)
    assert a.returncode == 0, err
    rows = runner.read_run(out).rows
    assert len(rows) == 8 and runner.read_run(out).complete


def test_a_lock_whose_holder_was_killed_is_taken(tmp_path, capsys, monkeypatch):
    spec, out = spec_file(tmp_path), tmp_path / "run"
    held = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 3, hold=tmp_path / "never")
    wait_for(holds(held, out / runner.LOCK), what="the lock")
    held.kill()
    held.wait()
    monkeypatch.setattr(runner, "run_frame", fake_run_frame)
    rc, _, e = run_cli(capsys, "sweep", spec, "--out", out, "--chunk-size", 3)
    assert rc == 0, e
    assert f'"pid": {os.getpid()},' in (out / runner.LOCK).read_text()


def test_the_lock_is_reentered_by_its_holder_and_released_after(tmp_path):
    out = tmp_path / "run"
    with runner.run_lock(out):
        with runner.run_lock(out):  # run_resumable inside sweep.run
            pass
        p = start(tmp_path, "sweep", spec_file(tmp_path), "--out", out)
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2 and f"(pid {os.getpid()} on " in err, err
    with runner.run_lock(out):  # released: taken again
        pass


@pytest.mark.slow
def test_two_real_sweeps_on_one_directory(tmp_path):
    """The same with real physics (MuJoCo C): two `skinjax sweep examples/tiny.toml` at once."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "skinjax.cli", "sweep", str(ROOT / "examples" / "tiny.toml"), "--out", str(out)]
    first = subprocess.Popen(cmd + ["--chunk-size", "4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(holds(first, out / runner.LOCK), what="the first sweep's lock")
    second = subprocess.run(cmd + ["--chunk-size", "6"], capture_output=True, text=True, timeout=300)
    assert second.returncode == 2 and f"(pid {first.pid} on " in second.stderr, second.stderr
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    assert [len(pd.read_parquet(c)) for c in sorted((out / "chunks").glob("*.parquet"))] == [4, 4, 4]


# ----------------------------------------------------------------------------- nothing half-written
def enospc_after(n_bytes):
    """A savefig that writes ``n_bytes`` of its figure, then finds the disk full."""
    def savefig(self, fname, *a, **k):
        with open(fname, "wb") as f:
            f.write(b"\x89PNG\r\n\x1a\n"[:n_bytes])
        raise OSError(errno.ENOSPC, "No space left on device")
    return savefig


def test_a_full_disk_during_pareto_names_the_figure_and_leaves_no_part_of_it(tmp_path, capsys, monkeypatch):
    import matplotlib.figure

    out = fake_sweep(tmp_path, capsys, monkeypatch)
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", enospc_after(5))
    rc, _, e = run_cli(capsys, "pareto", out)
    assert rc == 1 and e.count("\n") == 1, e
    assert e.startswith("skinjax: error: ") and ".png: No space left on device" in e and "io:" not in e, e
    assert not list((out / "pareto").glob("*.png")) and not temps(out)
    monkeypatch.undo()
    rc, _, e = run_cli(capsys, "pareto", out)  # room again: the figure, whole
    assert rc == 0, e
    png = next((out / "pareto").glob("*.png"))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 1000


def _can_mount_tmpfs():
    return sys.platform == "linux" and os.geteuid() == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs root to mount a small tmpfs")
def test_a_really_full_disk_during_pareto(tmp_path, capsys, monkeypatch):
    """On a tmpfs filled to its last few KiB: the file named, no 0-byte figure, no temporary file."""
    import shutil

    src = fake_sweep(tmp_path, capsys, monkeypatch)
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("tmpfs mount refused")
    try:
        out = mnt / "run"
        shutil.copytree(src, out)
        free = shutil.disk_usage(mnt).free
        (mnt / "fill").write_bytes(b"\0" * max(0, free - 8192))
        rc, _, e = run_cli(capsys, "pareto", out)
        assert rc == 1 and e.count("\n") == 1 and "No space left on device" in e and "io:" not in e, e
        assert str(out / "pareto") in e
        assert not temps(out)
        assert all(p.stat().st_size > 0 for p in (out / "pareto").iterdir())  # what is there is whole
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_sweep_that_fails_at_once_on_a_full_disk_leaves_no_directory(tmp_path, capsys, monkeypatch):
    import pyarrow.parquet as pq

    def full(*a, **k):
        raise OSError("[errno 28] No space left on device")  # pyarrow's: no errno, no file name

    monkeypatch.setattr(pq, "write_table", full)
    out = tmp_path / "new" / "run"
    rc, _, e = run_cli(capsys, "sweep", spec_file(tmp_path), "--out", out)
    assert rc == 1 and e == f"skinjax: error: {out / 'grid.parquet'}: No space left on device; finished results " \
                           "are kept\n", e
    assert not out.exists()


@pytest.mark.parametrize("hang, cleaner", [("00001.parquet", "sweep"), ("rollouts.parquet", "pareto"),
                                           ("rollouts.parquet", "check")])
def test_kill_9_mid_write_then_the_next_run_removes_the_temporary_file(tmp_path, capsys, monkeypatch, hang, cleaner):
    """A real sweep killed (SIGKILL) while writing a chunk or rollouts.parquet leaves its temporary
    file; the resume (or pareto, or check) removes it and says so in one line; the rows are those of
    an uninterrupted run."""
    spec, out = spec_file(tmp_path), tmp_path / "run"
    p = start(tmp_path, "sweep", spec, "--out", out, "--chunk-size", 3, hang=hang)
    wait_for(lambda: p.stdout.readline().strip() == "hanging", what="the hanging write")
    left = temps(out)
    assert len(left) == 1 and left[0].name.startswith(f".{hang}.{p.pid}@"), left
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    monkeypatch.setattr(runner, "run_frame", fake_run_frame)
    if cleaner == "sweep":
        rc, _, e = run_cli(capsys, "sweep", spec, "--out", out)
    elif cleaner == "pareto":
        rc, _, e = run_cli(capsys, "pareto", out)
    else:
        rc, o, e = run_cli(capsys, "check", out)
        assert "0 damaged" in o, o
    assert rc == 0, e
    assert e.count("temporary file") == 1 and f"removed 1 temporary file that an interrupted run left in {out}" in e, e
    assert not temps(out)
    whole = fake_sweep(tmp_path, capsys, monkeypatch, name="whole")
    pd.testing.assert_frame_equal(runner.read_run(out).rows, runner.read_run(whole).rows)


def test_a_live_writers_temporary_file_is_kept(tmp_path):
    d = tmp_path / "chunks"
    d.mkdir()
    mine = d / f".00000.parquet.{files.owner_tag()}.abcdefgh.tmp"
    gone = d / f".00001.parquet.{2**22 + 12345}@{files.host()}.abcdefgh.tmp"  # no such pid
    elsewhere = d / ".00002.parquet.1@another-host.abcdefgh.tmp"
    for p in (mine, gone, elsewhere):
        p.write_bytes(b"")
    assert files.remove_stale_temps(d) == [gone]
    assert mine.exists() and elsewhere.exists()


WORKER_PARENT = r"""
import os, pickle, sys, time
from skinjax import _reaper, files
from skinjax.backends import mujoco_c

class Sleep:  # unpickled by the worker: it sleeps where it would load its rows
    def __reduce__(self):
        return (time.sleep, (600,))

tmp = files.scratch_dir("skinjax-workers")
reaper = _reaper.start_reaper(tmp)  # as mujoco_c._run_workers does
with open(tmp + "/0.in.pkl", "wb") as f:
    pickle.dump(Sleep(), f)
w = mujoco_c._start_worker(tmp + "/0.in.pkl", tmp + "/0.pkl", mujoco_c._worker_env())
print(tmp, w.pid, flush=True)
time.sleep(600)
"""


def test_worker_scratch_is_removed_when_its_caller_is_killed(tmp_path):
    """``--workers``' scratch directory (``skinjax-workers-*``): its caller killed by SIGKILL (no
    ``finally`` runs), the workers end with it and its reaper notices and removes the directory."""
    parent = subprocess.Popen([sys.executable, "-c", WORKER_PARENT], stdout=subprocess.PIPE, text=True)
    scratch, worker = parent.stdout.readline().split()
    assert pathlib.Path(scratch).name.startswith(f"skinjax-workers-{parent.pid}@")
    time.sleep(1.0)  # the worker started and sleeps in its unpickling
    assert pathlib.Path(scratch, "0.in.pkl").exists()
    parent.kill()
    parent.wait()
    wait_for(lambda: not pathlib.Path(scratch).exists(), timeout=30, what="the scratch directory's removal")
    wait_for(lambda: not files.pid_alive(int(worker)) or _zombie(int(worker)), timeout=30, what="the worker's end")


def _zombie(pid):
    try:
        return pathlib.Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")
    except OSError:
        return True


def test_a_stale_scratch_directory_is_removed_by_the_next_one(tmp_path):
    import tempfile

    dead = pathlib.Path(tempfile.gettempdir()) / f"skinjax-workers-{2**22 + 12346}@{files.host()}-zzzz"
    dead.mkdir(exist_ok=True)
    (dead / "0.in.pkl").write_bytes(b"x")
    new = files.scratch_dir("skinjax-workers")
    try:
        assert not dead.exists()
    finally:
        os.rmdir(new)


# ----------------------------------------------------------------------------- the smaller items
def test_an_unwritable_compile_cache_is_said_once(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME")}
    env["HOME"] = "/proc/no-such-home"  # unwritable even for root
    r = subprocess.run([sys.executable, "-c", "import skinjax.backends"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("skinjax: note: the JAX compile cache is off ("), r.stderr


def test_serve_reports_its_stop_and_counts_when_stdout_closes(tmp_path):
    """`skinjax serve --stdin | head -n 2`: once its reader is gone it stops, with its stop line and
    counts on stderr, exit 0 (before: no stop line)."""
    p = subprocess.Popen([sys.executable, "-m", "skinjax.cli", "serve", "--stdin", "--rate", "100"],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = [p.stdout.readline() for _ in range(2)]
    assert all(line.startswith('{"seq":') for line in lines), lines
    p.stdout.close()  # `head -n 2` exits
    try:
        for _ in range(200):
            p.stdin.write('{"q":[0,0,0,0,0,0],"qd":[0,0,0,0,0,0]}\n')
            p.stdin.flush()
            time.sleep(0.01)
            if p.poll() is not None:
                break
    except BrokenPipeError:
        pass
    try:
        p.stdin.close()
    except BrokenPipeError:
        pass
    err = p.stderr.read()
    assert p.wait(timeout=60) == 0, err
    assert "skinjax serve: stopped (stdout closed): " in err and '"stopped": "stdout closed"' in err, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
