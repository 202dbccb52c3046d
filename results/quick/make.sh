#!/usr/bin/env bash
# The quick scene four ways: the generated lattice or the settled bed, the
# paper's gas closure from the wall or the bed-surface one (the defaults now
# are the settled bed and the bed surface), each change alone and both. Raw
# tables in out/quick_variants/ (not committed); results/quick/ gets the
# table (runs.md, runs.csv) and the KS comparisons against the paper's setting.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=./target/release/saltecs
variants=(
  "lattice_wall --set grains.bed_csv=none --set gas.turbulence_origin=Wall"
  "lattice_bedsurface --set grains.bed_csv=none"
  "settled_wall --set gas.turbulence_origin=Wall"
  "settled_bedsurface"
)
if [[ "${1:-}" != --tables ]]; then
  for v in "${variants[@]}"; do
    read -r label sets <<<"$v"
    [[ -f out/quick_variants/$label/run.json ]] && continue
    echo "$bin scenario quick --threads 1 --force --out out/quick_variants/$label $sets > out/quick_variants/$label.log 2>&1"
  done | { mkdir -p out/quick_variants; xargs -P "${JOBS:-$(nproc)}" -I{} bash -c {}; }
fi
for v in "${variants[@]}"; do
  read -r label _ <<<"$v"
  $bin report out/quick_variants/$label > /dev/null
  [[ $label == lattice_wall ]] && continue
  $bin compare out/quick_variants/$label out/quick_variants/lattice_wall > results/quick/ks_${label}_vs_lattice_wall.md
done
venv=target/tmp/winds-venv
[[ -x $venv/bin/python ]] || { python3 -m venv $venv; $venv/bin/pip install -q -r results/winds/requirements.txt; }
$venv/bin/python - <<'PY'
import sys
sys.path.insert(0, "results/winds")
from pathlib import Path
import pandas as pd
from make import one_run
root = Path("out/quick_variants")
order = ["lattice_wall", "lattice_bedsurface", "settled_wall", "settled_bedsurface"]
rows = [{k: v for k, v in one_run(root / n, window="steady").items() if not k.startswith("_")} for n in order]
df = pd.DataFrame(rows)
df.to_csv("results/quick/runs.csv", index=False, float_format="%.5g")
cols = ["run", "transport", "steady_state_s", "window_start_s", "Q_kg_m_s", "Q_first_half_kg_m_s", "Q_second_half_kg_m_s",
        "airborne_mean", "bed_surface_m", "q_decay_m", "impact_speed_m_s", "impact_angle_deg", "lift_off_speed_m_s",
        "lift_off_angle_deg"]
with open("results/quick/runs.md", "w") as f:
    f.write("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n")
    for _, r in df.iterrows():
        f.write("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |\n")
PY
