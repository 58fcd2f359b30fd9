#!/usr/bin/env bash
# The runtime's figures for the README (issue 15), in one go: the criterion benches of the
# step (parts, floor, float32), of batched evaluation and of the controller tick, the per-call
# medians of a step's parts and of a batched group (examples/batch_probe), and the tail with
# and without the real-time setup (examples/tail_latency), and batched evaluation from Python
# (bench/batch_python.py). Output: docs/results/runtime/.
# On a shared machine, compare ratios within this run, not figures across runs.
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/results/runtime
mkdir -p "$out"
{
  echo "# $(date -u +%FT%TZ) $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2)"
  lscpu | grep -E 'L1d|L2|L3|^CPU\(s\)|Thread' || true
  uptime
} > "$out/machine.txt"
cargo bench -p fabric-core --bench policy --bench batch --bench controller 2>&1 | grep -v '^\s*$' > "$out/criterion.txt"
python3 bench/criterion_summary.py > "$out/criterion_summary.txt"
cargo run -q --release -p fabric-core --example batch_probe > "$out/batch_probe.txt"
cargo run -q --release -p fabric-core --example tail_latency -- "${TAIL_STEPS:-1000000}" - controller > "$out/tail_controller.txt" 2>&1
for kind in ngf nn; do python3 bench/batch_python.py --kind "$kind"; done > "$out/batch_python.txt"
cat "$out/criterion_summary.txt" "$out/batch_probe.txt" "$out/tail_controller.txt" "$out/batch_python.txt"
