#!/usr/bin/env bash
# Puts `intersync bench latency` beside `cyclictest` on this box, in one run: alternating
# rounds of each with the same interval, priority and CPU, then the average and p99
# wake-up latency of both and their ratio.
#   tools/compare_cyclictest.sh [SECONDS_PER_ROUND] [ROUNDS] [CPU]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-10}; rounds=${2:-3}; cpu=${3:-1}; hist=20000
command -v cyclictest >/dev/null || { echo "cyclictest not found: apt-get install rt-tests" >&2; exit 1; }
bin=target/release/intersync
[ -x "$bin" ] || cargo build --release --quiet
out=$(mktemp -d)
for r in $(seq 1 "$rounds"); do
  cyclictest -m -p 80 -a "$cpu" -i 1000 -h "$hist" -D "$secs" -q > "$out/cyclictest.$r" 2>&1
  "$bin" bench latency --duration "$secs" --interval-us 1000 --prio 80 --cpu "$cpu" --histogram "$hist" > "$out/intersync.$r" 2>&1
done
python3 - "$out" "$rounds" <<'PY'
import sys, glob
out, rounds = sys.argv[1], int(sys.argv[2])
def stats(files):
    """Merged histogram of the rounds: cycles, mean (from each round's exact average), p99, overflows."""
    bins, over, total, weighted = {}, 0, 0, 0.0
    for f in files:
        n_round = avg_round = 0
        for line in open(f):
            p = line.split()
            if len(p) == 2 and p[0].isdigit() and p[1].isdigit():
                bins[int(p[0])] = bins.get(int(p[0]), 0) + int(p[1])
                n_round += int(p[1])
            elif line.startswith("# Histogram Overflows:"):
                over += int(line.split(":")[1]); n_round += int(line.split(":")[1])
            elif line.startswith("# Avg Latencies:"):
                avg_round = int(line.split(":")[1])
        total += n_round; weighted += avg_round * n_round
    seen, p99 = 0, None
    for k in sorted(bins):
        seen += bins[k]
        if p99 is None and seen >= 0.99 * total:
            p99 = k
    return total, weighted / max(1, total), p99, over
rows = {name: stats(sorted(glob.glob(f"{out}/{name}.*"))) for name in ("cyclictest", "intersync")}
print(f"{'':12} {'cycles':>8} {'avg µs':>8} {'p99 µs':>8} {'overflows':>9}")
for name, (n, avg, p99, over) in rows.items():
    print(f"{name:12} {n:8d} {avg:8.1f} {p99 if p99 is not None else 'n/a':>8} {over:9d}")
(c, i) = rows["cyclictest"], rows["intersync"]
print(f"ratio intersync/cyclictest: avg {i[1]/c[1]:.3f}, p99 {(i[2] or 0)/max(1, c[2] or 1):.3f}")
PY
grep -h "compute per cycle" "$out"/intersync.* || true
rm -rf "$out"
