#!/usr/bin/env bash
# The Python client's tests (clients/python): a fresh virtual environment with the pinned test
# requirements and the client installed as a user installs it, then pytest against a real
# `bopah serve` (the binary in target/release, built by `cargo build --release` if missing).
# VENV=DIR reuses or places the environment elsewhere (default: target/python-client-venv).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-target/python-client-venv}"
PYTHON="${PYTHON:-python3}"
. scripts/python_venv.sh
need_venv "$PYTHON"
[ -x target/release/bopah ] || cargo build --release
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
VENV="$(cd "$VENV" && pwd)"
BOPAH_BIN="$(pwd)/target/release/bopah"
"$VENV/bin/pip" install -q --disable-pip-version-check -r clients/python/requirements-test.txt
"$VENV/bin/pip" install -q --disable-pip-version-check ./clients/python
# The tests run from the installed package, not the source tree.
cd clients/python/tests
BOPAH_BIN="$BOPAH_BIN" "$VENV/bin/python" -m pytest -q -p no:cacheprovider "$@"
