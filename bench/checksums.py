"""The cost of a chunk's integrity checks (issue 42, docs/method.md §16.3) on a 262,144-row chunk
(an MJX sweep's chunk, ``backends.MJX.sweep_chunk``): writing with page checksums and the digest of its
rows (``files.atomic_write_parquet``) against the plain parquet write it replaced, and reading with
both verified (``files.read_parquet``) against a plain ``pandas.read_parquet``; plus what a resume's
check of a chunk costs now (read through, ``runner.check_chunks(verify=True)``) against the footer
read it was. The rows are real: those of results/sweeps/sampled_gpu_74k, drawn with replacement.
Median of ``--repeats`` runs each, on a warm page cache; writes results/bench/checksums.json.

    python bench/checksums.py --repeats 7
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

import numpy as np
import pandas as pd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section

from skinjax import files
from skinjax.sweeps import runner

ROOT = pathlib.Path(__file__).resolve().parents[1]
ROWS = 262_144


def chunk_rows(n: int, seed: int = 0) -> pd.DataFrame:
    src = files.read_parquet(ROOT / "results" / "sweeps" / "sampled_gpu_74k" / "rollouts.parquet")
    idx = np.random.default_rng(seed).integers(0, len(src), n)
    return src.iloc[idx].reset_index(drop=True)


def median_s(fn, repeats: int) -> float:
    return medians_s([fn], repeats)[0]


def medians_s(fns, repeats: int) -> list[float]:
    """Each function's median wall time, the functions run in turn within each repeat (so a load that
    comes and goes weighs on them alike)."""
    ts = [[] for _ in fns]
    for _ in range(repeats):
        for t, fn in zip(ts, fns):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [float(np.median(t)) for t in ts]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=ROWS)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = chunk_rows(args.rows)
    meta = {runner.CODE_KEY: runner.code_digest()}
    with tempfile.TemporaryDirectory(prefix="skinjax-bench-checksums-") as tmp:
        plain, checked = pathlib.Path(tmp) / "plain.parquet", pathlib.Path(tmp) / "checked.parquet"

        def write_plain():  # the writer before: the table with its metadata, no checksums, no digest
            table = pa.Table.from_pandas(df, preserve_index=False)
            table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                                   **{k.encode(): v.encode() for k, v in meta.items()}})
            files.atomic_write(plain, lambda t: pq.write_table(table, t))

        def write_checked():
            files.atomic_write_parquet(df, checked, metadata=meta)

        def write_crc():  # page checksums alone, no digest
            table = pa.Table.from_pandas(df, preserve_index=False)
            files.atomic_write(plain, lambda t: pq.write_table(table, t, write_page_checksum=True))

        table = pa.Table.from_pandas(df, preserve_index=False)
        w_crc, w_plain, w_checked = medians_s([write_crc, write_plain, write_checked], args.repeats)
        digest_s = median_s(lambda: files.rows_digest(table), args.repeats)
        r_plain, r_checked, r_crc = medians_s(
            [lambda: pd.read_parquet(plain), lambda: files.read_parquet(checked),
             lambda: pq.read_table(checked, page_checksum_verification=True).to_pandas()], args.repeats)
        footer = median_s(lambda: pq.ParquetFile(checked).metadata, args.repeats)
        columns = list(df.columns)
        resume_check = median_s(lambda: runner.check_chunks([checked], columns, len(df), len(df), verify=True),
                                args.repeats)
        assert files.read_parquet(checked).equals(pd.read_parquet(plain))
        sizes = {"plain_bytes": os.path.getsize(plain), "checked_bytes": os.path.getsize(checked)}

    def pct(a: float, b: float) -> float:
        return round(100 * (b - a) / a, 1)

    out = {
        "device": device_info(),
        "command": "python bench/checksums.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "chunk": {"rows": len(df), "columns": len(df.columns), **sizes},
        "repeats": args.repeats,
        "load_average_1min": round(os.getloadavg()[0], 2),  # other work on the machine meanwhile
        "write": {"plain_wall_s": round(w_plain, 4), "checked_wall_s": round(w_checked, 4),
                  "cost_ms": round(1e3 * (w_checked - w_plain), 1), "cost_pct": pct(w_plain, w_checked),
                  "page_checksums_only_wall_s": round(w_crc, 4), "digest_ms": round(1e3 * digest_s, 1)},
        "read": {"plain_wall_s": round(r_plain, 4), "checked_wall_s": round(r_checked, 4),
                 "cost_ms": round(1e3 * (r_checked - r_plain), 1), "cost_pct": pct(r_plain, r_checked),
                 "page_checksums_only_wall_s": round(r_crc, 4)},
        "resume_check": {"footer_wall_s": round(footer, 5), "read_through_wall_s": round(resume_check, 4),
                         "note": "a resume's check of one chunk already there: the footer before, the whole "
                                 "chunk read through and verified now"},
    }
    path = write_section(RESULTS / "checksums.json", "cpu", out)
    print(f"{len(df)} rows x {len(df.columns)} columns; write {1e3 * w_plain:.0f} -> {1e3 * w_checked:.0f} ms "
          f"(+{out['write']['cost_ms']:.0f} ms, {out['write']['cost_pct']:+.1f} %; digest {1e3 * digest_s:.0f} ms); "
          f"read {1e3 * r_plain:.0f} -> {1e3 * r_checked:.0f} ms (+{out['read']['cost_ms']:.0f} ms, "
          f"{out['read']['cost_pct']:+.1f} %); resume check {1e3 * footer:.1f} -> {1e3 * resume_check:.0f} ms; "
          f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
