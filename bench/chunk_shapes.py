"""Does a sweep's last, shorter chunk compile again (issue 43's 257 s against 175 s)? MJX at a tiny
size on this host: ``--rows`` rows in chunks of ``--chunk``, run through the sweep's chunk loop
(``runner.run_resumable``) once as before the padding (each chunk its own shapes) and once as now
(the last chunk padded to the first's), each chunk's split printed (``runner.chunk_timing``), the
rows of the two compared bit for bit. Run it in a fresh process per case so the in-process jit cache
starts empty; ``JAX_COMPILATION_CACHE_DIR`` a fresh directory to see cold compiles.

    JAX_PLATFORMS=cpu JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --pad 0 --out /tmp/a
    JAX_PLATFORMS=cpu JAX_COMPILATION_CACHE_DIR=$(mktemp -d) python bench/chunk_shapes.py --pad 1 --out /tmp/b
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import pandas as pd

from skinjax import params as P, rollout
from skinjax.sweeps import runner


def frame(rows: int) -> pd.DataFrame:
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
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg = rollout.SimConfig(max_time_s=a.max_time)
    if not a.pad:  # before: the chunk loop sized each chunk's shapes by its own rows
        run_frame = runner.run_frame
        runner.run_frame = lambda *x, shape_rows=None, **k: run_frame(*x, **k)
    chunks = []
    t0 = time.perf_counter()
    rows = runner.run_resumable(frame(a.rows), pathlib.Path(a.out), cfg, "mjx", chunk_size=a.chunk,
                                options={"stepping": a.stepping}, on_chunk=chunks.append)
    wall = time.perf_counter() - t0
    for c in chunks:
        print(json.dumps(c), flush=True)
    print(json.dumps({"pad": a.pad, "wall_s": round(wall, 1), "rows": len(rows)}))


if __name__ == "__main__":
    main()
