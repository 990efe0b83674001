"""Resumable, chunked execution of a parameter frame; every chunk is written atomically.

A run directory holds ``grid.parquet`` (the full parameter frame, with a content hash) and
``chunks/NNNNN.parquet``. Restarting with the same grid skips finished chunks; a different
grid in the same directory is refused rather than mixed in, and so is a chunk that is damaged, empty,
of other columns or of another count of rows (``check_chunks``: from its footer, before anything
runs or is written). ``read_run`` reads a run for a report with the same checks. Each chunk also
records the digest of the code that computed it (``code_digest``, ``write_chunk``): a resume never
adds this code's rows to chunks of other code, and a report never concatenates two codes' chunks.

Every chunk, grid and ``rollouts.parquet`` is written with page checksums and the digest of its rows
(``skinjax.files``) and verified where it is read: a resume reads every chunk already there before
anything is written, ``read_run`` each it returns; a byte changed on disk is named like a truncated
chunk ("is damaged ...; delete it and rerun"). One process writes a run directory, or one shard of
it (``run_lock``); the temporary files a killed writer left are removed by the next resume or read.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import pathlib
import sys as _sys
import time

import pandas as pd

import skinjax.system
from skinjax import backends, params as P, progress, rollout
from skinjax.errors import InputError
from skinjax.files import (
    atomic_write_parquet,
    check_dir,
    read_parquet,
    remove_stale_temps,
    verify_parquet,
)
from skinjax.system import System


def check_writable(out_dir: pathlib.Path, field: str = "--out") -> pathlib.Path:
    """Fail early (before any simulation) if results cannot be written there."""
    out_dir = pathlib.Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(field, f"cannot write to {str(out_dir)!r} ({e.strerror or e})") from None
    return check_dir(out_dir, field)  # its write probe: permissions alone miss read-only file systems


# modules that only read, report or serve rows: editing them does not change a row, so a run resumes
# across such an edit; every other module of the package is part of ``code_digest``
READERS = ("cli.py", "run.py", "serve.py", "realtime.py", "paper/figures.py", "paper/report.py",
           "paper/tables.py", "paper/reference.py", "paper/reference_study.py", "sweeps/pareto.py",
           "sweeps/optimize.py", "sweeps/setting.py")
CODE_KEY = "skinjax_code_digest"  # a chunk's parquet metadata: the code that computed its rows


def git_revision() -> str | None:
    """This package's git revision: only where the directory holding the package is the top of its
    git tree (a checkout of skinjax); None elsewhere, e.g. installed inside another repository."""
    import subprocess

    here = pathlib.Path(__file__).resolve().parents[2]  # the directory holding skinjax/
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, timeout=5,
                             cwd=here).stdout.strip()
        if not top or pathlib.Path(top).resolve() != here:
            return None
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=here).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


@functools.cache
def code_digest() -> str:
    """Hash of the package's version and of its modules that compute rows (all but ``READERS``;
    only importable module files, line endings normalised): each chunk records the code that wrote
    it, and a resume by other code would mix two versions' rows."""
    from importlib import metadata

    try:
        version = metadata.version("skinjax")
    except metadata.PackageNotFoundError:  # the sources alone, not installed
        version = "unknown"
    root = pathlib.Path(__file__).resolve().parents[1]
    h = hashlib.sha256(version.encode())
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        if f.is_file() and all(p.isidentifier() for p in rel.with_suffix("").parts) and rel.as_posix() not in READERS:
            h.update(rel.as_posix().encode() + b"\0" + f.read_bytes().replace(b"\r\n", b"\n") + b"\0")
    return h.hexdigest()[:16]


def write_chunk(part: pd.DataFrame, path: pathlib.Path) -> None:
    """A chunk's rows, atomically, stamped with the code that computed them (``CODE_KEY``)."""
    atomic_write_parquet(part, path, metadata={CODE_KEY: code_digest()})


def grid_hash(df: pd.DataFrame) -> str:
    return hashlib.sha256(pd.util.hash_pandas_object(df.astype(str), index=True).values.tobytes()).hexdigest()[:16]


