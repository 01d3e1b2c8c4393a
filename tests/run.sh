#!/usr/bin/env bash
# The bench's test command: builds a Python virtualenv with the independent reference tools
# (numpy, scipy, hdrhistogram; see tests/requirements.txt) once, then runs every test of the workspace in release mode (the reference
# checks integrate seconds of driveline at microsecond steps).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/target/pyenv"
if ! "$venv/bin/python" -c "import numpy, scipy, hdrh, can, cantools, serial, jsonschema, fmpy, pythonfmu, pythonfmu3, iceoryx2" 2>/dev/null; then
  echo "tests/run.sh: creating $venv with tests/requirements.txt" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$root/tests/requirements.txt"
fi
# Debian peers: stress-ng loads the cores beside a realtime CAN run, can-utils' log2asc and
# asc2log read and write the bench's logs (bench-server/tests/can.rs).
need=""
command -v stress-ng >/dev/null || need="$need stress-ng"
command -v log2asc >/dev/null || need="$need can-utils"
if [ -n "$need" ] && command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  echo "tests/run.sh: installing$need (apt-get)" >&2
  # shellcheck disable=SC2086
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q $need >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $need >/dev/null 2>&1; } \
    || echo "tests/run.sh:$need could not be installed; the tests that use them will fail" >&2
fi
export HIL_PYTHON="$venv/bin/python"
# The interpreter a PythonFMU gets when the bench hosts it (libpython, sys.path).
export HIL_FMU_PYTHON="$venv/bin/python"
cd "$root"
# The plant FMU's shared library (plant-fmu, a cdylib) is built by `cargo build`, not by
# `cargo test`: export-fmu and its tests pack it.
cargo build --workspace --release
# clap checks its command-line definitions only with debug assertions: the CLI's unit tests
# once in a debug build (bench-server/src/cli.rs), when the whole suite is asked for.
if [ $# -eq 0 ]; then
  cargo test -p bench-server --bin bench-server cli::
fi
exec cargo test --workspace --release "$@"
