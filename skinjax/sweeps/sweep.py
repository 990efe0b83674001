"""``skinjax sweep``: run a TOML sweep spec resumably, sharded or on a Ray cluster.

A sweep directory holds ``spec.toml`` (the spec as given), ``provenance.json`` (spec hash, git
revision, package versions, device), ``grid.parquet`` and ``chunks/NNNNN.parquet``; once every chunk
is there, ``rollouts.parquet`` (all rows in frame order). A different spec in the same directory is
refused; a killed run resumes at its first missing chunk. A damaged or foreign chunk is refused by
name before anything is written (``runner.prepare``); the provenance is written once a run is
accepted.
"""
from __future__ import annotations

import json
import os
import pathlib
import time

import numpy as np
import pandas as pd

from skinjax import defaults, files
from skinjax.errors import InputError
from skinjax.sweeps import runner, spec as S
from skinjax.sweeps.spec import Spec

DEFAULT_ROOT = pathlib.Path("runs")
OVERHEAD_S = 1.5  # decelerations at the phase ends and one reaction, typical


def _backend(name: str | None) -> str:
    from skinjax import backends

    return backends.get(name).name


def default_chunk(backend: str) -> int:
    """Rows per resumable chunk unless the run, the spec or ``--chunk-size`` says (``Backend.sweep_chunk``)."""
    from skinjax import backends

    return backends.get(backend).sweep_chunk


def slow_rows_note(plan: S.Plan) -> str | None:
    """A note when some rows' task, undisturbed, outlasts the time limit (``System.task_length_m / v +
    OVERHEAD_S`` > ``max_time_s``): those rows end timed out, counted at the limit, which understates
    their task time. bench/stalls.py found every time-out of bench/sweep.py's first 768 C rows to be
    one (v_max 0.10-0.11 m/s, still on the task's last line at 20 s)."""
    limit, length_m = plan.cfg.max_time_s, plan.system.task_length_m
    share = plan.mean("v_max_m_s", lambda v: (length_m / v + OVERHEAD_S > limit).astype(float))
    if share <= 0:
        return None
    which = (f"v_max below {length_m / (limit - OVERHEAD_S):.3g} m/s" if limit > OVERHEAD_S else "every speed")
    return (f"note: about {100 * share:.3g} % of the rows ({which}) need longer than the {limit:g} s limit "
            "undisturbed; they end timed out, counted at the limit; raise [sim] max_time_s to time them")


def estimate_s(plan: S.Plan | Spec, backend: str, options: dict | None = None) -> float:
    """Rough wall time: simulated physics steps / the backend's rate (``Backend.rate``: measured by
    bench/sweep.py where results/bench/sweep.json has it). The steps come from the plan's axes
    (``Plan.mean`` of the task time over the speeds), not from its rows."""
    from skinjax import backends

    plan = plan.plan if isinstance(plan, Spec) else plan
    cfg = plan.cfg
    length_m = plan.system.task_length_m  # the task's own (``System.task_length_m``)
    task_s = plan.mean("v_max_m_s", lambda v: np.minimum(length_m / v + OVERHEAD_S, cfg.max_time_s))
    steps = task_s * plan.n_rows * cfg.control_hz * cfg.substeps
    return steps / backends.get(backend).rate(options or {})


def machine_memory_bytes() -> int | None:
    """This machine's physical memory (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return None


def _size(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.1f} GiB" if n_bytes >= 2**30 else f"{max(1.0, n_bytes / 2**20):.0f} MiB"


def _memory_note(n_rows: int) -> str:
    """What a run of ``n_rows`` holds at its peak (``S.RUN_BYTES_PER_ROW``) beside this machine's memory."""
    have = machine_memory_bytes()
    return (f"a run holds about {_size(n_rows * S.RUN_BYTES_PER_ROW)} in memory (limit {S.MAX_ROWS} rows"
            + (f"; this machine has {_size(have)})" if have else ")"))


def _check_dir(out: pathlib.Path, sp: Spec) -> None:
    old = out / "spec.toml"
    if old.exists():
        # the text's hash alone: a spec is its text, and this one's text was just validated
        try:
            old_hash = S.text_hash(old.read_text())
        except (OSError, UnicodeDecodeError):
            old_hash = None
        if old_hash != sp.hash:
            raise InputError("--out", f"{str(out)!r} holds a different sweep; choose another directory or remove it")


def _flag(option: str) -> str:
    return "--" + option.replace("_", "-")