def run_frame(df: pd.DataFrame, cfg: rollout.SimConfig = rollout.SimConfig(),
              backend: str | None = None, progress=None, options: dict | None = None,
              params: rollout.RolloutParams | None = None, shape_rows: int | None = None,
              timing: dict | None = None) -> pd.DataFrame:
    """Run every row of a parameter frame; returns the frame with metric columns appended.
    ``progress`` (optional) is called with the count of finished rollouts; ``options``: keyword
    options of the backend (``backends.options``), e.g. ``workers`` or ``impl``. ``params``: the
    rows' ``RolloutParams`` where the caller has validated them (``params.validate``: a sweep's
    chunk); ``df`` is then the frame as it runs. ``shape_rows``: the rows the compiled shapes are
    sized for (a sweep's full chunk): on MJX fewer rows run padded to it (``MjxOptions.table_rows``)
    on its slots, so a run's last chunk compiles nothing new. ``timing``: a dict filled with where
    the call's time went (``chunk_timing``)."""
    t0 = time.perf_counter()
    if params is None:  # validated here, once
        v = P.validate(df, cfg)
        df, params = v.frame, v.params
    opts = {"progress": progress} if progress is not None else {}
    # the backend's defaults for a frame of these rows (``Backend.frame_options``: its slots; MJX, a
    # short chunk: those of the full chunk it is padded to, one compiled shape a run)
    opts |= backends.get(backend).frame_options(len(df), options or {}, shape_rows)
    opts.update(options or {})
    res = backends.run(params, cfg, backend=backend, **opts)
    t1 = time.perf_counter()
    out = pd.concat([df.reset_index(drop=True), pd.DataFrame(rollout.results(res.state, params))], axis=1)
    if timing is not None:
        timing.update(chunk_timing(res.timing, t1 - t0, time.perf_counter() - t1))
    return out


SPLIT = ("compile_s", "compiles", "cache_hits", "device_s", "setup_s", "transfer_s")


def chunk_timing(backend_timing: dict | None, backend_s: float, frame_s: float) -> dict:
    """A run's split of its wall time: the backend's (``Result.timing``: compile, device, setup and
    record transfer; None each where it cannot split, MuJoCo C), its wall ``backend_s`` and the
    result frame built (``frame_s``); ``host_s`` the host's share (setup, transfer, frame) where known."""
    t = {k: (backend_timing or {}).get(k) for k in SPLIT}
    t |= {"backend_s": round(backend_s, 3), "frame_s": round(frame_s, 3)}
    t["host_s"] = (None if backend_timing is None
                   else round(t["setup_s"] + t["transfer_s"] + t["frame_s"], 3))
    return t


def parse_shard(text: str | None) -> tuple[int, int]:
    """'i/N' (0 <= i < N) -> (i, N); None -> (0, 1)."""
    if text is None:
        return 0, 1
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise InputError("--shard", f"{text!r} is not i/N (e.g. 0/4)") from None
    if not (n >= 1 and 0 <= i < n):
        raise InputError("--shard", f"needs 0 <= i < N (got {i}/{n})")
    return i, n


