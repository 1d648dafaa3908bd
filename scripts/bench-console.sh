#!/usr/bin/env bash
# What the console (`pickcell serve`, issue 20) costs a dry run, and what a
# recording of it weighs. Release build, nothing else running; the same dry
# run, one after another, in ROUNDS rounds:
#   plain   `pickcell dry-run OPTS`                      (the baseline)
#   page    `pickcell serve --dry-run OPTS --start --exit-when-done` with one
#           page open in headless Chromium, the live picture at FPS frames a
#           second
#   record  the same as page, with `--record FILE.mcap`
# as plain, page, record, plain, page, record, ..., plain: every served run
# is set against the mean of the plain runs just before and after it, so
# that a machine that drifts faster or slower over the bench (a shared
# host does) counts against neither. Prints each run's wall time, its
# success and median cycle, the CPU seconds of pickcell and of the browser
# (all its processes), the live pictures the page was sent (the console's
# last line; a page that never loaded shows few or none), the share of the
# machine's CPU time the host took from it meanwhile ("steal",
# /proc/stat), the recording's size and messages, and at the end the
# median over the rounds of each served run against its plain runs.
#
#   CYCLES=20 ROUNDS=6 FPS=5 SEED=1 scripts/bench-console.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CYCLES=${CYCLES:-20}
ROUNDS=${ROUNDS:-5}
SEED=${SEED:-1}
FPS=${FPS:-5}
OUT=${OUT:-$(mktemp -d /tmp/bench-console.XXXX)}
OPTS=(--cycles "$CYCLES" --seed "$SEED" --speed 20 --calibrate-motors)
cargo build --release --quiet
B=target/release/pickcell
command -v chromium >/dev/null || { echo "bench-console: chromium is missing (scripts/setup.sh installs it)" >&2; exit 1; }
mkdir -p "$OUT"

now() { date +%s.%N; }
# the machine's CPU counters (/proc/stat: all fields, and steal), into $1
stat_into() { head -1 /proc/stat > "$1"; }
# steal over a run, in % of all CPU time: $1 before, $2 after
steal() {
  python3 - "$1" "$2" <<'EOF'
import sys
a, b = ([int(x) for x in open(f).read().split()[1:]] for f in sys.argv[1:])
d = [y - x for x, y in zip(a, b)]
print(f"{100 * d[7] / max(1, sum(d)):.0f}%")
EOF
}
# `times` after a command in a subshell: its children's user + system
# seconds, into $1
cpu_into() {
  local file=$1; shift
  (
    rc=0
    "$@" || rc=$?
    # not in a pipe: that would be a new subshell, with no children
    times > "$file.times"
    tail -1 "$file.times" | python3 -c 'import re,sys; print(round(sum(int(m)*60+float(s) for m,s in re.findall(r"(\d+)m([\d.]+)s", sys.stdin.read())),2))' > "$file"
    exit $rc
  )
}

echo "bench-console: $CYCLES cycles, seed $SEED, live picture at $FPS fps, $ROUNDS rounds; files in $OUT" >&2
# a plain dry run; $1: name
plain() {
  local start end
  start=$(now)
  stat_into "$OUT/$1.stat0"
  cpu_into "$OUT/$1.cpu" $B dry-run "${OPTS[@]}" --report "$OUT/$1" --json > "$OUT/$1.json"
  end=$(now)
  stat_into "$OUT/$1.stat1"
  echo "$end - $start" | bc
}

