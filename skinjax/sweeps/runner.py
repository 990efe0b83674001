"""Resumable, chunked execution of a parameter frame; every chunk is written atomically.

A run directory holds ``grid.parquet`` (the full parameter frame, with a content hash) and
``chunks/NNNNN.parquet``. Restarting with the same grid skips finished chunks; a different
grid in the same directory is refused rather than mixed in.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib
import tempfile

import pandas as pd
from tqdm.auto import tqdm

from skinjax import backends, params as P, rollout, system
from skinjax.errors import InputError


def atomic_write(path: pathlib.Path, write) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place, so
    a reader (or a killed run) sees the old file or the new one, never half of one."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_parquet(df: pd.DataFrame, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))


def atomic_write_text(text: str, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: pathlib.Path(tmp).write_text(text))


def atomic_write_bytes(data: bytes, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: pathlib.Path(tmp).write_bytes(data))


def check_writable(out_dir: pathlib.Path, field: str = "--out") -> pathlib.Path:
    """Fail early (before any simulation) if results cannot be written there."""
    out_dir = pathlib.Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise InputError(field, f"cannot write to {str(out_dir)!r} ({e.strerror or e})") from None
    return out_dir


def grid_hash(df: pd.DataFrame) -> str:
    return hashlib.sha256(pd.util.hash_pandas_object(df.astype(str), index=True).values.tobytes()).hexdigest()[:16]


MJX_SWEEP_SLOTS = 32_768  # per device; bench/sweep.py measures this size


def jax_device_count() -> int:
    import jax

    return len(jax.local_devices())


# backend options that change a rollout's numbers (another physics), so a run's grid hash holds them;
# the others (workers, slots, threads) give the same rows and may differ between resumes
RESULT_OPTIONS = ("impl", "solver_iterations", "ls_iterations")


def run_frame(df: pd.DataFrame, cfg: rollout.SimConfig = rollout.SimConfig(),
              backend: str | None = None, progress=None, options: dict | None = None,
              params: rollout.RolloutParams | None = None) -> pd.DataFrame:
    """Run every row of a parameter frame; returns the frame with metric columns appended.
    ``progress`` (optional) is called with the count of finished rollouts; ``options``: keyword
    options of the backend (``backends.options``), e.g. ``workers`` or ``impl``. ``params``: the
    rows' ``RolloutParams`` where the caller has validated them (``params.validate``: a sweep's
    chunk); ``df`` is then the frame as it runs."""
    if params is None:  # validated here, once
        v = P.validate(df, cfg)
        df, params = v.frame, v.params
    opts = {"progress": progress} if progress is not None else {}
    if (backend or backends.default_backend()) == "mjx":
        # a quarter of the chunk's rows per slot set: each slot runs ~4 rollouts, so the chunk's end
        # (its slowest rollouts draining) is a small share of its time
        opts["slots"] = max(1, min(MJX_SWEEP_SLOTS, -(-len(df) // (4 * max(1, jax_device_count())))))
    else:
        # MuJoCo C, the same quarter: with a slot per row the chunk's few slowest rollouts run alone
        # for most of its ticks (bench/sweep.py's workload: mean task 6 s, slowest 20 s)
        opts["slots"] = max(1, -(-len(df) // 4))
    opts.update(options or {})
    if opts.get("impl") == "warp":
        opts.setdefault("devices", 1)  # MJX-Warp runs on one device
    res = backends.run(params, cfg, backend=backend, **opts)
    return pd.concat([df.reset_index(drop=True), pd.DataFrame(rollout.results(res.state, params))], axis=1)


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


def model_digest(sys: system.System) -> str:
    """What a run simulates (``System.digest``): a resume on another model is refused."""
    return sys.digest


def _physics_options(options: dict | None, cfg: rollout.SimConfig) -> dict:
    """The options in ``RESULT_OPTIONS`` that differ from the default physics (MJX-JAX, the model's
    solver caps): giving a default explicitly is the same run."""
    phys = {k: v for k, v in sorted((options or {}).items()) if k in RESULT_OPTIONS and v is not None}
    if phys.get("impl") == "jax":
        del phys["impl"]
    if "solver_iterations" in phys or "ls_iterations" in phys:
        opt = system.build(cfg).model.opt  # the run's model, compiled once (``prepare``, the backend)
        for k, model_v in (("solver_iterations", opt.iterations), ("ls_iterations", opt.ls_iterations)):
            if phys.get(k) == model_v:
                del phys[k]
    return phys


def prepare(df: pd.DataFrame | P.Validated, out_dir: pathlib.Path, cfg: rollout.SimConfig, chunk_size: int,
            options: dict | None = None, backend: str | None = None) -> tuple[P.Validated, list[pathlib.Path]]:
    """Validate ``df`` (a ``params.Validated`` one, a spec's, is taken as it is), check ``out_dir``
    holds this run or none, write its grid; returns the frame as it will run with its params
    (``params.Validated``: its chunks run them, nothing is validated again) and the chunk paths.
    Nothing is simulated. ``options``: the backend options, of which
    those in ``RESULT_OPTIONS`` are part of the run (a resume with others is refused); ``backend``
    (default: this host's) is recorded, and a resume on the other one is refused."""
    backend = backend or backends.default_backend()
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise InputError("chunk_size", f"must be an integer >= 1 (got {chunk_size!r})")
    out_dir = check_writable(out_dir)
    sys = system.build(cfg)  # the model, loaded once for the run
    # everything validated before any compile or simulation, once
    v = df if isinstance(df, P.Validated) else P.validate(df, sys)
    df = v.frame
    # chunk files are indexed by chunk; the model's digest: a changed robot model is another run
    physics = _physics_options(options, cfg)
    h = grid_hash(df.assign(_cfg=repr(cfg), _chunk=chunk_size, _model=model_digest(sys),
                            **({"_options": repr(physics)} if physics else {})))  # none: the hash of before
    grid_path = out_dir / "grid.parquet"
    if grid_path.exists():
        try:
            old = pd.read_parquet(grid_path, columns=["grid_hash"]) if _has_hash(grid_path) else None
        except Exception as e:  # a damaged grid file is bad input, never a traceback
            raise InputError("--out", f"cannot read {grid_path}: {type(e).__name__}") from None
        if old is None or old["grid_hash"].iloc[0] != h:  # no hash: an unknown run, refused too
            raise InputError("--out", f"{str(out_dir)!r} holds a different run; choose another directory or remove it")
        ran_on = _run_backend(out_dir)
        if ran_on not in (None, backend):  # the other physics: its chunks must not mix with these
            raise InputError("--backend", f"{str(out_dir)!r} was run on {ran_on}; resume it with --backend {ran_on}")
    else:
        atomic_write_parquet(df.assign(grid_hash=h, chunk_size=chunk_size, backend=backend), grid_path)
    return v, chunk_paths(out_dir, len(df), chunk_size)


def run_resumable(df: pd.DataFrame, out_dir: pathlib.Path, cfg: rollout.SimConfig = rollout.SimConfig(),
                  backend: str | None = None, chunk_size: int = 256, desc: str = "rollouts",
                  shard: tuple[int, int] = (0, 1), options: dict | None = None,
                  prepared: tuple[P.Validated, list[pathlib.Path]] | None = None) -> pd.DataFrame:
    """Run ``df`` in chunks under ``out_dir``, skipping chunks already on disk; returns the rows of
    this shard's chunks (chunk c belongs to shard c mod N), in frame order.

    N processes with shards 0/N .. N-1/N on one directory split the work without overlap.
    ``options``: the backend's keyword options (``run_frame``). ``prepared``: what ``prepare``
    returned for these arguments, when the caller has already run it.
    """
    i_shard, n_shards = shard
    v, paths = prepared or prepare(df, out_dir, cfg, chunk_size, options, backend)
    df = v.frame
    mine = [c for c in range(len(paths)) if c % n_shards == i_shard]
    total = sum(len(df.iloc[c * chunk_size:(c + 1) * chunk_size]) for c in mine)
    parts = []
    with tqdm(total=total, desc=desc, unit="rollout", disable=None, smoothing=0.05) as bar:
        for c in mine:
            path = paths[c]
            rows = v.rows(c * chunk_size, (c + 1) * chunk_size)  # its slice of the validated params
            if path.exists():
                part = pd.read_parquet(path)
                missing = [c for c in rollout.METRIC_COLUMNS if c not in part.columns]
                if missing:  # another version's metrics: resuming would mix two controllers' rows
                    raise InputError("--out", f"{path} lacks result columns {missing[:3]} (an older skinjax "
                                              "wrote it); run into a new directory")
                parts.append(part)
                bar.update(len(rows))
            else:
                start = bar.n
                part = run_frame(rows.frame, cfg, backend, progress=lambda k, s=start: bar.update(s + k - bar.n),
                                 options=options, params=rows.params)
                atomic_write_parquet(part, path)
                parts.append(part)
                bar.update(start + len(rows) - bar.n)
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
        return pd.read_parquet(pathlib.Path(out_dir) / "grid.parquet", columns=[column])[column].iloc[0]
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


def collect(out_dir: pathlib.Path) -> tuple[pd.DataFrame, int, int]:
    """All finished chunks of a run directory, in frame order: (rows, chunks done, chunks in all)."""
    out_dir = pathlib.Path(out_dir)
    grid_path = out_dir / "grid.parquet"
    if not grid_path.exists():
        raise InputError("DIR", f"{str(out_dir)!r} holds no run (no grid.parquet)")
    done = sorted((out_dir / "chunks").glob("[0-9]*.parquet"))
    whole = not done and (out_dir / "rollouts.parquet").exists()
    if whole:  # a finished run kept without its chunks (results/sweeps/)
        done = [out_dir / "rollouts.parquet"]
    if not done:
        raise InputError("DIR", f"{str(out_dir)!r} has no finished chunk yet")
    try:
        rows = pd.concat([pd.read_parquet(p) for p in done], ignore_index=True)
    except Exception as e:  # a foreign or damaged file: name it, keep everything else
        raise InputError("DIR", f"cannot read the chunks in {str(out_dir)!r} ({type(e).__name__}: {e})") from None
    g = pd.read_parquet(grid_path, columns=["chunk_size"]) if "chunk_size" in _schema(grid_path) else None
    size = int(g["chunk_size"].iloc[0]) if g is not None else len(pd.read_parquet(done[0]))
    total = -(-len(g if g is not None else pd.read_parquet(grid_path)) // size)
    return rows, (total if whole else len(done)), total


def finite_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows whose physics stayed finite (flagged rows are reported, never averaged in)."""
    return df[~df["nonfinite"].astype(bool)]

