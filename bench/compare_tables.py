#!/usr/bin/env python3
"""Compares every table of two saltecs run folders row for row.

Usage: compare_tables.py RUN_A RUN_B

Each table (a folder of Parquet parts) is read part by part in order; the rows
must be the same values in the same order, except `particle_steps_per_s`
(wall-clock speed, the one column that differs between identical runs).
Prints one line per table and exits 1 on the first difference.
"""
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pyarrow as pa

SKIP = {"particle_steps_per_s"}


def table(run: Path, name: str) -> pa.Table:
    parts = sorted((run / name).glob("part-*.parquet"))
    if not parts:
        return None
    t = pa.concat_tables([pq.read_table(p) for p in parts])
    return t.select([c for c in t.column_names if c not in SKIP])


def main() -> int:
    a, b = Path(sys.argv[1]), Path(sys.argv[2])
    names = sorted({p.name for r in (a, b) for p in r.iterdir() if p.is_dir() and any(p.glob("part-*.parquet"))})
    bad = 0
    for name in names:
        ta, tb = table(a, name), table(b, name)
        if ta is None or tb is None:
            print(f"{name}: only in {'the first' if tb is None else 'the second'} run")
            bad += 1
            continue
        if ta.num_rows != tb.num_rows:
            print(f"{name}: {ta.num_rows} rows against {tb.num_rows}")
            bad += 1
            continue
        same = True
        for col in ta.column_names:
            ca, cb = ta.column(col).combine_chunks(), tb.column(col).combine_chunks()
            if pa.types.is_dictionary(ca.type):
                ca, cb = ca.cast(pa.string()), cb.cast(pa.string())
            if not ca.equals(cb):
                la, lb = ca.to_pylist(), cb.to_pylist()
                k = next(i for i, (x, y) in enumerate(zip(la, lb)) if not (x == y or (x != x and y != y)))
                print(f"{name}: column {col} first differs at row {k}: {la[k]!r} against {lb[k]!r}")
                same = False
                break
        if same:
            print(f"{name}: {ta.num_rows} rows, identical")
        else:
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