def _options(backend: str, options: dict | None) -> dict:
    """The backend options given (None values dropped), each one the backend takes, checked before
    anything is written (its ``Options``, and its entry's ``check_options`` against this machine)."""
    from skinjax import backends

    given = {k: v for k, v in (options or {}).items() if v is not None}
    for k in given:
        if k not in backends.options(backend):
            takes = [b for b in backends.names() if k in backends.options(b)]
            raise InputError(_flag(k), f"the {backend} backend does not take it "
                             f"({' and '.join(takes) or 'no backend'} does)")
    entry = backends.get(backend)
    try:
        entry.Options(**given)
        entry.check_options(given)
    except InputError as e:  # named by the flag the user typed
        raise InputError(_flag(e.field) if e.field in given else e.field, e.reason) from None
    return given


def resume_options(out_dir: pathlib.Path, sp: Spec, backend: str, chunk: int, opts: dict) -> dict:
    """``opts`` with the stepping: asked for, else the run's own when ``out_dir`` holds a run of this
    spec begun with the other one (found by its hash: a run begun before adaptive became the default
    resumes as it began, and says so), else the backend's default (``backends.default_stepping``)."""
    from skinjax import backends

    if "stepping" in opts:
        return opts
    default = backends.default_stepping(backend, opts)
    was = runner._grid_value(out_dir, "grid_hash") if (out_dir / "grid.parquet").exists() else None
    if was is not None and runner.run_hash(sp.frame, sp.cfg, chunk, {**opts, "stepping": default},
                                           sp.system, backend=backend) != was:
        for other in (s for s in defaults.STEPPINGS if s != default):
            if runner.run_hash(sp.frame, sp.cfg, chunk, {**opts, "stepping": other}, sp.system,
                               backend=backend) == was:
                print(f"{out_dir}: resuming with --stepping {other}, the stepping this run began with")
                return {**opts, "stepping": other}
    return {**opts, "stepping": default}


def _check_memory(n_rows: int) -> None:
    """A run this machine cannot hold is refused before it starts (``S.RUN_BYTES_PER_ROW``)."""
    need, have = n_rows * S.RUN_BYTES_PER_ROW, machine_memory_bytes()
    if have is not None and need > have:
        raise InputError("axes", f"{n_rows} rows hold about {_size(need)} in memory, more than this "
                                 f"machine's {_size(have)}; split the sweep")


def _wall_parts(prov_path: pathlib.Path) -> list[float]:
    """The wall time of each earlier invocation of a run, from its provenance (older ones recorded
    only ``wall_s``; none: a new run)."""
    try:
        old = json.loads(prov_path.read_text())
    except (OSError, ValueError):
        return []
    parts = old.get("wall_s_parts", [old["wall_s"]] if "wall_s" in old else [])
    return [float(x) for x in parts if isinstance(x, (int, float))]


