#!/usr/bin/env bash
# What the console (`pickcell serve`, issue 20) costs a dry run, and what a
# recording of it weighs: the same dry run three times, one after another,
# release build, nothing else running:
#   1. `pickcell dry-run OPTS`                           (the baseline)
#   2. `pickcell serve --dry-run OPTS --start --exit-when-done` with one page
#      open in headless Chromium, the live picture at FPS frames a second
#   3. the same as 2 with `--record FILE.mcap`
# and prints each one's wall time, its success and median cycle, and the
# recording's size and messages.
#
#   CYCLES=100 FPS=5 SEED=1 scripts/bench-console.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CYCLES=${CYCLES:-30}
SEED=${SEED:-1}
FPS=${FPS:-5}
OUT=${OUT:-$(mktemp -d /tmp/bench-console.XXXX)}
OPTS=(--cycles "$CYCLES" --seed "$SEED" --speed 20 --calibrate-motors)
cargo build --release --quiet
B=target/release/pickcell
command -v chromium >/dev/null || { echo "bench-console: chromium is missing (scripts/setup.sh installs it)" >&2; exit 1; }
mkdir -p "$OUT"

now() { date +%s.%N; }

echo "bench-console: $CYCLES cycles, seed $SEED, live picture at $FPS fps; files in $OUT" >&2
t0=$(now)
$B dry-run "${OPTS[@]}" --report "$OUT/plain" --json > "$OUT/plain.json"
t1=$(now)
plain=$(echo "$t1 - $t0" | bc)

# serve with one page open; $1: name, the rest: extra arguments
served() {
  local name=$1; shift
  local port
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  local start end
  start=$(now)
  $B serve --dry-run "${OPTS[@]}" --report "$OUT/$name" --bind "127.0.0.1:$port" \
    --fps "$FPS" --start --exit-when-done "$@" 2> "$OUT/$name.log" &
  local pid=$!
  # the page, once the console listens
  for _ in $(seq 1 600); do
    grep -q "pickcell console: http" "$OUT/$name.log" 2>/dev/null && break
    sleep 0.1
  done
  local profile
  profile=$(mktemp -d /tmp/bench-console-chromium.XXXX)
  chromium --headless=new --no-sandbox --disable-gpu --disable-dev-shm-usage \
    --user-data-dir="$profile" --remote-debugging-port=0 "http://127.0.0.1:$port/" \
    > "$OUT/$name.chromium.log" 2>&1 &
  local cpid=$!
  wait $pid
  end=$(now)
  kill $cpid 2>/dev/null || true
  wait $cpid 2>/dev/null || true
  rm -rf "$profile"
  echo "$end - $start" | bc
}

page=$(served page)
rec=$(served record --record "$OUT/run.mcap")

summary() {
  python3 - "$1" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
print(f"{r['successes']}/{r['cycles']} succeeded, median cycle {r['median_cycle_s']:.1f} s")
EOF
}
printf '%-34s %10s %8s  %s\n' "run" "wall s" "vs 1" "cycles"
printf '%-34s %10.1f %8s  %s\n' "1. dry-run" "$plain" "-" "$(summary "$OUT/plain.json")"
printf '%-34s %10.1f %+7.1f%%  %s\n' "2. serve, one page at $FPS fps" "$page" "$(echo "($page / $plain - 1) * 100" | bc -l)" "$(summary "$OUT/page/report.json")"
printf '%-34s %10.1f %+7.1f%%  %s\n' "3. serve, page, --record" "$rec" "$(echo "($rec / $plain - 1) * 100" | bc -l)" "$(summary "$OUT/record/report.json")"
size=$(stat -c %s "$OUT/run.mcap")
echo "recording: $(echo "scale=1; $size / 1000000" | bc) MB; recording over serving: $(echo "($rec / $page - 1) * 100" | bc -l | xargs printf '%+.1f')%"
grep "^recorded" "$OUT/record.log" || true
