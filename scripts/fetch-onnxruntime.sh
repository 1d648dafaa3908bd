#!/usr/bin/env bash
# Fetch the ONNX Runtime shared library that the `ort` crate loads at run time
# (feature `load-dynamic`). It is taken from the official `onnxruntime` wheel
# on PyPI (the only binary source reachable here) and put into the ignored
# folder third_party/onnxruntime/, with a `libonnxruntime.so` symlink, which is
# the path config/cell.toml's `localizer.onnxruntime` names.
# Idempotent: when the library is already there, it does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

ORT_VERSION="1.31.1"
DEST="third_party/onnxruntime"
LIB="libonnxruntime.so.${ORT_VERSION}"

if [ -f "${DEST}/${LIB}" ] && [ -L "${DEST}/libonnxruntime.so" ]; then
  echo "fetch-onnxruntime: ${DEST}/${LIB} present"
  exit 0
fi

PY="${PYTHON:-python3}"
mkdir -p "${DEST}"
TMP="$(mktemp -d)"
trap 'rm -rf "${TMP}"' EXIT

echo "fetch-onnxruntime: downloading the onnxruntime==${ORT_VERSION} wheel from PyPI"
"${PY}" -m pip download --quiet --no-deps --only-binary=:all: \
  --python-version 3.11 --platform manylinux_2_27_x86_64 --platform manylinux_2_28_x86_64 \
  "onnxruntime==${ORT_VERSION}" -d "${TMP}"
WHEEL="$(ls "${TMP}"/onnxruntime-"${ORT_VERSION}"-*.whl | head -n 1)"
# A wheel is a zip file; take only the shared library out of it.
"${PY}" - "${WHEEL}" "${DEST}" "${LIB}" <<'PYEOF'
import sys, zipfile, shutil, os
wheel, dest, lib = sys.argv[1:4]
with zipfile.ZipFile(wheel) as z:
    member = f"onnxruntime/capi/{lib}"
    with z.open(member) as src, open(os.path.join(dest, lib + ".part"), "wb") as out:
        shutil.copyfileobj(src, out)
os.replace(os.path.join(dest, lib + ".part"), os.path.join(dest, lib))
PYEOF
ln -sfn "${LIB}" "${DEST}/libonnxruntime.so"
echo "fetch-onnxruntime: installed ${DEST}/${LIB}"
