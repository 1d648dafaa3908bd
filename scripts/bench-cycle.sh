#!/usr/bin/env bash
# Median cycle time (arm time) with concurrent moves against one motor at a
# time (--sequential), same twin, same objects, same seed, one after the
# other, each with the motors measured by the gripper marker first
# (--calibrate-motors); prints both, their ratio (issue 19's target: at most
# 0.5) and each run's least arm time per cycle (median lower bound) and
# actual over it (issue 19's target: at most 1.25).
set -euo pipefail
cd "$(dirname "$0")/.."
CYCLES=${CYCLES:-20}
SEED=${SEED:-1}
PICKCELL=${PICKCELL:-target/release/pickcell}
[ -x "$PICKCELL" ] || cargo build --release --quiet
c=$("$PICKCELL" dry-run --cycles "$CYCLES" --seed "$SEED" --speed 20 --calibrate-motors --json --report report/bench-concurrent)
s=$("$PICKCELL" dry-run --cycles "$CYCLES" --seed "$SEED" --speed 20 --calibrate-motors --sequential --json --report report/bench-sequential)
python3 - "$c" "$s" <<'PY'
import json, statistics, sys
c, s = json.loads(sys.argv[1]), json.loads(sys.argv[2])
def moving(d):
    rows = json.load(open(f"report/bench-{d}/report.json"))["rows"]
    return [r["timings"]["complete_ms"] / 1000 for r in rows if r["moves"] > 0]
mc, ms = moving("concurrent"), moving("sequential")
print(f"concurrent: median cycle {c['median_cycle_s']:.1f} s (all), {statistics.median(mc):.1f} s over {len(mc)} cycles that moved; success {c['successes']}/{c['cycles']}")
print(f"sequential: median cycle {s['median_cycle_s']:.1f} s (all), {statistics.median(ms):.1f} s over {len(ms)} cycles that moved; success {s['successes']}/{s['cycles']}")
for name, d in (("concurrent", c), ("sequential", s)):
    lb, r = d.get("median_lower_bound_s"), d.get("median_ratio")
    if lb is not None and r is not None:
        print(f"{name}: least arm time per cycle, median {lb:.1f} s; actual over it, median {r:.2f}")
print(f"ratio concurrent/sequential (cycles that moved): {statistics.median(mc) / statistics.median(ms):.2f}")
PY
