#!/usr/bin/env bash
# Run a command with MuJoCo at hand (issue 16's `mujoco` feature): a virtual environment with
# the pinned `mujoco` wheel and `gymnasium[mujoco]` (made once, in target/mujoco-venv), a link
# folder for the wheel's libmujoco (target/mujoco-lib), and the variables that point at them:
#   MUJOCO_DYNAMIC_LINK_DIR  the link folder, read by the mujoco-rs build script;
#   LD_LIBRARY_PATH          the same folder, for the built binaries at run time;
#   BOPAH_MUJOCO_ASSETS      Gymnasium's model files (envs/mujoco/assets), read at run time;
#   BOPAH_GYMNASIUM_PYTHON   the environment's Python (the tests drive Gymnasium with it, and the
#                            Python client from clients/python/src: httpx, httpx-sse, tqdm).
#
#   scripts/mujoco.sh cargo test --release --features bench,mujoco --test mujoco
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/mujoco-venv
python=${PYTHON:-python3}
. scripts/python_venv.sh
need_venv "$python"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import mujoco, gymnasium' 2>/dev/null; then
  rm -rf "$venv"
  mkdir -p target
  "$python" -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check "mujoco==3.17.0" "gymnasium[mujoco]==1.4.0"
fi
# What the Python client (clients/python/src, on PYTHONPATH in the tests) needs beside numpy.
if ! "$venv/bin/python" -c 'import httpx, httpx_sse, tqdm' 2>/dev/null; then
  "$venv/bin/pip" install -q --disable-pip-version-check "httpx==0.28.1" "httpx-sse==0.4.3" "tqdm==4.70.1"
fi
package=$("$venv/bin/python" -c 'import mujoco, os; print(os.path.dirname(mujoco.__file__))')
assets=$("$venv/bin/python" -c 'import gymnasium, os; print(os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets"))')
library=$(ls "$package"/libmujoco.so.* | head -1)
mkdir -p target/mujoco-lib
ln -sf "$(realpath "$library")" target/mujoco-lib/libmujoco.so
ln -sf "$(realpath "$library")" "target/mujoco-lib/$(basename "$library")"
lib=$(realpath target/mujoco-lib)
export MUJOCO_DYNAMIC_LINK_DIR="$lib"
export LD_LIBRARY_PATH="$lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export BOPAH_MUJOCO_ASSETS="$assets"
export BOPAH_GYMNASIUM_PYTHON="$(cd "$venv/bin" && pwd)/python"
exec "$@"
