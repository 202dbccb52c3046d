#!/usr/bin/env python3
"""How soon perturbed copies of one state become independent runs.

Usage: decorrelation.py SWEEP_FOLDER [VARIANT_PREFIX]

Reads the time series of the copies `<variant>_c1`, `_c2`, ... of one variant
of a `saltecs sweep --from --seeds N` (default: the first variant folder) and
prints, per 20 ms bin of time since the branch, the rms difference of the
total mass flux between every pair of copies, divided by sqrt(2) times the
flux's standard deviation over the copies' last 0.3 s (what two independent
samples differ by): 0 while the copies still follow one trajectory, about 1
once they are independent.
"""
import itertools
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def series(run: Path):
    parts = sorted((run / "timeseries").glob("part-*.parquet"))
    t = pa.concat_tables([pq.read_table(p, columns=["time_s", "flux_kg_m_s"]) for p in parts])
    return t.column("time_s").to_numpy(), t.column("flux_kg_m_s").to_numpy()


def main() -> None:
    sweep = Path(sys.argv[1])
    prefix = sys.argv[2] if len(sys.argv) > 2 else sorted(p.name for p in sweep.glob("v00_*_c1"))[0][:-3]
    runs = sorted(sweep.glob(f"{prefix}_c*"))
    data = [series(r) for r in runs]
    t = data[0][0]
    n = min(len(d[1]) for d in data)
    t, q = t[:n], np.array([d[1][:n] for d in data])
    late = t > t[-1] - 0.3
    scale = np.sqrt(2.0) * q[:, late].std(ddof=1)
    print(f"{sweep.name}/{prefix}: {len(runs)} copies; flux sd over the last 0.3 s {q[:, late].std(ddof=1):.4f} kg/(m s)")
    print("| t since branch [s] | rms difference between copies / (sqrt 2 sd) |")
    print("|---|---|")
    edges = np.arange(0.0, t[-1] + 1e-9, 0.02)
    for a, b in zip(edges[:-1], edges[1:]):
        m = (t >= a) & (t < b)
        diffs = [np.sqrt(np.mean((q[i, m] - q[j, m]) ** 2)) for i, j in itertools.combinations(range(len(runs)), 2)]
        print(f"| {a:.2f}-{b:.2f} | {np.mean(diffs) / scale:.3f} |")


if __name__ == "__main__":
    main()
