"""Chunks of a sweep as Ray core tasks (optional extra ``skinjax[ray]``).

Each task runs one missing chunk and writes it atomically into the same directory layout as the
single-process run (the directory must be visible to every node: a shared file system). One GPU
per task where the cluster has GPUs. ``address``: ``local`` starts a cluster in this process,
``auto`` joins the running one, anything else is a Ray address.
"""
from __future__ import annotations

import pathlib

import pandas as pd

from skinjax import progress
from skinjax.errors import InputError
from skinjax.sweeps import runner


def _run_chunk(rows: pd.DataFrame, cfg, backend: str, path: str, options: dict | None = None, params=None) -> int:
    part = runner.run_frame(rows, cfg, backend, options=options, params=params)
    runner.write_chunk(part, pathlib.Path(path))  # stamped with this node's code
    return len(part)


def require_ray():
    """The ``ray`` module, or the one-line error that it is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray", "Ray is not installed; pip install 'skinjax[ray]'") from None
    return ray


def run(sp, out_dir: pathlib.Path, backend: str, chunk: int, address: str = "local",
        options: dict | None = None, prepared: tuple | None = None) -> pd.DataFrame:
    """``prepared``: what ``runner.prepare`` returned for this run, when the caller has already run it."""
    ray = require_ray()
    # the grid file, its hash check and the chunk numbering are the single-process run's
    v, paths = prepared or runner.prepare(sp.validated, out_dir, sp.cfg, chunk, options, backend)
    df = v.frame
    todo = [c for c, p in enumerate(paths) if not p.exists()]
    started = not ray.is_initialized()
    if started:
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    try:
        gpus = int(ray.cluster_resources().get("GPU", 0))
        task = ray.remote(num_gpus=1 if gpus else 0, num_cpus=1, max_retries=2)(_run_chunk)
        parts = {c: v.rows(c * chunk, (c + 1) * chunk) for c in todo}  # each with its validated params
        pending = {task.remote(parts[c].frame, sp.cfg, backend, str(paths[c]), options, parts[c].params): c
                   for c in todo}
        with progress.bar(len(df), f"{sp.name} (ray)",
                          initial=len(df) - sum(len(df.iloc[c * chunk:(c + 1) * chunk]) for c in todo)) as bar:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    bar.update(ray.get(ref))
                    bar.chunk_done()
                    pending.pop(ref)
    finally:
        if started:
            ray.shutdown()
    rows, _, _ = runner.collect(out_dir)
    return rows