# serve with one page open; $1: name, the rest: extra arguments
served() {
  local name=$1; shift
  local port
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  local start end
  start=$(now)
  stat_into "$OUT/$name.stat0"
  cpu_into "$OUT/$name.cpu" $B serve --dry-run "${OPTS[@]}" --report "$OUT/$name" --bind "127.0.0.1:$port" \
    --fps "$FPS" --start --exit-when-done "$@" 2> "$OUT/$name.log" &
  local pid=$!
  # the page, once the console listens
  for _ in $(seq 1 600); do
    grep -q "pickcell console: http" "$OUT/$name.log" 2>/dev/null && break
    sleep 0.1
  done
  local profile
  profile=$(mktemp -d /tmp/bench-console-chromium.XXXX)
  # in a session of its own, so that all its processes are counted
  setsid chromium --headless=new --no-sandbox --disable-gpu --disable-dev-shm-usage \
    --user-data-dir="$profile" --remote-debugging-port=0 "http://127.0.0.1:$port/" \
    > "$OUT/$name.chromium.log" 2>&1 &
  local cpid=$!
  python3 scripts/cpu-watch.py "$cpid" "$OUT/$name.done" "$OUT/$name.chromium.json" &
  local wpid=$!
  wait $pid
  end=$(now)
  stat_into "$OUT/$name.stat1"
  touch "$OUT/$name.done"
  wait $wpid || true
  kill $cpid 2>/dev/null || true
  wait $cpid 2>/dev/null || true
  rm -rf "$profile" 2>/dev/null || { sleep 2; rm -rf "$profile"; }
  echo "$end - $start" | bc
}

summary() {
  python3 - "$1" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
print(f"{r['successes']}/{r['cycles']} succeeded, median cycle {r['median_cycle_s']:.1f} s")
EOF
}
browser() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["cpu_s"])' "$1"; }
declare -A WALL
WALL[plain1]=$(plain plain1)
for r in $(seq 1 "$ROUNDS"); do
  WALL[page$r]=$(served "page$r")
  WALL[record$r]=$(served "record$r" --record "$OUT/run$r.mcap")
  WALL[plain$((r + 1))]=$(plain "plain$((r + 1))")
done

line() { # name, wall, baseline or "-", browser cpu or "-", report.json
  local vs="-" n=${1%% *} pictures="-"
  # what the page was sent (the console's last line): a page that never
  # loaded would make a served run look cheap
  if [ -f "$OUT/$n.log" ]; then
    pictures=$(sed -n 's/^pickcell console: sent \([0-9]*\) live pictures.*/\1/p' "$OUT/$n.log")
    pictures=${pictures:-?}
  fi
  if [ "$3" != "-" ]; then
    vs=$(echo "($2 / $3 - 1) * 100" | bc -l | xargs printf '%+.1f')
    echo "${n%%[0-9]*} $vs" >> "$OUT/ratios"
    vs="$vs%"
  fi
  printf '%-28s %9.1f %10s %9s %12s %12s %8s %6s  %s\n' "$1" "$2" "$3" "$vs" "$(cat "$OUT/$n.cpu")" "$4" \
    "$pictures" "$(steal "$OUT/$n.stat0" "$OUT/$n.stat1")" "$(summary "$5")"
}
: > "$OUT/ratios"
printf '%-28s %9s %10s %9s %12s %12s %8s %6s  %s\n' "run" "wall s" "plain s" "vs plain" "pickcell cpu" "browser cpu" "pictures" "steal" "cycles"
line plain1 "${WALL[plain1]}" - - "$OUT/plain1.json"
for r in $(seq 1 "$ROUNDS"); do
  base=$(echo "(${WALL[plain$r]} + ${WALL[plain$((r + 1))]}) / 2" | bc -l)
  base=$(printf '%.1f' "$base")
  line "page$r (one page, $FPS fps)" "${WALL[page$r]}" "$base" "$(browser "$OUT/page$r.chromium.json")" "$OUT/page$r/report.json"
  line "record$r (page, --record)" "${WALL[record$r]}" "$base" "$(browser "$OUT/record$r.chromium.json")" "$OUT/record$r/report.json"
  line "plain$((r + 1))" "${WALL[plain$((r + 1))]}" - - "$OUT/plain$((r + 1)).json"
  size=$(stat -c %s "$OUT/run$r.mcap")
  echo "  round $r recording: $(echo "scale=1; $size / 1000000" | bc) MB; $(grep "^recorded" "$OUT/record$r.log" | sed 's/ to .*//' || true)"
done
python3 - "$OUT/ratios" <<'EOF'
import statistics, sys
runs = {}
for line in open(sys.argv[1]):
    name, pct = line.split()
    runs.setdefault(name, []).append(float(pct))
for name, what in (("page", "served, one page"), ("record", "served, page and --record")):
    v = sorted(runs.get(name, []))
    if v:
        print(f"{what}: median {statistics.median(v):+.1f}% over {len(v)} rounds (each: {', '.join(f'{x:+.1f}' for x in v)})")
EOF
