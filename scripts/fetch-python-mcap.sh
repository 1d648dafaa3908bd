#!/usr/bin/env bash
# Python's `mcap` package (and the compressors it imports), which the
# recorder's test uses to read a recording back as a second, independent
# reader (docs/recorder.md). Installed from PyPI into the ignored folder
# third_party/python/, used with PYTHONPATH; nothing goes into the system's
# Python. Idempotent: when the package is there, it does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

MCAP_VERSION="1.6.0"
DEST="third_party/python"
PY="${PYTHON:-python3}"
export PIP_ROOT_USER_ACTION=ignore

if PYTHONPATH="${DEST}" "${PY}" -c "import mcap, sys; sys.exit(0 if mcap.__version__ == '${MCAP_VERSION}' else 1)" 2>/dev/null; then
  echo "fetch-python-mcap: mcap ${MCAP_VERSION} present in ${DEST}"
  exit 0
fi
mkdir -p "${DEST}"
echo "fetch-python-mcap: installing mcap==${MCAP_VERSION} from PyPI into ${DEST}"
"${PY}" -m pip install --quiet --disable-pip-version-check --no-warn-script-location \
  --target "${DEST}" --upgrade "mcap==${MCAP_VERSION}"
PYTHONPATH="${DEST}" "${PY}" -c "import mcap.reader"
echo "fetch-python-mcap: installed"
