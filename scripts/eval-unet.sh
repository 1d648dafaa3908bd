#!/usr/bin/env bash
# The paper's evaluation, side by side: U-Net case 1, U-Net case 2 and SIFT
# on each test set given. Prints one markdown table row per (set, localizer).
# Usage: scripts/eval-unet.sh CASE1_MODEL CASE2_MODEL TESTSET...
#   (a test set for SIFT needs its full-resolution frames: generate it with --keep-frames)
set -euo pipefail
cd "$(dirname "$0")/.."
M1="${1:?usage: scripts/eval-unet.sh CASE1_MODEL CASE2_MODEL TESTSET...}"
M2="${2:?}"
shift 2
P="${PICKCELL:-target/release/pickcell}"
PY="${PYTHON:-python3}"
row() {
  "${PY}" -c '
import json, sys
set_, name, r = sys.argv[1], sys.argv[2], json.loads(sys.stdin.read())
f = lambda x, d: "-" if x is None else f"{x:.{d}f}"
pc = " ".join(f"{k}:{100*v[\"precision\"]:.1f}/{100*v[\"recall\"]:.1f}/{f(v[\"mean_angle_err_deg\"],3)}" for k, v in r["per_class"].items() if v["objects"])
print(f"| {set_} | {name} | {r[\"frames\"]} | {r[\"objects\"]} | {100*r[\"precision\"]:.2f} | {100*r[\"recall\"]:.2f} | {f(r[\"mean_angle_err_deg\"],3)} | {f(r[\"mean_center_err_px\"],3)} | {pc} |")
' "$1" "$2"
}
echo "| test set | localizer | frames | objects | precision % | recall % | mean angle err deg | mean centre err px | per class P/R/angle |"
echo "|---|---|---|---|---|---|---|---|---|"
for ds in "$@"; do
  s="$(basename "${ds}")"
  "${P}" eval --dataset "${ds}" --localizer unet --model "${M1}" --json | row "${s}" "U-Net case 1"
  "${P}" eval --dataset "${ds}" --localizer unet --model "${M2}" --json | row "${s}" "U-Net case 2"
  "${P}" eval --dataset "${ds}" --localizer sift --json | row "${s}" "SIFT"
done
