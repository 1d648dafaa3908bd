#!/usr/bin/env bash
# The U-Net localization bench: the whole per-frame work (preprocessing,
# inference, decoding) of pickcell (Rust + ort) and of the Python baseline
# (onnxruntime + numpy decoding) on the same frames, the same model and the
# same thread count, in one run of ROUNDS pairs (default 3) that alternate
# which side goes first; prints each pair's medians and ratio, and the ratio
# of the medians over the rounds.
# With a fifth argument `refine`, both sides time the cell's path instead:
# the full camera frames (a dataset made with --keep-frames) and the
# refinement of every detection (docs/unet.md, "Refinement").
# Usage: [ROUNDS=3] scripts/bench-unet.sh DATASET_DIR [MODEL] [FRAMES] [THREADS] [refine]
set -euo pipefail
cd "$(dirname "$0")/.."
DATASET="${1:?usage: [ROUNDS=3] scripts/bench-unet.sh DATASET_DIR [MODEL] [FRAMES] [THREADS] [refine]}"
MODEL="${2:-models/unet.onnx}"
FRAMES="${3:-200}"
THREADS="${4:-2}"
REFINE=()
PY_REFINE=()
case "${5:-}" in
  "") ;;
  refine)
    # the Python side takes the config's erosion and end halves (docs/unet.md, "Refinement")
    ERODE="$(sed -n 's/^refine_erode_px = \([0-9]*\).*/\1/p' config/cell.toml)"
    REFINE=(--refine) PY_REFINE=(--refine --erode "${ERODE:-1}")
    grep -q '^refine_from_end = true' config/cell.toml && PY_REFINE+=(--from-end) ;;
  *) echo "bench-unet: fifth argument must be \`refine\` or nothing, got \`$5\`" >&2; exit 2 ;;
esac
ROUNDS="${ROUNDS:-3}"
[[ "${ROUNDS}" =~ ^[1-9][0-9]*$ ]] || { echo "bench-unet: ROUNDS must be a positive integer, got \`${ROUNDS}\`" >&2; exit 2; }
PY="${PYTHON:-training/.venv/bin/python}"
[ -x "${PY}" ] || { echo "bench-unet: ${PY} missing; run training/setup.sh" >&2; exit 1; }
cargo build --release --quiet
CFG="$(mktemp --suffix=.toml)"
trap 'rm -f "${CFG}"' EXIT
# the copy lives elsewhere: its relative paths are made absolute (they are
# taken from the config file's folder)
sed -e "s/^unet_threads = .*/unet_threads = ${THREADS}/" -e "s|= \"\\.\\./|= \"${PWD}/|" config/cell.toml > "${CFG}"
# ROUNDS pairs, alternating which side goes first (R P, P R, R P, ...), so
# that a slow spell of the host falls on both sides alike; each pair's ratio
# and the ratio of the medians over all rounds are printed
rust() { target/release/pickcell --config "${CFG}" bench-unet --dataset "${DATASET}" --model "${MODEL}" --frames "${FRAMES}" "${REFINE[@]}" --json; }
python() { "${PY}" scripts/bench_unet.py --dataset "${DATASET}" --model "${MODEL}" --frames "${FRAMES}" --threads "${THREADS}" "${PY_REFINE[@]}" --json; }
PAIRS=()
for ((k = 1; k <= ROUNDS; k++)); do
  if ((k % 2)); then R="$(rust)"; P="$(python)"; else P="$(python)"; R="$(rust)"; fi
  PAIRS+=("${R}" "${P}")
done
"${PY}" - "${PAIRS[@]}" <<'PYEOF'
import json, statistics, sys
js = [json.loads(a) for a in sys.argv[1:]]
pairs = list(zip(js[0::2], js[1::2]))
def line(name, d):
    print(f"  {name:26s} median {d['median_ms']:7.2f} ms/frame ({d['fps']:6.1f} fps)  "
          f"preprocess {d['median_preprocess_ms']:.2f}  inference {d['median_inference_ms']:.2f}  "
          f"decode {d['median_decode_ms']:.2f}  refine {d['median_refine_ms']:.2f} ms  ({d['frames']} frames, {d['threads']} threads)")
for k, (r, p) in enumerate(pairs, 1):
    print(f"round {k} ({'rust first' if k % 2 else 'python first'}):")
    line("rust ort", r)
    line("python onnxruntime+numpy", p)
    print(f"  python / rust time ratio: {p['median_ms'] / r['median_ms']:.2f}")
rm = statistics.median(r["median_ms"] for r, _ in pairs)
pm = statistics.median(p["median_ms"] for _, p in pairs)
print(f"over {len(pairs)} rounds: rust {rm:.2f} ms/frame ({1000 / rm:.1f} fps), python {pm:.2f} ms/frame, "
      f"python / rust time ratio {pm / rm:.2f} (per round {min(p['median_ms'] / r['median_ms'] for r, p in pairs):.2f} - "
      f"{max(p['median_ms'] / r['median_ms'] for r, p in pairs):.2f})")
PYEOF
