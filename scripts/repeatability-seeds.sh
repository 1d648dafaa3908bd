#!/usr/bin/env bash
# Repeatability at (13, 10) cm, 12 moves, judged by the twin's true pose
# (SIM POSE), for several twins: with the nominal motor model, with the model
# `calibrate motors` measures by SIM POSE, and with the one it measures by
# the gripper marker through the simulated camera (the real-arm path), and
# with that model closed loop (`--closed-loop`: each move corrected by the
# camera's look at the markers through the pose estimator). Each
# calibration and each repeatability test starts a fresh twin of the seed
# (fresh battery, arm at home).
set -euo pipefail
cd "$(dirname "$0")/.."
SEEDS=${SEEDS:-"1 2 3 4 5"}
# the twin runs this many times faster than the real arm (motion only)
SPEED=${SPEED:-20}
PICKCELL=${PICKCELL:-target/release/pickcell}
[ -x "$PICKCELL" ] || cargo build --release --quiet
out=$(mktemp -d)
rep() {
    "$PICKCELL" repeatability --sim --seed "$1" --speed "$SPEED" "${@:2}" --json |
        python3 -c 'import json,sys; d=json.load(sys.stdin); print("%.2f / %.2f" % (d["mean_error_cm"], d["max_error_cm"]))'
}
echo "seed  nominal       by SIM POSE   by marker     closed loop   (mean / max cm)"
for seed in $SEEDS; do
    "$PICKCELL" calibrate motors --sim --seed "$seed" --speed "$SPEED" --probe pose --out "$out/pose-$seed.toml" --json >/dev/null
    if "$PICKCELL" calibrate motors --sim --seed "$seed" --speed "$SPEED" --probe marker --out "$out/marker-$seed.toml" --json >/dev/null 2>"$out/err"; then
        m=$(rep "$seed" --motors "$out/marker-$seed.toml")
        c=$(rep "$seed" --motors "$out/marker-$seed.toml" --closed-loop)
    else
        m="failed: $(tail -1 "$out/err")"
        c="-"
    fi
    printf '%-5s %-13s %-13s %-13s %s\n' "$seed" "$(rep "$seed")" "$(rep "$seed" --motors "$out/pose-$seed.toml")" "$m" "$c"
done
rm -rf "$out"
