# Sourced by the scripts that make a Python virtual environment (test_python_client.sh,
# mujoco.sh): `need_venv PYTHON` makes sure PYTHON can make one, installing Debian's
# python3-venv when run as root, and stops with the package to install otherwise.
need_venv() {
  if ! "$1" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
    else
      echo "python3 with venv and ensurepip is needed (Debian: apt-get install python3-venv)" >&2
      exit 1
    fi
  fi
}
