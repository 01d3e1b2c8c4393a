#!/usr/bin/env bash
# The bench's test command: builds a Python virtualenv with the independent reference tools
# (numpy, scipy, hdrhistogram; see tests/requirements.txt) once, then runs every test of the workspace in release mode (the reference
# checks integrate seconds of driveline at microsecond steps).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/target/pyenv"
if ! "$venv/bin/python" -c "import numpy, scipy, hdrh, can, cantools, serial, jsonschema" 2>/dev/null; then
  echo "tests/run.sh: creating $venv with tests/requirements.txt" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/tests/requirements.txt"
fi
export HIL_PYTHON="$venv/bin/python"
cd "$root"
exec cargo test --workspace --release "$@"
