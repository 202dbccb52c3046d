#!/usr/bin/env bash
# Case 1 four ways: the generated lattice or the settled bed, the paper's gas
# closure from the wall or the bed-surface one (the defaults are the settled
# bed and the bed surface), each change alone and both; and the default
# continued for 2 s from its committed warm start (a longer statistics
# window). The paper's setting (lattice, closure from the wall) is the run in
# results/case1/ (its raw tables are gone; its row is read from there).
# Raw tables in out/case1_variants/ (not committed; RUNS=... points
# elsewhere); results/case1_variants/ gets runs.md, runs.csv, the KS
# comparisons against the default, and flux.png.
#   results/case1_variants/make.sh            run what is missing, then the tables
#   results/case1_variants/make.sh --tables   the tables only
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${BIN:-./target/release/saltecs}
runs=${RUNS:-out/case1_variants}
dest=results/case1_variants
# label, threads, then the arguments after `scenario case1`.
variants=(
  "settled_bedsurface 2 --duration 5"
  "settled_wall 1 --duration 5 --set gas.turbulence_origin=Wall"
  "lattice_bedsurface 1 --duration 5 --set grains.bed_csv=none"
  "settled_bedsurface_warm 2 --duration 2 --from scenarios/warm/case1"
)
if [[ "${1:-}" != --tables ]]; then
  mkdir -p "$runs"
  for v in "${variants[@]}"; do
    read -r label threads args <<<"$v"
    [[ -f $runs/$label/run.json ]] && continue
    # shellcheck disable=SC2086
    $bin scenario case1 --threads "$threads" --out "$runs/$label" $args > "$runs/$label.log" 2>&1
  done
fi
for v in "${variants[@]}"; do
  read -r label _ <<<"$v"
  $bin report "$runs/$label" > /dev/null
  # The figures stay in the run folder: their links are left out.
  grep -v "^!\[" "$runs/$label/report/report.md" > "$dest/report_$label.md"
  cp "$runs/$label/run.json" "$dest/run_$label.json"
  [[ $label == settled_bedsurface ]] && continue
  $bin compare "$runs/$label" "$runs/settled_bedsurface" > "$dest/ks_${label}_vs_settled_bedsurface.md"
done
venv=target/tmp/winds-venv
[[ -x $venv/bin/python ]] || { python3 -m venv $venv; $venv/bin/pip install -q -r results/winds/requirements.txt; }
RUNS=$runs DEST=$dest $venv/bin/python - <<'PY'
import os
import sys
sys.path.insert(0, "results/winds")
from pathlib import Path
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
from make import one_run, table
root, dest = Path(os.environ["RUNS"]), Path(os.environ["DEST"])
order = ["settled_wall", "lattice_bedsurface", "settled_bedsurface", "settled_bedsurface_warm"]
rows = [{k: v for k, v in one_run(root / n, window="steady").items() if not k.startswith("_")} for n in order]
df = pd.DataFrame(rows)
df.to_csv(dest / "runs.csv", index=False, float_format="%.5g")
cols = ["run", "transport", "steady_state_s", "window_start_s", "window_end_s", "Q_kg_m_s", "Q_first_half_kg_m_s",
        "Q_second_half_kg_m_s", "airborne_mean", "bed_surface_m", "q_decay_m", "impact_n", "impact_speed_m_s",
        "impact_angle_deg", "lift_off_speed_m_s", "lift_off_angle_deg", "grain_u_1mm_m_s", "storage_1cm"]
with open(dest / "runs.md", "w") as f:
    f.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
    for _, r in df.iterrows():
        f.write("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |\n")
# The flux in 0.25 s means over each run, the warm branch after the run it continues.
fig, ax = plt.subplots(figsize=(7, 4))
for n in order:
    ts = table(root / n, "timeseries")
    t = ts.time_s + (5.0 if n.endswith("_warm") else 0.0)
    means = ts.flux_kg_m_s.groupby((t // 0.25) * 0.25 + 0.125).mean()
    ax.plot(means.index, means.values, marker=".", label=n)
ax.set_xlabel("t [s] (the warm branch from 5 s)")
ax.set_ylabel("total horizontal flux [kg/(m s)], 0.25 s means")
ax.legend()
fig.tight_layout()
fig.savefig(dest / "flux.png", dpi=110)
PY