def _chunk_splits(prov_path: pathlib.Path) -> list[dict]:
    """The per-chunk splits an earlier invocation of the run recorded (``chunks``; none: a new run)."""
    try:
        old = json.loads(prov_path.read_text()).get("chunks", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [c for c in old if isinstance(c, dict)] if isinstance(old, list) else []


def run(spec_path: str, out: str | None = None, backend: str | None = None, shard: str | None = None,
        dry_run: bool = False, ray: str | None = None, chunk_size: int | None = None,
        options: dict | None = None) -> pd.DataFrame | None:
    """Validate, then run (or resume) a sweep. Returns this process's rows (None for a dry run).
    ``options``: backend options (``workers`` for MuJoCo C; ``impl``, ``solver_iterations``,
    ``ls_iterations`` for MJX); those that change the physics are part of the run's hash.
    A dry run counts the rows from the spec's axes and checks its values on at most
    ``S.PROBE_ROWS`` rows (``S.check``), so its memory does not grow with the sweep."""
    plan = S.load_plan(spec_path)
    b = _backend(backend)
    opts = _options(b, options)
    i, n = runner.parse_shard(shard)
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise InputError("--chunk-size", f"must be an integer >= 1 (got {chunk_size!r}); "
                                         "leave it out for the run's or the backend's")
    out_dir = pathlib.Path(out) if out else DEFAULT_ROOT / plan.name
    n_rows = plan.n_rows
    # asked for, else the run's being resumed (its spec is this one: _check_dir), else the spec's,
    # else the backend's
    chunk = chunk_size or runner.run_chunk_size(out_dir) or plan.chunk_size or min(default_chunk(b), n_rows)
    n_chunks = -(-n_rows // chunk)
    if dry_run:
        checked = S.check(plan)
        mine = len(range(i, n_chunks, n))
        from skinjax import backends

        stepping = opts.get("stepping") or backends.default_stepping(b, opts)
        est = estimate_s(plan, b, {**opts, "stepping": stepping}) * mine / n_chunks
        print(S.describe(plan))
        print(f"{n_rows} rollouts in {n_chunks} chunks of {chunk}; shard {i}/{n} runs {mine} chunks;"
              f" estimated {est / 60:.1f} min on {b} with {stepping} stepping here (rough: a measured rate,"
              " a typical task time);"
              f" {_memory_note(n_rows)}; results would go to {out_dir}")
        print(f"values: {checked}")
        for line in S.coverage_lines(plan):
            print(line)
        note = slow_rows_note(plan)
        if note:
            print(note)
        S.check_rows(plan)  # a run of it would be refused: said after the count
        _check_memory(n_rows)
        return None
    S.check_rows(plan)
    _check_memory(n_rows)
    sp = S.build(plan)
    opts = resume_options(out_dir, sp, b, chunk, opts)
    if ray is not None:
        from skinjax.sweeps import ray_runner

        ray_runner.require_ray()
    # one writer per directory (per shard), from its first check to the end; a second is refused
    with runner.run_lock(out_dir, (i, n)):
        return _run_locked(spec_path, out, backend, shard, ray, plan, sp, b, opts, i, n, chunk, out_dir)


def _run_locked(spec_path, out, backend, shard, ray, plan, sp, b, opts, i, n, chunk, out_dir):
    """``run`` once it holds its directory's lock (``runner.run_lock``)."""
    if ray is not None:
        from skinjax.sweeps import ray_runner
    _check_dir(out_dir, sp)
    # another run there, another backend's, or a damaged or foreign chunk is refused before anything
    # is written (spec, provenance, grid)
    prepared = runner.prepare(sp.validated, out_dir, sp.cfg, chunk, opts, b, sp.system)  # validated by the spec
    files.atomic_write_text(sp.text, out_dir / "spec.toml")
    tag = "" if n == 1 else f"-shard{i}of{n}"
    command = " ".join(["skinjax sweep", str(spec_path)] + (["--out", str(out)] if out else [])
                       + (["--backend", b] if backend else []) + (["--shard", shard] if shard else [])
                       + ["--chunk-size", str(chunk)] + (["--ray", ray] if ray is not None else [])
                       + [f"{_flag(k)}={v}" for k, v in opts.items()])
    prov_path = out_dir / f"provenance{tag}.json"
    parts = _wall_parts(prov_path)  # the wall time of each earlier invocation of this run (a resume's)
    chunks = _chunk_splits(prov_path)  # where each chunk's time went, earlier invocations' too
    prov = S.provenance(sp, b) | {"shard": f"{i}/{n}", "chunk_size": chunk, "backend_options": opts,
                                  "command": command, "git_revision": runner.git_revision(), "chunks": chunks}
    files.atomic_write_text(S.dumps(prov), prov_path)
    t0 = time.perf_counter()

    def record_wall(done: bool) -> None:  # wall_s: all invocations; wall_s_parts: each one's own
        mine = round(time.perf_counter() - t0, 1)
        prov.update(wall_s=round(sum(parts) + mine, 1), wall_s_parts=[*parts, mine], interrupted=not done)
        files.atomic_write_text(S.dumps(prov), prov_path)

    def record_chunk(split: dict) -> None:  # as each chunk is written (runner.chunk_timing)
        chunks.append({"invocation": len(parts), **split})
        files.atomic_write_text(S.dumps(prov), prov_path)

    try:
        if ray is not None:
            rows = ray_runner.run(sp, out_dir, b, chunk, address=ray, options=opts, prepared=prepared)
        else:
            rows = runner.run_resumable(sp.frame, out_dir, sp.cfg, b, chunk_size=chunk, desc=sp.name,
                                        shard=(i, n), options=opts, prepared=prepared, on_chunk=record_chunk)
    except BaseException:  # a kill (Ctrl-C) or a failure: the part that ran still counts
        record_wall(False)
        raise
    record_wall(True)
    finish(out_dir)
    note = slow_rows_note(plan)
    if note:  # after the work: what the results mean, not a refusal
        print(note)
    return rows


def finish(out_dir: pathlib.Path) -> bool:
    """Write ``rollouts.parquet`` once every chunk is there (any shard may be the last)."""
    rows, done, total = runner.collect(out_dir)
    if done < total:
        print(f"{done}/{total} chunks done in {out_dir}; run the other shards, then `skinjax pareto {out_dir}`")
        return False
    files.atomic_write_parquet(rows, out_dir / "rollouts.parquet")
    flagged = int(rows["nonfinite"].astype(bool).sum())
    print(f"wrote {len(rows)} rollouts to {out_dir / 'rollouts.parquet'}"
          + (f" ({flagged} non-finite, flagged)" if flagged else ""))
    return True
