# Sourced by the bench scripts: strict mode, the repository root as the
# working folder, the release build, and `median` (of the numbers on stdin).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
