#!/usr/bin/env bash
# How long a cache line takes to go from one core to the other: two threads,
# pinned to CPUs 0 and 1, pass a counter back and forth (each waits for the
# other's write, then writes). Half a round trip is one transfer, the least
# that any hand-out between two threads costs: a phase of the particle step
# opens with one (the spinner sees the job), ends with another (the leader
# sees the spinner done), and every line one thread wrote and the other reads
# next (a piece's bounds, the grains at the range's cut) is one more. It is
# a property of the machine, not of saltecs: compare it across machines.
#   bench/core_to_core.sh [N]     (N runs of 2e6 round trips, default 5; needs gcc)
set -euo pipefail
n=${1:-5}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
cat > "$dir/pp.c" <<'EOF'
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <time.h>
#define TRIPS 2000000L
static _Alignas(128) atomic_long flag;
static void pin(int cpu) {
  cpu_set_t s; CPU_ZERO(&s); CPU_SET(cpu, &s);
  pthread_setaffinity_np(pthread_self(), sizeof s, &s);
}
static void *other(void *arg) {
  (void)arg; pin(1);
  for (long i = 0; i < TRIPS; i++) {
    while (atomic_load_explicit(&flag, memory_order_acquire) != 2 * i + 1) {}
    atomic_store_explicit(&flag, 2 * i + 2, memory_order_release);
  }
  return 0;
}
int main(void) {
  pthread_t t; struct timespec a, b;
  pin(0);
  pthread_create(&t, 0, other, 0);
  clock_gettime(CLOCK_MONOTONIC, &a);
  for (long i = 0; i < TRIPS; i++) {
    atomic_store_explicit(&flag, 2 * i + 1, memory_order_release);
    while (atomic_load_explicit(&flag, memory_order_acquire) != 2 * i + 2) {}
  }
  clock_gettime(CLOCK_MONOTONIC, &b);
  pthread_join(t, 0);
  double ns = (b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec);
  printf("%.1f\n", ns / TRIPS / 2);
  return 0;
}
EOF
gcc -O2 -pthread "$dir/pp.c" -o "$dir/pp"
runs=()
for ((k = 0; k < n; k++)); do runs+=("$("$dir/pp")"); done
m=$(printf '%s\n' "${runs[@]}" | sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}')
echo "one-way line transfer, CPU 0 <-> CPU 1 [ns]: runs [${runs[*]}] median $m"
