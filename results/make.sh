#!/usr/bin/env bash
# Rebuilds results/ from the three case runs (raw tables stay in out/, not committed):
#   saltecs scenario case1 --duration 2.0 --threads 2 --out out/case1
#   saltecs scenario case2 --duration 1.2 --out out/case2
#   saltecs scenario case3 --duration 1.2 --out out/case3
#   results/make.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bin=./target/release/saltecs
for c in case1 case2 case3; do
  $bin report out/$c
  mkdir -p results/$c
  cp out/$c/report/report.md out/$c/report/fits.parquet out/$c/report/*.png results/$c/
  cp out/$c/run.json out/$c/scenario.ron results/$c/
done
# Cases 2 and 3 against Case 1, each from its own statistics start, and over
# the same window of the (still decaying) transient.
for c in case2 case3; do
  $bin compare out/$c out/case1 > results/$c/ks_vs_case1.md
  $bin compare out/$c --from 0.56 --until 1.2 out/case1 --ref-from 0.56 --ref-until 1.2 \
    > results/$c/ks_vs_case1_same_window.md
done
# Has Case 1 settled? Its statistics window cut in two halves, one against the other.
start=$(python3 -c "import json; print(json.load(open('out/case1/run.json'))['statistics_start_s'])")
end=$(python3 -c "import json; print(json.load(open('out/case1/run.json'))['simulated_s'])")
mid=$(python3 -c "print(($start + $end) / 2)")
$bin compare out/case1 --from "$start" --until "$mid" out/case1 --ref-from "$mid" > results/case1/ks_first_vs_second_half.md
echo "halves: [$start, $mid) vs [$mid, $end]" >> results/case1/ks_first_vs_second_half.md
