"""Does a sweep's last, shorter chunk compile again (issue 43's 257 s against 175 s)? MJX at a tiny
size on this host: ``--rows`` rows in chunks of ``--chunk``, run through the sweep's chunk loop
(``runner.run_resumable``) once as before the padding (each chunk its own shapes) and once as now
(the last chunk padded to the first's), each chunk's split printed (``runner.chunk_timing``), the
rows of the two compared bit for bit. Run it in a fresh process per case so the in-process jit cache
starts empty; ``JAX_COMPILATION_CACHE_DIR`` a fresh directory to see cold compiles.

    JAX_PLATFORMS=cpu JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --pad 0 --out /tmp/a
    JAX_PLATFORMS=cpu JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --pad 1 --out /tmp/b

On a GPU (``--workload sweep``: bench/sweep.py's mixed workload, a 20 s limit), the split before and
after the padding on the same card, each case a fresh process and cache, one 262,144-row chunk and
a 131,072-row last chunk (the issue's case; about 9 min each on an H100, so each its own call):

    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --workload sweep --rows 393216 \
        --chunk 262144 --max-time 20 --stepping adaptive --pad 0 --out $OUT/before
    JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --workload sweep --rows 393216 \
        --chunk 262144 --max-time 20 --stepping adaptive --pad 1 --out $OUT/after
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import pandas as pd

from skinjax import params as P, rollout
from skinjax.sweeps import runner


def frame(rows: int, workload: str = "tiny") -> pd.DataFrame:
    if workload == "sweep":
        import sys

        sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
        from sweep import workload as mixed

        return mixed(rows)
    df = P.grid(policy=["effective_mass"], reaction=["stop", "avoid"], scenario=["+y:lower", "+y:hand"],
                trigger_progress=0.2)
    return pd.concat([df] * -(-rows // len(df)), ignore_index=True).iloc[:rows]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=6)
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--max-time", type=float, default=0.5)
    ap.add_argument("--stepping", default="uniform")
    ap.add_argument("--pad", type=int, default=1, help="0: each chunk its own shapes (before the padding)")
    ap.add_argument("--workload", choices=("tiny", "sweep"), default="tiny")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg = rollout.SimConfig(max_time_s=a.max_time)
    if not a.pad:  # before: the chunk loop sized each chunk's shapes by its own rows
        run_frame = runner.run_frame
        runner.run_frame = lambda *x, shape_rows=None, **k: run_frame(*x, **k)
    chunks = []
    t0 = time.perf_counter()
    rows = runner.run_resumable(frame(a.rows, a.workload), pathlib.Path(a.out), cfg, "mjx", chunk_size=a.chunk,
                                options={"stepping": a.stepping}, on_chunk=chunks.append)
    wall = time.perf_counter() - t0
    for c in chunks:
        print(json.dumps(c), flush=True)
    print(json.dumps({"pad": a.pad, "wall_s": round(wall, 1), "rows": len(rows)}))


if __name__ == "__main__":
    main()
