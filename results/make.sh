#!/usr/bin/env bash
# Rebuilds results/ from the three case runs (raw tables stay in out/, not committed):
#   saltecs scenario case1 --duration 5 --out out/case1_5s        (commit 463b1a3)
#   saltecs scenario case1 --duration 2.0 --threads 2 --out out/case1   (commit cc1671d)
#   saltecs scenario case2 --duration 1.2 --out out/case2                (commit cc1671d)
#   saltecs scenario case3 --duration 1.2 --out out/case3                (commit cc1671d)
#   results/make.sh
set -euo pipefail
cd "$(dirname "$0")/.."
bin=./target/release/saltecs
py=python3
# Case 1: the 5 s run.
$bin report out/case1_5s
mkdir -p results/case1
rm -f results/case1/*.png
cp out/case1_5s/report/report.md out/case1_5s/report/fits.parquet out/case1_5s/report/*.png results/case1/
cp out/case1_5s/run.json out/case1_5s/scenario.ron results/case1/
for c in case2 case3; do
  $bin report out/$c
  mkdir -p results/$c
  cp out/$c/report/report.md out/$c/report/fits.parquet out/$c/report/*.png results/$c/
  cp out/$c/run.json out/$c/scenario.ron results/$c/
done
# Cases 2 and 3 (1.2 s) against the Case 1 run made with the same code (2.0 s),
# each from its own statistics start, and over the same window of the transient.
for c in case2 case3; do
  $bin compare out/$c out/case1 > results/$c/ks_vs_case1.md
  $bin compare out/$c --from 0.56 --until 1.2 out/case1 --ref-from 0.56 --ref-until 1.2 \
    > results/$c/ks_vs_case1_same_window.md
done
# Has Case 1 settled? Its last seconds cut in two halves, one against the other.
c1=out/case1_5s
start=$($py -c "import json; r=json.load(open('$c1/run.json')); print(r['statistics_start_s'] if r['statistics_start_s'] is not None else 3.0)")
end=$($py -c "import json; print(json.load(open('$c1/run.json'))['simulated_s'])")
mid=$($py -c "print(($start + $end) / 2)")
$bin compare $c1 --from "$start" --until "$mid" $c1 --ref-from "$mid" > results/case1/ks_first_vs_second_half.md
echo "halves: [$start, $mid) vs [$mid, $end]" >> results/case1/ks_first_vs_second_half.md
