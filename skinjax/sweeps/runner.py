"""Resumable, chunked execution of a parameter frame; every chunk is written atomically.

A run directory holds ``grid.parquet`` (the full parameter frame, with a content hash) and
``chunks/NNNNN.parquet``. Restarting with the same grid skips finished chunks; a different
grid in the same directory is refused rather than mixed in.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import tempfile

import pandas as pd
from tqdm.auto import tqdm

from skinjax import backends, params as P, rollout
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


def run_frame(df: pd.DataFrame, cfg: rollout.SimConfig = rollout.SimConfig(),
              backend: str | None = None) -> pd.DataFrame:
    """Run every row of a parameter frame; returns the frame with metric columns appended."""
    prm = P.to_params(df)
    res = backends.run(prm, cfg, backend=backend)
    return pd.concat([P.table(df).reset_index(drop=True), pd.DataFrame(rollout.results(res.state, prm))], axis=1)


def run_resumable(df: pd.DataFrame, out_dir: pathlib.Path, cfg: rollout.SimConfig = rollout.SimConfig(),
                  backend: str | None = None, chunk_size: int = 256, desc: str = "rollouts") -> pd.DataFrame:
    """Run ``df`` in chunks under ``out_dir``, skipping chunks already on disk; returns all rows."""
    out_dir = check_writable(out_dir)
    df = P.table(df).reset_index(drop=True)
    P.to_params(df)  # validate everything before any compile or simulation
    h = grid_hash(df.assign(_cfg=repr(cfg)))
    grid_path = out_dir / "grid.parquet"
    if grid_path.exists():
        old = pd.read_parquet(grid_path)
        if "grid_hash" in old and old["grid_hash"].iloc[0] != h:
            raise InputError("--out", f"{str(out_dir)!r} holds a different run; choose another directory or remove it")
    atomic_write_parquet(df.assign(grid_hash=h), grid_path)
    chunk_dir = out_dir / "chunks"
    n_chunks = -(-len(df) // chunk_size)
    parts = []
    with tqdm(total=len(df), desc=desc, unit="rollout", disable=None) as bar:
        for c in range(n_chunks):
            path = chunk_dir / f"{c:05d}.parquet"
            rows = df.iloc[c * chunk_size:(c + 1) * chunk_size]
            if path.exists():
                parts.append(pd.read_parquet(path))
            else:
                part = run_frame(rows, cfg, backend)
                atomic_write_parquet(part, path)
                parts.append(part)
            bar.update(len(rows))
    return pd.concat(parts, ignore_index=True)


def finite_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows whose physics stayed finite (flagged rows are reported, never averaged in)."""
    return df[~df["nonfinite"].astype(bool)]

