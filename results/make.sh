#!/usr/bin/env bash
# Rebuilds results/ from the three case runs (raw tables stay in out/, not committed),
# all at commit e629e87 (the later commits up to the one that wrote this are
# byte-identical on the cases' short runs), one core each, side by side:
#   saltecs scenario case1 --duration 5 --out out/case1_5s --threads 1
#   saltecs scenario case2 --duration 5 --out out/case2_5s --threads 1
#   saltecs scenario case3 --duration 8 --out out/case3_8s --threads 1
#   results/make.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bin=./target/release/saltecs
py=python3
json() { $py -c "import json; r=json.load(open('$1/run.json')); print(r['$2'])"; }
run_of() { case $1 in case3) echo out/case3_8s ;; *) echo out/${1}_5s ;; esac; }
for c in case1 case2 case3; do
  run=$(run_of $c)
  $bin report $run
  mkdir -p results/$c
  rm -f results/$c/*.png results/$c/ks_*.md
  cp $run/report/report.md $run/report/fits.parquet $run/report/*.png results/$c/
  cp $run/run.json $run/scenario.ron results/$c/
  # Has it settled? Its statistics window cut in two halves, one against the other.
  start=$(json $run statistics_start_s)
  end=$(json $run simulated_s)
  mid=$($py -c "print(round(($start + $end) / 2, 6))")
  $bin compare $run --from "$start" --until "$mid" $run --ref-from "$mid" > results/$c/ks_first_vs_second_half.md
  echo "halves: [$start, $mid) vs [$mid, $end]" >> results/$c/ks_first_vs_second_half.md
done
# Cases 2 and 3 against Case 1, each from its own steady state to its end;
# Case 2 also over the same window as Case 1 (from the later of the two
# steady states to 5 s; Case 3 runs to 8 s because it relaxes more slowly).
for c in case2 case3; do
  $bin compare $(run_of $c) out/case1_5s > results/$c/ks_vs_case1.md
done
latest=$($py -c "
import json
print(max(json.load(open(f'out/{c}_5s/run.json'))['statistics_start_s'] for c in ('case1', 'case2')))")
$bin compare out/case2_5s --from "$latest" out/case1_5s --ref-from "$latest" > results/case2/ks_vs_case1_same_window.md
echo "window: [$latest, 5.0] s in both runs" >> results/case2/ks_vs_case1_same_window.md
