"""Two runs' results compared column by column, bit for bit (writes a section of results/bench/same_results.json).

A refactor must not change a result: run the same command on the tree before and after (or compare
with a committed run), then compare every table both runs wrote. Parquet and CSV tables are compared
column by column: the same columns, the same dtypes and the same bits (NaN equal to NaN, -0.0 not
equal to 0.0); other files (report.md, figures) are listed, not compared (they carry dates and wall
times). Exit 1 if any table differs.

    python bench/same_results.py --section reproduce runs/before/paper runs/after/paper
    python bench/same_results.py --section speed_region results/sweeps/speed_region /tmp/after/speed_region \\
        --ignore chunks
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np
import pandas as pd

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, write_section


def _read(path: pathlib.Path) -> pd.DataFrame:
    return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path, keep_default_na=False)


def _same_bits(a: pd.Series, b: pd.Series) -> bool:
    if a.dtype != b.dtype:
        return False
    x, y = a.to_numpy(), b.to_numpy()
    if x.dtype.kind in "fc":  # the bytes: NaN equals NaN, -0.0 differs from 0.0
        return x.tobytes() == y.tobytes()
    return bool(np.all((x == y) | (pd.isna(x) & pd.isna(y))))


def compare(a_dir: pathlib.Path, b_dir: pathlib.Path, ignore: tuple[str, ...] = ()) -> dict:
    tables = lambda d: {p.relative_to(d).as_posix() for p in d.rglob("*") if p.suffix in (".parquet", ".csv")
                        and not any(part in ignore for part in p.relative_to(d).parts)}
    ta, tb = tables(a_dir), tables(b_dir)
    out = {"only_in_a": sorted(ta - tb), "only_in_b": sorted(tb - ta), "tables": {}}
    for rel in sorted(ta & tb):
        a, b = _read(a_dir / rel), _read(b_dir / rel)
        res = {"rows": [len(a), len(b)], "columns": len(a.columns)}
        if list(a.columns) != list(b.columns) or len(a) != len(b):
            res["differs"] = {"columns_only_in_a": sorted(set(a.columns) - set(b.columns)),
                              "columns_only_in_b": sorted(set(b.columns) - set(a.columns))}
        else:
            bad = [c for c in a.columns if not _same_bits(a[c].reset_index(drop=True), b[c].reset_index(drop=True))]
            if bad:
                res["differs"] = {"columns": bad}
        out["tables"][rel] = res
    out["identical"] = not out["only_in_a"] and not out["only_in_b"] and not any(
        "differs" in r for r in out["tables"].values())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="one run's directory (e.g. the committed one, or the before tree's)")
    ap.add_argument("b", help="the other run's directory")
    ap.add_argument("--section", required=True, help="the section of --out this comparison fills")
    ap.add_argument("--ignore", action="append", default=[], help="a path part to skip (e.g. chunks)")
    ap.add_argument("--note", default="", help="what was run to make the two directories")
    ap.add_argument("--out", default=str(RESULTS / "same_results.json"))
    args = ap.parse_args()
    res = compare(pathlib.Path(args.a), pathlib.Path(args.b), tuple(args.ignore))
    res = {"a": args.a, "b": args.b, "note": args.note, **res}
    n_cols = sum(r["columns"] for r in res["tables"].values())
    print(f"{'identical' if res['identical'] else 'DIFFERENT'}: {len(res['tables'])} tables, {n_cols} columns "
          f"({args.a} vs {args.b})")
    for rel, r in res["tables"].items():
        if "differs" in r:
            print(f"  {rel}: {r['differs']}")
    write_section(pathlib.Path(args.out), args.section, res)
    return 0 if res["identical"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