def chunk_paths(out_dir: pathlib.Path, n_rows: int, chunk_size: int) -> list[pathlib.Path]:
    return [pathlib.Path(out_dir) / "chunks" / f"{c:05d}.parquet" for c in range(-(-n_rows // chunk_size))]


def _physics_options(options: dict | None, cfg: rollout.SimConfig, backend: str | None = None) -> dict:
    """The backend options that change a rollout's numbers (another physics), so a run's grid hash
    holds them, less the backend's defaults (``Backend.physics``): giving a default explicitly is the
    same run. The others (workers, slots, threads) give the same rows and may differ between resumes."""
    return backends.get(backend).physics(options, cfg)


def run_hash(df: pd.DataFrame, cfg: rollout.SimConfig, chunk_size: int, options: dict | None,
             system: System | None = None, backend: str | None = None) -> str:
    """A run's hash (its grid's): the validated rows, the config, the chunk size, the model and the
    options that change the physics. Uniform stepping and the other defaults add nothing, so runs
    started before adaptive stepping became the default keep their hash (``sweep.resume_options``)."""
    system = system or skinjax.system.build(cfg)
    physics = _physics_options(options, cfg, backend)
    return grid_hash(df.assign(_cfg=repr(cfg.resolved()), _chunk=chunk_size, _model=system.digest,
                               **({"_options": repr(physics)} if physics else {})))  # none: the hash of before


def prepare(df: pd.DataFrame | P.Validated, out_dir: pathlib.Path, cfg: rollout.SimConfig, chunk_size: int,
            options: dict | None = None, backend: str | None = None,
            system: System | None = None) -> tuple[P.Validated, list[pathlib.Path]]:
    """Validate ``df`` (a ``params.Validated`` one, a spec's, is taken as it is), check ``out_dir``
    holds this run or none, write its grid; returns the frame as it will run with its params
    (``params.Validated``: its chunks run them, nothing is validated again) and the chunk paths.
    Nothing is simulated. ``options``: the backend options, of which those that change its physics
    (``Backend.physics``) are part of the run (a resume with others is refused); ``backend``
    (default: this host's) is recorded, and a resume on the other one is refused. ``system``: the
    ``System`` of ``cfg`` where the caller has it (a spec's), else built here."""
    backend = backends.get(backend).name
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise InputError("chunk_size", f"must be an integer >= 1 (got {chunk_size!r})")
    out_dir = check_writable(out_dir)
    system = system or skinjax.system.build(cfg)  # the model, loaded once for the run
    # everything validated before any compile or simulation, once
    v = df if isinstance(df, P.Validated) else P.validate(df, system)
    df = v.frame
    # chunk files are indexed by chunk; the model's digest: a changed robot model is another run
    h = run_hash(df, cfg, chunk_size, options, system, backend)
    grid_path = out_dir / "grid.parquet"
    if grid_path.exists():
        try:
            # the whole grid read through, its pages and rows verified: a changed byte is named
            old = read_parquet(grid_path, columns=["grid_hash"]) if _has_hash(grid_path) else None
            verify_parquet(grid_path)
        except Exception as e:  # a damaged grid file is bad input, never a traceback
            raise InputError("--out", f"cannot read {grid_path} ({_one_line(e)}); delete it and rerun the same "
                                      "spec to rewrite it, or run into a new directory") from None
        if old is None or old["grid_hash"].iloc[0] != h:  # no hash: an unknown run, refused too
            was = run_chunk_size(out_dir)
            if was is not None and was != chunk_size:  # the one difference a user makes most: name it
                raise InputError("--chunk-size", f"{str(out_dir)!r} holds a run in chunks of {was}, not {chunk_size}; "
                                                 f"resume it with --chunk-size {was} (or leave it out), or choose "
                                                 "another directory")
            raise InputError("--out", f"{str(out_dir)!r} holds a different run; choose another directory or remove it")
        ran_on = _run_backend(out_dir)
        if ran_on not in (None, backend):  # the other physics: its chunks must not mix with these
            raise InputError("--backend", f"{str(out_dir)!r} was run on {ran_on}; resume it with --backend {ran_on}")
    paths = chunk_paths(out_dir, len(df), chunk_size)
    # the chunks already there are this run's and this code's, whole, before anything is written or run
    # (every chunk read through, its pages and rows verified: a changed byte is named here)
    check_chunks(paths, list(df.columns) + list(rollout.METRIC_COLUMNS), len(df), chunk_size, code=code_digest(),
                 verify=True)
    if not grid_path.exists():
        try:  # created only if still absent: of two shards starting at once, one writes it
            atomic_write_parquet(df.assign(grid_hash=h, chunk_size=chunk_size, backend=backend), grid_path,
                                 exclusive=True)
        except FileExistsError:  # the other's grid: checked as a resume's (its run must be this one)
            return prepare(v, out_dir, cfg, chunk_size, options, backend, system)
    return v, paths


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def _chunk_file(path: pathlib.Path, field: str):
    """A result file's parquet footer (``pyarrow.parquet.ParquetFile``), or the one-line error
    naming it: an empty or damaged file is recomputed by deleting it and running again."""
    import pyarrow.parquet as pq

    try:
        if path.stat().st_size == 0:
            raise InputError(field, f"{path} is empty (0 bytes); delete it and rerun to recompute it")
        return pq.ParquetFile(path)
    except InputError:
        raise
    except Exception as e:  # not parquet, truncated, unreadable: never a traceback
        raise InputError(field, f"{path} is damaged ({_one_line(e)}); delete it and rerun to recompute it") from None


def _chunk_rows(c: int, n_rows: int, chunk_size: int) -> int:
    return min(chunk_size, n_rows - c * chunk_size)


def chunk_code(f) -> str | None:
    """The code digest a chunk recorded (``write_chunk``); None: not recorded (an older skinjax)."""
    v = (f.schema_arrow.metadata or {}).get(CODE_KEY.encode())
    return None if v is None else v.decode()


def check_chunks(paths: list[pathlib.Path], columns: list[str], n_rows: int, chunk_size: int,
                 field: str = "--out", code: str | None = None, verify: bool = False) -> list[list[str] | None]:
    """Every chunk file already there (of ``paths``) is readable parquet with ``columns``, its
    chunk's count of rows and written by ``code`` (``code_digest``; None: by one code, whichever;
    from its footer: nothing else is read); returns each one's columns (None where it is missing).
    ``verify``: each is also read through, its page checksums and the digest of its rows checked
    (``_read_chunk``). Else the one-line error naming the chunk and what to do."""
    names, first = [], None
    for c, path in enumerate(paths):
        if not path.exists():
            names.append(None)
            continue
        f = _chunk_file(path, field)
        have = f.schema_arrow.names
        missing = [k for k in columns if k not in have]
        if missing:  # another version's metrics or another run's columns: they must not mix with these
            raise InputError(field, f"{path} lacks columns {missing[:3]}{' ...' if len(missing) > 3 else ''} "
                                    "(another run or an older skinjax wrote it); delete it and rerun to recompute "
                                    "it, or run into a new directory")
        want = _chunk_rows(c, n_rows, chunk_size)
        if f.metadata.num_rows != want:
            raise InputError(field, f"{path} holds {f.metadata.num_rows} rows, not chunk {c}'s {want} (another run "
                                    "wrote it); delete it and rerun to recompute it")
        ran_by = chunk_code(f)
        if code is not None and ran_by != code:  # a resume by other code: two versions' rows would mix
            raise InputError(field, f"{path} was computed by other skinjax code (code digest {ran_by or 'not recorded'}"
                                    f", this code {code}); its rows would mix with this code's: delete the run's "
                                    "chunks/ to recompute them, or run into a new directory")
        first = first or (path, ran_by)
        if ran_by != first[1]:  # one report of two versions' rows: refused as a resume is
            raise InputError(field, f"{first[0]} and {path} were computed by different skinjax code (code digests "
                                    f"{first[1] or 'not recorded'} and {ran_by or 'not recorded'}); delete the chunks "
                                    "of the one you do not want and rerun to recompute them")
        if verify:
            _read_chunk(path, field)
        names.append(have)
    return names


def _read_chunk(path: pathlib.Path, field: str) -> pd.DataFrame:
    """A chunk's rows, its page checksums and the digest of its rows verified (``files.read_parquet``)."""
    try:
        return read_parquet(path)
    except Exception as e:  # damaged since it was checked, or a changed byte the footer does not show
        raise InputError(field, f"{path} is damaged ({_one_line(e)}); delete it and rerun to recompute it") from None


LOCK = ".skinjax.lock"  # a run directory's writer lock (``run_lock``)
_STARTED = __import__("time").strftime("%Y-%m-%d %H:%M:%S %Z")  # this process's, as a lock names its holder
_HELD: dict[tuple[str, tuple[int, int]], list[int]] = {}  # the run locks this process holds (re-entered)


def shard_lock_name(shard: tuple[int, int]) -> str:
    return f".skinjax-shard{shard[0]}of{shard[1]}.lock"


def _holder(path: pathlib.Path) -> dict | None:
    """Who a lock file says holds it (``_lock``: pid, host, shard), or None."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _holder_text(out_dir: pathlib.Path, path: pathlib.Path) -> str:
    """The process holding a lock, named: the whole run's holder, else (the whole run's lock held
    shared) the running shards'."""
    from skinjax.files import host, pid_alive

    def live(h: dict | None) -> bool:
        return bool(h) and (h.get("host") != host() or pid_alive(int(h.get("pid", 0))))

    h = _holder(path)
    if not live(h) and path.name == LOCK:
        shards = [_holder(q) for q in sorted(out_dir.glob(".skinjax-shard*.lock"))]
        h = next((x for x in shards if live(x)), h)
    if not h:
        return "another process"
    shard = f", shard {h['shard']}" if h.get("shard", "0/1") != "0/1" else ""
    return f"pid {h.get('pid', '?')} on {h.get('host', '?')}{shard}, since {h.get('since', '?')}"


def _lock(path: pathlib.Path, exclusive: bool, shard: tuple[int, int], field: str) -> int | None:
    """``flock`` ``path`` (made if absent) without waiting; the descriptor holding it (closed, or the
    process gone, it is released), None where the file system has no locks. A held one: the one-line
    refusal naming its holder."""
    import fcntl

    from skinjax.files import host

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        who = _holder_text(path.parent, path)
        what = "" if shard == (0, 1) else f"shard {shard[0]}/{shard[1]} of "
        raise InputError(field, f"{what}{str(path.parent)!r} is being written by another sweep ({who}); wait for "
                                "it to end, or run one sweep in parallel with --shard i/N (each process its own i)"
                         ) from None
    except OSError as e:  # a file system without locks (some network ones): run unlocked, said once
        os.close(fd)
        print(f"skinjax: note: cannot lock {path} ({e.strerror or e}); make sure one process writes "
              f"{path.parent}", file=_sys.stderr)
        return None
    if exclusive:  # its holder, for a refusal (a shared holder, a shard, says so in its own file)
        info = json.dumps({"pid": os.getpid(), "host": host(), "shard": f"{shard[0]}/{shard[1]}",
                           "since": _STARTED}).encode()
        try:
            if os.pread(fd, len(info) + 1, 0) != info:  # this process again: the file as it was
                os.ftruncate(fd, 0)
                os.pwrite(fd, info, 0)
        except OSError:  # a full disk: the lock holds all the same (the run's first write names the disk)
            pass
    return fd


def _remove_unstarted(out_dir: pathlib.Path, shard: tuple[int, int]) -> None:
    """Remove a run directory this process made and failed in before writing anything into it (a
    full disk at once): it holds only its lock and temporary files (an empty chunks/ at most), no
    other shard's lock. One with a grid or a spec is a run a rerun resumes, and is kept."""
    import shutil

    ours = {LOCK, shard_lock_name(shard), "chunks"}
    try:
        names = [p.name for p in out_dir.iterdir() if not (p.name.startswith(".") and p.name.endswith(".tmp"))]
        chunks = out_dir / "chunks"
        if all(n in ours for n in names) and (not chunks.is_dir() or not any(chunks.iterdir())):
            shutil.rmtree(out_dir)
    except OSError:  # left as it is
        pass


def say_removed(gone: list[pathlib.Path], where: pathlib.Path) -> None:
    if gone:
        print(f"skinjax: removed {len(gone)} temporary file{'s' if len(gone) > 1 else ''} that an interrupted run "
              f"left in {where}", file=_sys.stderr)


def clean_temps(out_dir: pathlib.Path) -> list[pathlib.Path]:
    """Remove the temporary files killed writers left in a run directory, its chunks/ and pareto/
    (the writer of each gone: ``files.stale``; a live one's are kept) and say so in one line."""
    out_dir = pathlib.Path(out_dir)
    gone = remove_stale_temps(out_dir, out_dir / "chunks", out_dir / "pareto")
    say_removed(gone, out_dir)
    return gone


@contextlib.contextmanager
def run_lock(out_dir: pathlib.Path, shard: tuple[int, int] = (0, 1), field: str = "--out"):
    """One writer per run directory, from its first check to its end: an advisory lock
    (``fcntl.flock``) on ``DIR/.skinjax.lock``, exclusive for a whole run and shared for a shard,
    which also takes its own ``DIR/.skinjax-shardIofN.lock`` exclusively. Shards run concurrently;
    a second process of one shard, or a whole run beside a running shard, is refused in one line
    naming the holder. A lock goes with its process however it ends, so one a killed run left is
    simply taken. Re-entered by the process holding it, it does nothing. The directory is made
    (``check_writable``); the temporary files killed writers left in it are removed
    (``clean_temps``); a directory this call made is removed again if the run fails before any
    chunk is there."""
    out_dir = pathlib.Path(out_dir)
    key = (str(out_dir.resolve()), tuple(shard))
    if key in _HELD:
        yield
        return
    existed = out_dir.exists()
    check_writable(out_dir, field)
    fds = []
    ok = False
    try:
        fds.append(_lock(out_dir / LOCK, shard[1] == 1, shard, field))
        if shard[1] > 1:
            fds.append(_lock(out_dir / shard_lock_name(shard), True, shard, field))
        _HELD[key] = fds
        clean_temps(out_dir)
        yield
        ok = True
    finally:
        _HELD.pop(key, None)
        if not ok and not existed:
            _remove_unstarted(out_dir, shard)
        for fd in fds:
            if fd is not None:
                os.close(fd)


def run_resumable(df: pd.DataFrame, out_dir: pathlib.Path, cfg: rollout.SimConfig = rollout.SimConfig(),
                  backend: str | None = None, chunk_size: int = 256, desc: str = "rollouts",
                  shard: tuple[int, int] = (0, 1), options: dict | None = None,
                  prepared: tuple[P.Validated, list[pathlib.Path]] | None = None,
                  on_chunk=None) -> pd.DataFrame:
    """Run ``df`` in chunks under ``out_dir``, skipping chunks already on disk; returns the rows of
    this shard's chunks (chunk c belongs to shard c mod N), in frame order. Every chunk run has the
    first chunk's compiled shapes (``run_frame``'s ``shape_rows``); ``on_chunk`` (optional) is
    called with each chunk's split once it is written (``chunk_timing`` plus chunk, rows, write_s,
    wall_s).

    N processes with shards 0/N .. N-1/N on one directory split the work without overlap.
    ``options``: the backend's keyword options (``run_frame``). ``prepared``: what ``prepare``
    returned for these arguments, when the caller has already run it. One process per directory
    (per shard) writes it (``run_lock``).
    """
    with run_lock(out_dir, shard):  # held to the end (a caller holding it already: re-entered)
        return _run_resumable(df, out_dir, cfg, backend, chunk_size, desc, shard, options, prepared, on_chunk)


def _run_resumable(df, out_dir, cfg, backend, chunk_size, desc, shard, options, prepared,
                   on_chunk=None) -> pd.DataFrame:
    i_shard, n_shards = shard
    v, paths = prepared or prepare(df, out_dir, cfg, chunk_size, options, backend)
    df = v.frame
    mine = [c for c in range(len(paths)) if c % n_shards == i_shard]
    total = sum(len(df.iloc[c * chunk_size:(c + 1) * chunk_size]) for c in mine)
    parts = []
    done = sum(_chunk_rows(c, len(df), chunk_size) for c in mine if paths[c].exists())
    # a bar on a terminal, else a line per chunk (skinjax.progress); the rate counts this process's rows
    with progress.bar(total, desc, initial=done) as bar:
        for c in mine:
            path = paths[c]
            if path.exists():  # checked by ``prepare``: this run's columns and rows
                parts.append(_read_chunk(path, "--out"))
                continue
            rows = v.rows(c * chunk_size, (c + 1) * chunk_size)  # its slice of the validated params
            start, t0, timing = bar.n, time.perf_counter(), {}
            part = run_frame(rows.frame, cfg, backend, progress=lambda k, s=start: bar.update(s + k - bar.n),
                             options=options, params=rows.params, shape_rows=min(chunk_size, len(df)),
                             timing=timing)
            t1 = time.perf_counter()
            write_chunk(part, path)
            if on_chunk is not None:
                t2 = time.perf_counter()
                on_chunk({"chunk": c, "rows": len(rows), **timing, "write_s": round(t2 - t1, 3),
                          "wall_s": round(t2 - t0, 3)})
            parts.append(part)
            bar.update(start + len(rows) - bar.n)
            bar.chunk_done()
    return pd.concat(parts, ignore_index=True) if parts else df.iloc[:0]


def _schema(path: pathlib.Path) -> list[str]:
    import pyarrow.parquet as pq

    return pq.read_schema(path).names


def _has_hash(path: pathlib.Path) -> bool:
    return "grid_hash" in _schema(path)


def _grid_value(out_dir: pathlib.Path, column: str):
    """One value the run in ``out_dir`` recorded in its grid; None where there is no grid, an older
    one without the column, or a damaged one (``prepare`` names that)."""
    try:
        return read_parquet(pathlib.Path(out_dir) / "grid.parquet", columns=[column])[column].iloc[0]
    except Exception:
        return None


def _run_backend(out_dir: pathlib.Path) -> str | None:
    """The backend of the run in ``out_dir``: its grid's, else (older runs) its provenance's."""
    ran_on = _grid_value(out_dir, "backend")
    if ran_on is not None:
        return str(ran_on)
    try:
        return str(json.loads((out_dir / "provenance.json").read_text())["backend"])
    except Exception:
        return None


def run_chunk_size(out_dir: pathlib.Path) -> int | None:
    """The chunk size of the run already in ``out_dir`` (None: no run, or one that did not record it),
    so a resume keeps the chunking it started with when none is asked for."""
    size = _grid_value(out_dir, "chunk_size")
    return None if size is None else int(size)


GRID_ONLY = ("grid_hash", "chunk_size", "backend")  # the grid's own columns, not the rows'


@dataclasses.dataclass(frozen=True)
class Run:
    """What a run directory holds (``read_run``): its finished rows in frame order, how many of its
    chunks and rows are done, and which chunks are missing."""

    rows: pd.DataFrame | None
    chunks_done: int
    chunks_total: int
    rows_total: int
    missing: list[int]
    paths: tuple[pathlib.Path, ...] = ()  # the finished chunk files, in frame order
    rows_in: int = 0  # rows of the finished chunks (from their footers)

    @property
    def rows_done(self) -> int:
        return self.rows_in if self.rows is None else len(self.rows)

    def frames(self):
        """The finished chunks' rows, one frame at a time (``read_run(lazy=True)``: nothing held)."""
        if self.rows is not None:
            yield self.rows
            return
        for p in self.paths:
            yield _read_chunk(p, "DIR")

    @property
    def complete(self) -> bool:
        return self.chunks_done == self.chunks_total

    def progress(self) -> str:
        return (f"{self.chunks_done}/{self.chunks_total} chunks, {self.rows_done}/{self.rows_total} rows")


def read_run(out_dir: pathlib.Path, needs: tuple[str, ...] = ("nonfinite",), lazy: bool = False) -> Run:
    """A run directory's finished chunks (or its ``rollouts.parquet`` alone, a finished run kept
    without them), each checked first from its footer: readable, with the grid's columns, the
    result columns ``needs`` and every column another chunk has, and its chunk's count of rows.
    A damaged, empty or foreign file is refused (``InputError`` naming it), never mixed in.
    ``lazy``: the rows are not read here; ``Run.frames`` reads them a chunk at a time."""
    import pyarrow.parquet as pq

    out_dir = pathlib.Path(out_dir)
    grid_path = out_dir / "grid.parquet"
    if not grid_path.exists():
        raise InputError("DIR", f"{str(out_dir)!r} holds no run (no grid.parquet)")
    clean_temps(out_dir)  # what killed writers left (a live writer's are kept)
    try:
        grid = pq.ParquetFile(grid_path)
        names, n_rows = grid.schema_arrow.names, grid.metadata.num_rows
        verify_parquet(grid_path)  # read through, a column at a time: its pages and rows verified
        size = int(read_parquet(grid_path, columns=["chunk_size"])["chunk_size"].iloc[0]) \
            if "chunk_size" in names else None
    except Exception as e:  # not a sweep's grid: name it, never a traceback
        raise InputError("DIR", f"cannot read {grid_path} ({_one_line(e)}); rerun the sweep "
                                f"(`skinjax sweep {out_dir / 'spec.toml'} --out {out_dir}`) to rewrite it") from None
    columns = [c for c in names if c not in GRID_ONLY] + [c for c in needs if c not in names]
    chunk_dir = out_dir / "chunks"
    found = sorted(chunk_dir.glob("[0-9]*.parquet")) if chunk_dir.is_dir() else []
    whole = out_dir / "rollouts.parquet"
    if not found and whole.exists():  # a finished run kept without its chunks (results/sweeps/)
        check_chunks([whole], columns, n_rows, max(n_rows, 1), "DIR")
        if lazy:
            return Run(None, 1, 1, n_rows, [], (whole,), n_rows)
        rows = _read_chunk(whole, "DIR")
        return Run(rows, 1, 1, n_rows, [])
    if not found:
        raise InputError("DIR", f"{str(out_dir)!r} has no finished chunk yet")
    if size is None:  # an older grid: the chunk size is the first chunk's
        size = _chunk_file(found[0], "DIR").metadata.num_rows or 1
    paths = chunk_paths(out_dir, n_rows, size)
    strays = sorted(set(found) - set(paths))
    if strays:
        raise InputError("DIR", f"{strays[0]} is not one of this run's {len(paths)} chunks (another run wrote it); "
                                "delete it")
    have = check_chunks(paths, columns, n_rows, size, "DIR")
    done = [(p, h) for p, h in zip(paths, have) if h is not None]
    for path, h in done[1:]:
        odd = sorted(set(h) ^ set(done[0][1]))
        if odd:  # concatenated, a column one of them lacks would be NaN in its rows
            raise InputError("DIR", f"{done[0][0]} and {path} have different columns ({odd[:3]} in one only; another "
                                    "run or an older skinjax wrote one of them); delete that one and rerun to "
                                    "recompute it")
    missing = [c for c, h in enumerate(have) if h is None]
    if lazy:
        n_in = sum(_chunk_rows(c, n_rows, size) for c, h in enumerate(have) if h is not None)
        return Run(None, len(done), len(paths), n_rows, missing, tuple(p for p, _ in done), n_in)
    done = [p for p, _ in done]
    rows = pd.concat([_read_chunk(p, "DIR") for p in done], ignore_index=True)
    return Run(rows, len(done), len(paths), n_rows, missing)


@dataclasses.dataclass(frozen=True)
class Checked:
    """What ``check_tree`` found: the parquet files read, those damaged (with why), those without a
    digest of their rows (an older skinjax or another writer: read through, page checksums only where
    written), the runs whose chunks do not form one run, and the temporary files removed."""

    files: int
    damaged: list[tuple[pathlib.Path, str]]
    unverified: list[pathlib.Path]
    temps: list[pathlib.Path]


def check_tree(root: pathlib.Path) -> Checked:
    """Verify every parquet file under ``root`` (a run directory, a tree of them such as results/, or
    one file): read through, each page's checksum and its rows' digest checked
    (``files.verify_parquet``); then each run directory's chunks as a report reads them (``read_run``:
    this run's numbering, counts of rows and columns; nothing is held). Temporary files killed writers
    left are removed (``files.remove_stale_temps``)."""
    from skinjax.files import Damaged

    root = pathlib.Path(root)
    if not root.exists():
        raise InputError("DIR", f"{str(root)!r} does not exist")
    if root.is_file():
        paths, dirs = [root], []
    else:
        hidden = lambda p: any(part.startswith(".") for part in p.relative_to(root).parts)
        paths = sorted(p for p in root.rglob("*.parquet") if p.is_file() and not hidden(p))
        dirs = sorted({root, *(p for p in root.rglob("*") if p.is_dir() and not hidden(p))})
    temps = [t for d in dirs for t in remove_stale_temps(d)]
    damaged, unverified = [], []
    for p in paths:
        try:
            if not verify_parquet(p):
                unverified.append(p)
        except Damaged as e:
            damaged.append((p, str(e)))
        except Exception as e:  # truncated, not parquet, unreadable
            damaged.append((p, _one_line(e)))
    bad = {p for p, _ in damaged}
    for d in dirs:
        if (d / "grid.parquet").is_file() and not any(q.is_relative_to(d) for q in bad):
            try:
                read_run(d, needs=(), lazy=True)
            except InputError as e:
                if "has no finished chunk yet" not in e.reason:
                    damaged.append((d, e.reason))
    return Checked(len(paths), damaged, unverified, temps)


def collect(out_dir: pathlib.Path) -> tuple[pd.DataFrame, int, int]:
    """All finished chunks of a run directory, in frame order: (rows, chunks done, chunks in all)
    (``read_run``)."""
    r = read_run(out_dir)
    return r.rows, r.chunks_done, r.chunks_total


def finite_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows whose physics stayed finite (flagged rows are reported, never averaged in)."""
    return df[~df["nonfinite"].astype(bool)]

