#!/usr/bin/env bash
# SIFT localization bench (issue 5, section 5): one 320x240 simulated frame,
# model descriptors cached, median over 100 frames; the same pipeline in
# Python on Debian's python3-opencv as the baseline, in the same run.
# Prints both medians, the ratio and the centre errors of each.
set -euo pipefail
cd "$(dirname "$0")/.."
FRAMES=${FRAMES:-100}
DIR=${DIR:-target/bench-sift}
cargo build --release --quiet
PY=/usr/bin/python3
[ -x "$PY" ] || PY=python3
echo "bench-sift: $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
rust=$(target/release/pickcell bench-sift --frames "$FRAMES" --out "$DIR" --json)
py=$("$PY" scripts/bench_sift.py "$DIR" models/sift --json)
"$PY" - "$rust" "$py" <<'PYEOF'
import json, sys
r, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for d in (r, p):
    print(f"{d['impl']:>6}: median {d['median_ms']:7.2f} ms  p90 {d['p90_ms']:7.2f} ms  CPU {d['cpu_ms_per_frame']:6.2f} ms/frame  over {d['frames']} frames; "
          f"found {d['found']}/{d['objects']}, false {d['false_positives']}; centre error mean {d['centre_err_mean_px']:.3f} "
          f"max {d['centre_err_max_px']:.3f} px (min/max centre: mean {d['minmax_err_mean_px']:.2f} max {d['minmax_err_max_px']:.2f} px)")
if "median_detect_ms" in r:
    print(f"  rust split: SIFT detect+describe {r['median_detect_ms']:.2f} ms, matching {r['median_match_ms']:.2f} ms, homographies {r['median_fit_ms']:.2f} ms")
    print(f"  simulated camera: 640x480 render median {r['render_640x480_median_ms']:.1f} ms")
print(f" ratio: python / rust = {p['median_ms'] / r['median_ms']:.2f}x wall, {p['cpu_ms_per_frame'] / r['cpu_ms_per_frame']:.2f}x CPU  (target: rust <= 10 ms and >= 2.5x)")
PYEOF
